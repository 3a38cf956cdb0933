"""Lets pytest import the core from the source tree when it runs outside a catkin workspace.

Inside the workspace (catkin run_tests) the devel space's package relay is used instead, which
also carries the generated messages.
"""
import importlib.util
import pathlib
import sys

if importlib.util.find_spec("freehand_us_guide") is None:
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "src"))

# rostest drivers are run by rostest, not by pytest.
collect_ignore_glob = ["rostest/*"]
