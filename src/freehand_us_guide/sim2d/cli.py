"""sim2d: rerun the thesis's 2D studies (Chapter 3) and write their figures.

    sim2d [--world straight|ultrasound|both] [--out DIR] [--pixel-size M] [--frames N]
"""
from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

import numpy as np

from .. import voxel_state
from .figures import write_envelope, write_sequence
from .greedy import GreedyConfig, GreedyResult, GreedySearch
from .wave import BModeLine, UltrasoundScanner, echo_times, lowpass
from .worlds import WORLDS, StraightBeamScanner, World

UNKNOWN_COLOUR = {"straight": "black", "ultrasound": "0.55"}


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="sim2d", description=__doc__.splitlines()[0])
    parser.add_argument("--world", choices=("straight", "ultrasound", "both"), default="both")
    parser.add_argument("--out", type=pathlib.Path, default=None,
                        help="output folder (default ./results/sim2d/<world>/; with --world both, "
                             "OUT/<world>/)")
    parser.add_argument("--pixel-size", type=float, default=1e-4,
                        help="m, pixel and candidate spacing (default 1e-4, thesis §3.2)")
    parser.add_argument("--frames", type=int, default=2, help="intermediate steps drawn (default 2)")
    return parser.parse_args(argv)


def run_world(world: World, config: GreedyConfig) -> tuple[GreedyResult, object]:
    scanner = StraightBeamScanner(world) if world.name == "straight" else UltrasoundScanner(world)
    return GreedySearch(world.grid, config).run(scanner), scanner


def summary(world: World, result: GreedyResult, seconds: float) -> str:
    total = result.state.size
    known = total - result.unknown_pixels
    lines = [f"{world.name}: {result.steps} steps after an initial scan of {len(result.initial_poses)} beams; "
             f"stopped: {result.stop_reason}",
             f"  known fraction {result.known_fraction:.4f} ({known} of {total} pixels); "
             f"{result.unknown_pixels} pixels left unknown; {seconds:.1f} s"]
    target = world.truth() == voxel_state.INCLUSION
    found = result.state == voxel_state.INCLUSION
    lines.append(f"  target: {np.count_nonzero(found & target) / np.count_nonzero(target):.1%} of its pixels "
                 f"marked target; {np.count_nonzero(found & ~target)} other pixels marked target")
    return "\n".join(lines)


def envelope_figure(scanner: UltrasoundScanner, out: pathlib.Path) -> pathlib.Path:
    """Fig. 3-5 for a straight-down beam beside the strip, through the circle."""
    target, strip = scanner.world.target, scanner.world.obstacle
    x = np.array([0.5 * (strip.x_range[1] + target.center[0] + target.semi_axes[0])])
    theta = np.array([math.pi / 2.0])
    echo, _, _ = scanner.echoes(x, theta)
    line, length = scanner.lines(x, theta)
    inside = line.depth <= length[0]
    times = echo_times(scanner.config, echo.shape[1])[inside]
    return write_envelope(times, echo[0][inside], lowpass(echo, scanner.config)[0][inside],
                          BModeLine(line.depth[inside], line.amplitude[0][inside]), out / "g_envelope.png")


def main(argv: list[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    names = ("straight", "ultrasound") if args.world == "both" else (args.world,)
    config = GreedyConfig(position_step=args.pixel_size, initial_step=args.pixel_size)
    try:
        config.validate()
        worlds = [WORLDS[name](args.pixel_size) for name in names]
    except ValueError as error:
        print(f"sim2d: {error}", file=sys.stderr)
        return 2
    for world in worlds:
        out = args.out / world.name if args.out is not None and len(worlds) > 1 else args.out
        out = out if out is not None else pathlib.Path("results") / "sim2d" / world.name
        started = time.monotonic()
        result, scanner = run_world(world, config)
        seconds = time.monotonic() - started
        files = write_sequence(result, world, out, UNKNOWN_COLOUR[world.name], args.frames)
        if isinstance(scanner, UltrasoundScanner):
            files.append(envelope_figure(scanner, out))
        np.save(out / "map.npy", result.state)
        print(summary(world, result, seconds))
        print(f"  {len(files)} figures and map.npy in {out}/")
    return 0
