"""Benchmark of the C++ scan-plane estimator: runs the compiled ``bench_scan_plane``.

It times PCA normals for 1,000 blurred voxels in a 20,000-point inner surface (goal ≤ 50 ms)
and the full scan-plane estimate; the binary prints the JSON line that ends the output.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys

BINARY = "bench_scan_plane"


def find_binary() -> pathlib.Path | None:
    """The benchmark built by catkin_make (devel or install space), if any."""
    try:
        from catkin.find_in_workspaces import find_in_workspaces
    except ImportError:
        return None
    found = find_in_workspaces(project="freehand_us_guide", path=BINARY, first_match_only=True)
    return pathlib.Path(found[0]) if found else None


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench normals", description=__doc__)
    parser.add_argument("--binary", type=pathlib.Path, help=f"path of {BINARY} (default: found by catkin)")
    parser.add_argument("--repeats", type=int, default=21, help="timed repeats, the median is reported")
    args = parser.parse_args(argv)
    binary = args.binary or find_binary()
    if binary is None or not binary.is_file():
        print(f"{BINARY} not found: build with catkin_make -DCMAKE_BUILD_TYPE=Release and source "
              "devel/setup.bash, or pass --binary", file=sys.stderr)
        return 1
    result = subprocess.run([str(binary), "--repeats", str(args.repeats)], capture_output=True, text=True)
    sys.stdout.write(result.stdout)
    sys.stderr.write(result.stderr)
    if result.returncode != 0:
        return result.returncode
    try:
        json.loads(result.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        print(f"{binary} did not end with a JSON line", file=sys.stderr)
        return 1
    return 0
