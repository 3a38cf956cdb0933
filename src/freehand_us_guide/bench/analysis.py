"""Benchmark of the image analysis (ImageAnalyzer.analyze), one core.

Real: the 21 frames of PLUS's SpinePhantomFreehand.igs.mha at their native 820×616, with the
pixel size of the NN_MEAN config's Image→Probe calibration and the region ``analyze`` would use
(detected over the frames, within the config's clip rectangle). Simulated: frames of the thesis
phantom (459×394 linear, 0.15 mm), rendered once before timing along a hand-like sweep.
Both use the ``analysis:`` section of config/guide.yaml, as calculation_node does. One untimed
pass warms up; then passes over the frames repeat until at least ``--seconds`` of analysis has
been timed; fps = 1 / the median time of one frame. The last line printed is one JSON object.
"""
import os

# One core, as promised by the figure; effective when this module loads before numpy/numba.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from ..config import from_mapping, load_yaml  # noqa: E402
from ..geometry import ImageGeometry, upright_probe_pose  # noqa: E402
from ..image_analysis import AnalysisConfig, ImageAnalyzer  # noqa: E402
from ..io.plus import plus_data_dir  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[3]
DEFAULT_DATA = plus_data_dir()
SEQUENCE = "SpinePhantomFreehand.igs.mha"
PLUS_CONFIG = "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"


def time_frames(analyzer: ImageAnalyzer, frames, seconds: float, min_passes: int = 3) -> dict:
    """Per-frame wall and CPU times of ``analyzer.analyze`` over passes of ``frames``."""
    for frame in frames:   # warm-up: JIT compilation, caches, first-touch allocations
        analyzer.analyze(frame)
    wall, cpu = [], []
    passes = 0
    while passes < min_passes or sum(wall) < seconds:
        for frame in frames:
            start, start_cpu = time.perf_counter(), time.process_time()
            analyzer.analyze(frame)
            wall.append(time.perf_counter() - start)
            cpu.append(time.process_time() - start_cpu)
        passes += 1
    wall, cpu = np.array(wall), np.array(cpu)
    return {"fps": float(1.0 / np.median(wall)), "frame_ms_median": float(np.median(wall) * 1e3),
            "frame_ms_p95": float(np.percentile(wall, 95) * 1e3), "cpu_fps": float(1.0 / np.median(cpu)),
            "frames": len(frames), "passes": passes, "timed_s": float(wall.sum())}


def real_frames(data: pathlib.Path) -> tuple:
    """Spine frames (MF), their geometry and the region analyze uses."""
    from ..analyze_cli import _plus_spacing_and_clip
    from ..io.plus import read_plus_sequence

    frames = read_plus_sequence(data / SEQUENCE).images
    (spacing_u, spacing_v), clip = _plus_spacing_and_clip(str(data / PLUS_CONFIG))
    rows, columns = frames.shape[1:]
    geometry = ImageGeometry(rows=rows, columns=columns, spacing_u=spacing_u, spacing_v=spacing_v)
    try:
        from ..image_region import detect_region
        region = np.asarray(detect_region(frames), dtype=bool)
    except ImportError:
        region = np.ones((rows, columns), dtype=bool)
    if clip is not None:
        x, y, w, h = clip
        inside = np.zeros_like(region)
        inside[y:y + h, x:x + w] = True
        region &= inside
    return [np.ascontiguousarray(f) for f in frames], geometry, region


def simulated_frames(count: int, phantom: pathlib.Path) -> tuple:
    from ..simulation import BModeSimulator, RendererConfig, load_phantom

    geometry = ImageGeometry()
    simulator = BModeSimulator(load_phantom(phantom), geometry, RendererConfig())
    ys = np.linspace(-0.05, 0.05, count)
    poses = [upright_probe_pose(0.005 * np.sin(i / 7.0), y, -0.10, 0.05 * np.sin(i / 11.0), 0.1 * np.sin(i / 5.0))
             for i, y in enumerate(ys)]
    return [np.ascontiguousarray(simulator.render(pose), dtype=np.uint8) for pose in poses], geometry


def _analyzer(geometry: ImageGeometry, config: AnalysisConfig, region) -> ImageAnalyzer:
    if region is None:
        return ImageAnalyzer(geometry, config)
    return ImageAnalyzer(geometry, config, region=region)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench analysis", description=__doc__.splitlines()[0],
                                     epilog="\n".join(__doc__.splitlines()[1:]),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=pathlib.Path, default=DEFAULT_DATA,
                        help="folder with the PLUS data (default: ../shared/data/plus)")
    parser.add_argument("--config", type=pathlib.Path, default=ROOT / "config" / "guide.yaml",
                        help="YAML with the analysis: section")
    parser.add_argument("--phantom", type=pathlib.Path, default=ROOT / "config" / "phantom_thesis.yaml")
    parser.add_argument("--sim-frames", type=int, default=60, help="simulated frames (at least 50)")
    parser.add_argument("--seconds", type=float, default=2.0, help="timed analysis per set, at least")
    args = parser.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    config = from_mapping(AnalysisConfig, load_yaml(str(args.config)).get("analysis"), "analysis")
    result: dict = {}
    if (args.data / SEQUENCE).is_file() and (args.data / PLUS_CONFIG).is_file():
        frames, geometry, region = real_frames(args.data)
        real = time_frames(_analyzer(geometry, config, region), frames, args.seconds)
        print(f"real: {real['frames']} frames of {geometry.rows}×{geometry.columns}, "
              f"{geometry.spacing_u * 1e3:.4f}×{geometry.spacing_v * 1e3:.4f} mm, "
              f"region {np.count_nonzero(region)} px: {json.dumps(real)}", flush=True)
        result.update({"analysis_fps_real_820x616": round(real["fps"], 1),
                       "analysis_frame_ms_real_median": round(real["frame_ms_median"], 2),
                       "analysis_frame_ms_real_p95": round(real["frame_ms_p95"], 2),
                       "analysis_cpu_fps_real_820x616": round(real["cpu_fps"], 1),
                       "real_frames": real["frames"], "real_passes": real["passes"]})
    else:
        print(f"bench analysis: {args.data / SEQUENCE} or its config not found; real frames skipped", flush=True)
        result["analysis_fps_real_820x616"] = None
    frames, geometry = simulated_frames(max(50, args.sim_frames), args.phantom)
    sim = time_frames(_analyzer(geometry, config, None), frames, args.seconds)
    print(f"sim: {sim['frames']} frames of {geometry.rows}×{geometry.columns}: {json.dumps(sim)}", flush=True)
    result.update({"analysis_fps_sim_459x394": round(sim["fps"], 1),
                   "analysis_frame_ms_sim_median": round(sim["frame_ms_median"], 2),
                   "analysis_frame_ms_sim_p95": round(sim["frame_ms_p95"], 2),
                   "analysis_cpu_fps_sim_459x394": round(sim["cpu_fps"], 1),
                   "sim_frames": sim["frames"], "sim_passes": sim["passes"],
                   "threads": 1, "load_average": round(os.getloadavg()[0], 2)})
    print(json.dumps(result))
    return 0
