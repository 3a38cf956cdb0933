"""PNG sequences of a 2D run, laid out like thesis Fig. 3-4 / 3-7: (a) initial state, (b) after
the initial scan, (c) intermediate steps, (e) final state, (f) the world, plus all panels in one
figure. Colours follow the thesis: target red, background white, unknown black (straight beam) or
grey (ultrasound), obstacle yellow, the sensor a green rod on the top edge."""
from __future__ import annotations

import math
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .. import voxel_state  # noqa: E402
from .greedy import GreedyResult  # noqa: E402
from .wave import BModeLine  # noqa: E402
from .worlds import World  # noqa: E402

ROD_LENGTH = 0.005   # m, drawn above the top edge along the beam's axis


def colours(unknown: str) -> np.ndarray:
    """RGB per voxel state."""
    table = np.zeros((len(voxel_state.NAMES), 3))
    table[voxel_state.UNKNOWN] = matplotlib.colors.to_rgb(unknown)
    table[voxel_state.BACKGROUND] = (1.0, 1.0, 1.0)
    table[voxel_state.INCLUSION] = (0.85, 0.1, 0.1)
    table[voxel_state.OBSTACLE] = (1.0, 0.85, 0.0)
    return table


def draw_map(ax, state: np.ndarray, world: World, unknown: str, pose: tuple | None = None,
             title: str = "") -> None:
    """One panel: the map in millimetres, depth downward, and the sensor at ``pose`` (x, θ)."""
    half = world.grid.width / 2.0 * 1000.0
    ax.imshow(colours(unknown)[state], extent=(-half, half, world.grid.width * 1000.0, 0.0),
              interpolation="nearest")
    if pose is not None:
        x, theta = pose
        tip = np.array([x, 0.0]) * 1000.0
        axis = np.array([math.cos(theta), math.sin(theta)])
        rod = tip - axis * ROD_LENGTH * 1000.0
        ax.plot([tip[0], rod[0]], [tip[1], rod[1]], color="limegreen", linewidth=4, solid_capstyle="butt")
        beam = tip + axis * world.grid.width * 1500.0
        ax.plot([tip[0], beam[0]], [tip[1], beam[1]], color="limegreen", linewidth=0.6, alpha=0.7)
    ax.set_xlim(-half, half)
    ax.set_ylim(world.grid.width * 1000.0, -ROD_LENGTH * 1000.0 - 1.0)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("depth (mm)")
    ax.set_title(title, fontsize=9)


def frame_steps(result: GreedyResult, intermediate: int) -> list[int]:
    """Greedy steps shown between the initial scan and the final state, evenly spread."""
    if result.steps < 2 or intermediate < 1:
        return []
    picks = np.linspace(0, result.steps, intermediate + 2)[1:-1]
    return sorted({max(1, int(round(p))) for p in picks} - {result.steps})


def write_sequence(result: GreedyResult, world: World, out: pathlib.Path, unknown: str,
                   intermediate: int = 2) -> list[pathlib.Path]:
    """The PNG sequence and a combined panel figure; returns the files written."""
    out.mkdir(parents=True, exist_ok=True)
    panels = [("a_initial", result.state_after(0), None, "(a) initial state"),
              ("b_initial_scan", result.state_after(1), tuple(result.initial_poses[-1]),
               f"(b) after the initial scan ({len(result.initial_poses)} beams)")]
    for step in frame_steps(result, intermediate):
        panels.append((f"c_step_{step:04d}", result.state_after(1 + step), result.poses[step - 1],
                       f"(c) step {step}: θ = {math.degrees(result.poses[step - 1][1]):.0f}°"))
    final_pose = result.poses[-1] if result.poses else None
    panels.append(("e_final", result.state, final_pose,
                   f"(e) final, step {result.steps}: {result.known_fraction:.1%} known"))
    panels.append(("f_world", world.truth(), None, f"(f) the {world.name} world"))
    written = []
    for name, state, pose, title in panels:
        fig, ax = plt.subplots(figsize=(4.2, 4.6))
        draw_map(ax, state, world, unknown, pose, title)
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    columns = 3
    rows = math.ceil(len(panels) / columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.0 * columns, 4.4 * rows))
    for ax, (name, state, pose, title) in zip(axes.ravel(), panels):
        draw_map(ax, state, world, unknown, pose, title)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    fig.tight_layout()
    path = out / "panels.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path)
    return written


def write_envelope(times: np.ndarray, pressure: np.ndarray, filtered: np.ndarray, line: BModeLine,
                   path: pathlib.Path) -> pathlib.Path:
    """Fig. 3-5: the echo pressure of one beam, its low-passed version and the envelope."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.0, 5.0), sharex=False)
    scale = np.abs(pressure).max() or 1.0
    top.plot(times * 1e6, pressure / scale, color="0.6", linewidth=0.8, label="echo pressure")
    top.plot(times * 1e6, filtered / scale, color="tab:blue", linewidth=0.8, label="low-passed")
    top.set_xlabel("time after emission (µs)")
    top.set_ylabel("relative pressure")
    top.legend(fontsize=8)
    shown = line.depth >= 0.0
    bottom.plot(line.depth[shown] * 1000.0, line.amplitude[shown], color="tab:red")
    bottom.set_xlabel("depth along the beam (mm)")
    bottom.set_ylabel("compensated envelope")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
