"""package.xml declares every package the code uses, and CMakeLists.txt asks PCL only for the
components the C++ includes (no ROS needed: the sources are parsed, nothing is imported).

Python: every top-level module imported in src/, scripts/ (run time) and test/ (tests) maps to a
ROS package or a rosdep key that must be declared; the standard library and the package itself
are skipped; a module the map does not know fails the test, so a new dependency cannot slip in
unnoticed. Also the ROS tools started as subprocesses, the nodes of the launch files, and the
C++ includes (the exported header's dependencies must be build_export_depend).
"""
import ast
import pathlib
import re
import sys
import xml.etree.ElementTree as ET

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = "freehand_us_guide"

# Python module → rosdep key (non-ROS libraries, Debian python3-* packages).
PYTHON_KEYS = {
    "numpy": "python3-numpy", "scipy": "python3-scipy", "numba": "python3-numba",
    "yaml": "python3-yaml", "cv2": "python3-opencv", "nibabel": "python3-nibabel",
    "matplotlib": "python3-matplotlib", "rospkg": "python3-rospkg", "pytest": "python3-pytest",
    "PIL": "python3-pil",
}
# Python module → ROS package, where the names differ (otherwise a ROS module is its package).
ROS_MODULES = {"tf2": "tf2_py"}
ROS_PACKAGES = {
    "rospy", "rosbag", "rosgraph", "roslaunch", "rostest", "rosunit", "genpy", "catkin",
    "tf2_ros", "tf2_py", "tf2_msgs", "std_msgs", "std_srvs", "geometry_msgs", "sensor_msgs",
    "visualization_msgs", "diagnostic_msgs", "rosgraph_msgs", "nav_msgs", "dynamic_reconfigure",
    "message_filters", "actionlib", "interactive_markers", "cv_bridge", "tf", "rosnode", "rostopic",
    "rosservice", "rosparam",
}
# Installed by `make deps` from PyPI into .venv (no rosdep key); the nodes that need it say so.
PIP_ONLY = {"pyigtl"}
# ROS command-line tools the Python code starts as subprocesses → their package.
COMMANDS = {"roslaunch": "roslaunch", "roscore": "roslaunch", "rosbag": "rosbag", "rosrun": "rosbash",
            "rostopic": "rostopic", "rosparam": "rosparam", "rosnode": "rosnode"}
# C++ include directory → package / rosdep key.
CPP_KEYS = {"ros": "roscpp", "pcl": "libpcl-all-dev", "Eigen": "eigen", "gtest": "gtest"}

RUN = ("depend", "exec_depend")
BUILD = ("depend", "build_depend")
EXPORT = ("depend", "build_export_depend")
TEST = ("depend", "exec_depend", "test_depend")


def declared() -> dict[str, set[str]]:
    root = ET.parse(ROOT / "package.xml").getroot()
    tags = {}
    for element in root:
        if isinstance(element.tag, str):
            tags.setdefault(element.tag, set()).add(element.text.strip())
    return tags


def python_files(folder: str) -> list[pathlib.Path]:
    files = []
    for path in sorted((ROOT / folder).rglob("*")):
        if not path.is_file() or "__pycache__" in path.parts:
            continue
        if path.suffix == ".py" or (not path.suffix and path.read_bytes()[:30].startswith(b"#!")
                                    and b"python" in path.read_bytes()[:30]):
            files.append(path)
    return files


def imported_modules(paths) -> dict[str, list[str]]:
    """Top-level module → the files importing it (absolute imports only)."""
    found: dict[str, list[str]] = {}
    for path in paths:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                found.setdefault(name.split(".")[0], []).append(str(path.relative_to(ROOT)))
    return found


def key_of(module: str) -> str | None:
    """The package.xml entry a module needs; None for the standard library and this package."""
    if module in sys.stdlib_module_names or module in (PACKAGE, "__future__"):
        return None
    if module in PYTHON_KEYS:
        return PYTHON_KEYS[module]
    if module in ROS_MODULES:
        return ROS_MODULES[module]
    if module in ROS_PACKAGES:
        return module
    if module in PIP_ONLY:
        return None
    return f"<unknown module {module!r}: add it to PYTHON_KEYS, ROS_PACKAGES or PIP_ONLY>"


def missing(modules: dict[str, list[str]], kinds: tuple, tags: dict) -> list[str]:
    allowed = set().union(*(tags.get(kind, set()) for kind in kinds))
    problems = []
    for module, files in sorted(modules.items()):
        key = key_of(module)
        if key is not None and key not in allowed:
            problems.append(f"{key} (import {module} in {files[0]}) not in {'/'.join(kinds)}")
    return problems


