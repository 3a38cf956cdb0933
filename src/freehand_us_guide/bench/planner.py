"""Benchmark of the next-best-scan planner and of registration on the thesis setup (§5.1.3).

RoI 120×120×60 mm, workspace 100×100 mm, 6° yaw steps, 15-step sweeps. For each voxel length
the simulated thesis phantom is scanned with ``Planner.initial_scan`` (frames rendered by the
B-mode simulator, analysed and registered, nothing cached on disk); then a few guided decisions
are timed, each followed by registering the frames of the suggested path, so later decisions see
a map that is further along. This runs twice from the same initial map: with upright candidates
only (``planner/tilted`` false, the figures without suffix) and with tilted ones and the
priority map updated before each decision as the session does (``_tilted``; the update is timed
apart as ``priority_ms``). Reported per voxel length: the median time of one next-path decision
(candidate search and sweep choice), and at every decision the ratio of the multi-resolution
pick's score to the best score of an exhaustive full-resolution search over the same candidates
(same scoring). Registration is timed on already analysed frames (analysis excluded); analysis
is timed separately.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import time

import math

import numpy as np

from ..geometry import ImageGeometry
from ..image_analysis import ImageAnalyzer
from ..planner import Planner, PlannerConfig, tilt_angle
from ..registration import Registrar
from ..voxel_map import RoiConfig, VoxelMap


def default_phantom() -> pathlib.Path:
    """config/phantom_thesis.yaml of the source tree, or of the installed package."""
    path = pathlib.Path(__file__).resolve().parents[3] / "config" / "phantom_thesis.yaml"
    if path.is_file():
        return path
    import rospkg
    return pathlib.Path(rospkg.RosPack().get_path("freehand_us_guide")) / "config" / "phantom_thesis.yaml"


class ScanRig:
    """Renders, analyses and registers frames at given poses into one map."""

    def __init__(self, simulator, analyzer: ImageAnalyzer, registrar: Registrar):
        self.simulator, self.analyzer, self.registrar = simulator, analyzer, registrar

    def scan(self, poses: np.ndarray) -> tuple[float, float, int]:
        """Register the frames of ``poses``; returns (analysis seconds, registration seconds, frames)."""
        images = [self.simulator.render(pose) for pose in poses]
        started = time.perf_counter()
        labels = [self.analyzer.analyze(image) for image in images]
        analysed = time.perf_counter()
        for label, pose in zip(labels, poses):
            self.registrar.register(label, pose)
        return analysed - started, time.perf_counter() - analysed, len(images)


def run_voxel_size(voxel_size: float, simulator, geometry: ImageGeometry, decisions: int, repeats: int,
                   exhaustive: bool) -> dict:
    voxel_map = VoxelMap(RoiConfig(voxel_size=voxel_size))
    analyzer = ImageAnalyzer(geometry)
    planners = {"": Planner(geometry, PlannerConfig(tilted=False)), "_tilted": Planner(geometry, PlannerConfig())}
    # Warm-up (JIT compilation, first-touch allocations) on a scratch map, not timed.
    scratch = VoxelMap(RoiConfig(voxel_size=voxel_size))
    initial = planners[""].initial_scan(voxel_map, 0)
    Registrar(geometry, scratch).register(analyzer.analyze(simulator.render(initial.poses[0])), initial.poses[0])
    for planner in planners.values():
        planner.next_path(scratch, 0, None)
        planner.best_candidate(scratch, None, multi_resolution=False)

    analyse_s, register_s, frames = ScanRig(simulator, analyzer, Registrar(geometry, voxel_map)).scan(initial.poses)
    result = {"voxel_size": voxel_size, "initial_frames": frames,
              "analyze_fps": frames / analyse_s, "register_fps": frames / register_s,
              "coverage_after_initial": voxel_map.coverage(), "counts_after_initial": voxel_map.counts()}
    for suffix, planner in planners.items():
        result.update({key + suffix: value for key, value in run_decisions(
            planner, voxel_map.copy(), simulator, analyzer, geometry, initial, decisions, repeats,
            exhaustive, priority=bool(suffix)).items()})
    return result


def run_decisions(planner: Planner, voxel_map: VoxelMap, simulator, analyzer: ImageAnalyzer,
                  geometry: ImageGeometry, initial, decisions: int, repeats: int, exhaustive: bool,
                  priority: bool) -> dict:
    """Time ``decisions`` next-path decisions, registering each suggested path before the next."""
    rig = ScanRig(simulator, analyzer, Registrar(geometry, voxel_map))
    start = initial.poses[-1]          # where the probe is: the end of the last path
    times, priority_times, ratios, kinds, gains, tilts = [], [], [], [], [], []
    for decision in range(decisions):
        if priority:
            started = time.perf_counter()
            voxel_map.update_priority(planner.config.priority_margin)
            priority_times.append(time.perf_counter() - started)
        elapsed = []
        for _ in range(repeats):
            started = time.perf_counter()
            path = planner.next_path(voxel_map, decision + 1, start)
            elapsed.append(time.perf_counter() - started)
        times += elapsed
        if exhaustive:
            multi = planner.best_candidate(voxel_map, start[:2, 3], multi_resolution=True)
            full = planner.best_candidate(voxel_map, start[:2, 3], multi_resolution=False)
            ratios.append(multi.score / full.score if full.score > 0 else 1.0)
        if path is None:
            break
        kinds.append(path.kind.name)
        gains.append(round(path.expected_gain, 1))
        tilts.append(round(math.degrees(tilt_angle(path.anchor)), 1))
        rig.scan(path.poses)
        start = path.poses[-1]
    result = {"plan_ms": 1000.0 * statistics.median(times), "plan_ms_min": 1000.0 * min(times),
              "plan_ms_max": 1000.0 * max(times), "decisions": len(kinds), "kinds": kinds,
              "anchor_tilts_deg": tilts, "expected_gains": gains, "coverage_final": voxel_map.coverage()}
    if priority_times:
        result["priority_ms"] = 1000.0 * statistics.median(priority_times)
    if ratios:
        result.update({"quality_ratio": min(ratios), "quality_ratios": [round(r, 4) for r in ratios]})
    return result


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench planner", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--voxel-sizes", default="0.001,0.002,0.005", help="m, comma separated")
    parser.add_argument("--decisions", type=int, default=4, help="guided decisions per voxel length")
    parser.add_argument("--repeats", type=int, default=10, help="timed repeats of each decision")
    parser.add_argument("--phantom", type=pathlib.Path, default=None, help="phantom YAML (default: thesis)")
    parser.add_argument("--no-exhaustive", action="store_true", help="skip the quality ratio")
    args = parser.parse_args(argv)
    from ..simulation.bmode import BModeSimulator, RendererConfig
    from ..simulation.phantom import load_phantom

    geometry = ImageGeometry()
    simulator = BModeSimulator(load_phantom(args.phantom or default_phantom()), geometry, RendererConfig())
    summary: dict = {"machine": f"{_cpu_model()}, {_cores()} cores", "load_average_start": round(os.getloadavg()[0], 2)}
    for voxel_size in (float(v) for v in args.voxel_sizes.split(",")):
        result = run_voxel_size(voxel_size, simulator, geometry, args.decisions, args.repeats,
                                exhaustive=not args.no_exhaustive)
        print(json.dumps(result), flush=True)
        tag = f"{round(voxel_size * 1000)}mm"
        for suffix in ("", "_tilted"):
            summary[f"plan_ms_{tag}{suffix}"] = round(result["plan_ms" + suffix], 2)
            summary[f"plan_ms_min_{tag}{suffix}"] = round(result["plan_ms_min" + suffix], 2)
            if "quality_ratio" + suffix in result:
                summary[f"quality_ratio_{tag}{suffix}"] = round(result["quality_ratio" + suffix], 4)
        summary[f"priority_ms_{tag}"] = round(result["priority_ms_tilted"], 2)
        summary[f"register_fps_{tag}"] = round(result["register_fps"], 1)
        summary[f"analyze_fps_{tag}"] = round(result["analyze_fps"], 1)
    if "register_fps_1mm" in summary:
        summary["analyze_fps"] = summary["analyze_fps_1mm"]
    summary["load_average"] = round(os.getloadavg()[0], 2)
    summary["register_note"] = "register_fps: 459×394 frames already analysed; analysis excluded (analyze_fps)"
    print(json.dumps(summary))
    return 0


def _cores() -> int:
    return len(os.sched_getaffinity(0))


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            return next(line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.machine()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
