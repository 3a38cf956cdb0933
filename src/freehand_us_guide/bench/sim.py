"""Benchmark of the B-mode simulator: frames per second on one core along a sweep over the
thesis phantom (459×394 linear image, and a curvilinear fan for comparison)."""
import os

# One core, as promised by the figure; effective when this module loads before numpy/numba.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from ..geometry import ImageGeometry, upright_probe_pose  # noqa: E402
from ..simulation import BModeSimulator, RendererConfig, load_phantom  # noqa: E402

PHANTOM = pathlib.Path(__file__).resolve().parents[3] / "config" / "phantom_thesis.yaml"


def _frame_times(simulator: BModeSimulator, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Wall-clock and CPU seconds per frame along a linear sweep across the phantom, rocking
    slightly as a hand does (CPU time stays meaningful when other jobs share the cores)."""
    ys = np.linspace(-0.05, 0.05, frames)
    poses = [upright_probe_pose(0.005 * np.sin(i / 7.0), y, -0.10, 0.05 * np.sin(i / 11.0), 0.1 * np.sin(i / 5.0))
             for i, y in enumerate(ys)]
    simulator.render(poses[0])  # JIT compilation and caches
    wall, cpu = np.empty(frames), np.empty(frames)
    for i, pose in enumerate(poses):
        start, start_cpu = time.perf_counter(), time.process_time()
        simulator.render(pose)
        wall[i], cpu[i] = time.perf_counter() - start, time.process_time() - start_cpu
    return wall, cpu


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench sim", description=__doc__)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--phantom", default=str(PHANTOM))
    args = parser.parse_args(argv)

    start = time.perf_counter()
    phantom = load_phantom(args.phantom)
    linear = BModeSimulator(phantom, ImageGeometry(), RendererConfig())
    construction = time.perf_counter() - start
    linear_times, linear_cpu = _frame_times(linear, args.frames)
    fan = BModeSimulator(phantom, ImageGeometry(kind="curvilinear", radius=0.04, fan_angle=np.radians(60.0)))
    fan_times, _ = _frame_times(fan, args.frames)
    result = {
        "sim_fps_459x394": round(float(1.0 / np.median(linear_times)), 1),
        "sim_frame_ms_median": round(float(np.median(linear_times) * 1e3), 2),
        "sim_frame_ms_p95": round(float(np.percentile(linear_times, 95) * 1e3), 2),
        "sim_cpu_fps_459x394": round(float(1.0 / np.median(linear_cpu)), 1),
        "sim_fps_curvilinear_459x394": round(float(1.0 / np.median(fan_times)), 1),
        "sim_construction_s": round(construction, 2),
        "frames": args.frames,
        "scan_lines": linear.config.scan_lines,
        "threads": 1,
    }
    print(f"rendered {args.frames} frames per probe along a sweep over {phantom.name}")
    print(json.dumps(result))
    return 0