def test_every_python_import_of_the_code_is_an_exec_dependency():
    modules = imported_modules(python_files("src") + python_files("scripts"))
    assert {"rospy", "numpy", "rosbag", "tf2_msgs"} <= set(modules)   # the scan sees the code
    assert missing(modules, RUN, declared()) == []


def test_every_python_import_of_the_tests_is_declared():
    modules = imported_modules(python_files("test"))
    # Helpers shared by test modules, and the example senders the tests run.
    local = {path.stem for path in python_files("test") + python_files("examples")}
    modules = {name: files for name, files in modules.items() if name not in local}
    assert "pytest" in modules
    assert missing(modules, TEST, declared()) == []


def test_ros_tools_started_as_subprocesses_are_exec_dependencies():
    tags = declared()
    allowed = set().union(*(tags.get(kind, set()) for kind in RUN))
    pattern = re.compile(r"""\[\s*["'](%s)["']""" % "|".join(COMMANDS))
    used = {}
    for path in python_files("src") + python_files("scripts"):
        for command in pattern.findall(path.read_text()):
            used.setdefault(COMMANDS[command], str(path.relative_to(ROOT)))
    assert "roslaunch" in used   # demo and the evaluation start roslaunch and roscore
    assert {package: where for package, where in used.items() if package not in allowed} == {}


def test_launch_file_packages_are_declared():
    tags = declared()
    problems = []
    for folder, kinds in (("launch", RUN), ("test", TEST)):
        allowed = set().union(*(tags.get(kind, set()) for kind in kinds)) | {PACKAGE}
        for path in sorted((ROOT / folder).glob("*.launch")) + sorted((ROOT / folder).glob("*.test")):
            text = path.read_text()
            for package in set(re.findall(r'pkg="([^"]+)"', text)) | set(re.findall(r"\$\(find ([^)\s]+)\)", text)):
                if package not in allowed:
                    problems.append(f"{package} ({path.relative_to(ROOT)})")
    assert problems == []


def cpp_includes(paths) -> set[str]:
    keys = set()
    for path in paths:
        for header in re.findall(r"#include\s*[<\"]([^>\"]+)[>\"]", path.read_text()):
            if "/" in header:
                top = header.split("/")[0]
                if top != PACKAGE:
                    keys.add(CPP_KEYS.get(top, top))
    return keys


def test_cpp_includes_are_build_dependencies_and_the_header_ones_exported():
    tags = declared()
    build = set().union(*(tags.get(kind, set()) for kind in BUILD))
    export = set().union(*(tags.get(kind, set()) for kind in EXPORT))
    sources = cpp_includes(sorted((ROOT / "src").glob("*.cpp")))
    headers = cpp_includes(sorted((ROOT / "include").rglob("*.h")))
    assert {"roscpp", "libpcl-all-dev"} <= sources and {"libpcl-all-dev", "eigen"} <= headers
    assert sorted((sources | headers) - build) == []
    assert sorted(headers - export) == []
    tests = cpp_includes(sorted((ROOT / "test").glob("*.cpp")))
    assert sorted(tests - build - tags.get("test_depend", set())) == []


def test_cmake_asks_pcl_only_for_the_components_the_cpp_includes():
    """pcl/<module>/... headers need that PCL module; top-level pcl/*.h are in common."""
    used = {"common"}
    for path in sorted((ROOT / "src").glob("*.cpp")) + sorted((ROOT / "include").rglob("*.h")):
        for header in re.findall(r"#include\s*<pcl/([^>]+)>", path.read_text()):
            if "/" in header:
                used.add(header.split("/")[0])
    match = re.search(r"find_package\(PCL[^)]*COMPONENTS([^)]*)\)", (ROOT / "CMakeLists.txt").read_text())
    assert match, "CMakeLists.txt: find_package(PCL ... COMPONENTS ...) not found"
    assert set(match.group(1).split()) == used


@pytest.mark.parametrize("module, key", [("os", None), ("freehand_us_guide", None), ("cv2", "python3-opencv"),
                                         ("tf2", "tf2_py"), ("rospy", "rospy"), ("pyigtl", None)])
def test_the_module_map(module, key):
    assert key_of(module) == key
    assert key_of("surely_not_a_module").startswith("<unknown")


def test_a_missing_declaration_is_reported():
    tags = declared()
    tags["exec_depend"] = tags["exec_depend"] - {"tf2_msgs"}
    problems = missing(imported_modules(python_files("src")), RUN, tags)
    assert len(problems) == 1 and problems[0].startswith("tf2_msgs (import tf2_msgs in src/")
