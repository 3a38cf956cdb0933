"""Benchmarks, run as ``rosrun freehand_us_guide bench NAME``; each prints one JSON line last."""
import importlib
import sys

NAMES = ("sim", "planner", "normals", "reconstruct", "analysis")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in NAMES:
        print(f"usage: bench {{{','.join(NAMES)}}} [options]", file=sys.stderr)
        return 2
    module = importlib.import_module(f"{__name__}.{argv[0]}")
    return module.main(argv[1:])
