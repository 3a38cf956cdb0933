"""Benchmarks, run as ``rosrun freehand_us_guide bench NAME``; each prints one JSON line last."""
import importlib
import sys

NAMES = ("sim", "planner", "normals", "reconstruct", "analysis", "soak", "scale")
# name → (module, function) where it is not the module's main.
ENTRIES = {"soak": ("soak", "soak_main"), "scale": ("soak", "scale_main")}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in NAMES:
        print(f"usage: bench {{{','.join(NAMES)}}} [options]", file=sys.stderr)
        return 2
    module_name, function = ENTRIES.get(argv[0], (argv[0], "main"))
    module = importlib.import_module(f"{__name__}.{module_name}")
    return getattr(module, function)(argv[1:])
