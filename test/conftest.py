"""Lets pytest import the core from the source tree when it runs outside a catkin workspace."""
import pathlib
import sys

SRC = pathlib.Path(__file__).resolve().parents[1] / "src"
if str(SRC) not in sys.path:
    sys.path.insert(0, str(SRC))

# rostest drivers are run by rostest, not by pytest.
collect_ignore_glob = ["rostest/*"]
