"""Simulation the whole system is tested on: a phantom of acoustic materials, a fast B-mode
renderer and a freehand operator with a drifting tracker (ROS-free)."""
from __future__ import annotations

import pathlib

from ..config import from_mapping, load_yaml
from .bmode import BModeSimulator, RendererConfig, scan_line_layout, visible_mask
from .operator import OperatorConfig, SimulatedOperator
from .phantom import Material, Phantom, load_phantom

__all__ = ["BModeSimulator", "RendererConfig", "scan_line_layout", "visible_mask",
           "OperatorConfig", "SimulatedOperator", "Material", "Phantom", "load_phantom",
           "load_simulation_config"]


def load_simulation_config(path: str | pathlib.Path) -> tuple[RendererConfig, OperatorConfig]:
    """Renderer and operator parameters from config/simulation.yaml (sections ``renderer``, ``operator``)."""
    values = load_yaml(str(path))
    return (from_mapping(RendererConfig, values.get("renderer"), "renderer"),
            from_mapping(OperatorConfig, values.get("operator"), "operator"))
