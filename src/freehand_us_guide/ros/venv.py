"""PyPI-only packages (pyigtl) live in the repository's ./.venv, made by `make deps` with
--system-site-packages; the nodes run on /usr/bin/python3 (ROS) and add its site-packages."""
from __future__ import annotations

import glob
import importlib
import os
import pathlib
import sys


def venv_candidates() -> list[pathlib.Path]:
    here = pathlib.Path(os.path.realpath(__file__))
    roots = [pathlib.Path(os.environ["FREEHAND_US_GUIDE_VENV"])] if os.environ.get("FREEHAND_US_GUIDE_VENV") else []
    roots.append(here.parents[3] / ".venv")          # <repo>/src/freehand_us_guide/ros/venv.py
    return roots


def import_from_venv(module: str):
    """Import ``module``, from ./.venv when the system does not have it; a clear error otherwise."""
    try:
        return importlib.import_module(module)
    except ImportError:
        pass
    for root in venv_candidates():
        for site in glob.glob(str(root / "lib" / "python3*" / "site-packages")):
            if site not in sys.path:
                sys.path.append(site)
    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise ImportError(f"the Python package '{module}' is missing ({error}); run `make deps` in the "
                          f"freehand_us_guide repository (it installs it into .venv; looked in "
                          f"{', '.join(str(r) for r in venv_candidates())})") from None
