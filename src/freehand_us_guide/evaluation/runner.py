"""Complete simulated sessions through the product's launch file, one at a time, each against its
own ROS master on a free port, scored with evaluation.metrics.

Per run: roscore, ``roslaunch --wait freehand_us_guide guide.launch rviz:=false ...`` with the
run's phantom, strategy, voxel size and seed, and a watcher process (rospy cannot join a second
master in one process) that records every suggested path from /guide/scan_path and the latest
/guide/status until the calculation node reports DONE and has written summary.json. A run whose
node dies, whose roslaunch exits early or that does not finish within the timeout is recorded
as failed with the reason, never dropped.
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np
import yaml

from ..io.map_io import load_map
from ..probe import ProbeSetup
from ..voxel_map import RoiConfig
from .. import reach
from . import metrics

OPERATOR_START = np.array([0.0, 0.0, -0.10])   # operator_node's default ~start_position, m
STOP_TIMEOUT = 20.0                            # s for roslaunch / roscore to stop after SIGINT


@dataclass(frozen=True)
class RunSpec:
    phantom: str          # name, as in the phantom YAML
    phantom_path: str     # the phantom YAML
    strategy: str
    voxel_size: float     # m
    seed: int

    @property
    def key(self) -> str:
        return f"{self.phantom}-{self.strategy}-{self.voxel_size * 1000:g}mm-seed{self.seed}"


@dataclass(frozen=True)
class RunnerConfig:
    simulation_config: str         # renderer + operator YAML given to guide.launch
    guide_config: str              # calculation_node YAML given to guide.launch
    probe_config: str              # config/probe.yaml (image geometry for ground truth)
    timeout: float = 900.0         # s of wall time per session
    cache_dir: str | None = None   # ground-truth cache (None: metrics.default_cache_dir())


def package_dir() -> pathlib.Path:
    """The freehand_us_guide package as ROS finds it (config/, launch/)."""
    import rospkg

    return pathlib.Path(rospkg.RosPack().get_path("freehand_us_guide"))


def truth_inputs(config: RunnerConfig, voxel_size: float) -> tuple[RoiConfig, ProbeSetup, reach.AdmissiblePoses]:
    """RoI (at ``voxel_size``), probe and admissible poses exactly as the nodes read them."""
    from ..ros.params import calculation_config     # the node's own mapping of its parameters

    guide = yaml.safe_load(pathlib.Path(config.guide_config).read_text()) or {}
    node = calculation_config({**guide, "roi": {**guide.get("roi", {}), "voxel_size": voxel_size}})
    probe = ProbeSetup.from_mapping(yaml.safe_load(pathlib.Path(config.probe_config).read_text()))
    return node.roi, probe, reach.AdmissiblePoses.from_planner(node.planner)


def ground_truth_for(spec: RunSpec, config: RunnerConfig) -> metrics.GroundTruth:
    roi, probe, poses = truth_inputs(config, spec.voxel_size)
    phantom = yaml.safe_load(pathlib.Path(spec.phantom_path).read_text())
    cache = pathlib.Path(config.cache_dir) if config.cache_dir else metrics.default_cache_dir()
    return metrics.ground_truth(phantom, roi, probe.image, poses, cache)


# --- the watcher: a process of its own per run (rospy joins one master per process) ---------------
def watch(run_dir: str) -> int:
    """Record suggested paths and the latest status until DONE with summary.json written (0),
    or until the master is gone (1)."""
    import rospy
    from freehand_us_guide.msg import GuideStatus, ScanPath as ScanPathMsg

    from ..ros.conversions import msg_to_scan_path
    from ..ros.demo import wait_for_master

    if not wait_for_master(60.0):
        return 1
    rospy.init_node("evaluation_watch", anonymous=True, disable_signals=True)
    paths: dict[int, np.ndarray] = {}
    latest: list = []
    rospy.Subscriber("/guide/scan_path", ScanPathMsg,
                     lambda m: paths.__setitem__(m.id, msg_to_scan_path(m).poses), queue_size=50)
    rospy.Subscriber("/guide/status", GuideStatus, lambda m: latest.append(m), queue_size=5)
    folder = pathlib.Path(run_dir)
    summary = folder / "summary.json"
    written = -1
    while True:
        if len(paths) != written:
            written = len(paths)
            np.savez_compressed(folder / "paths.npz", **{f"path_{i:03d}": paths[i] for i in sorted(paths)})
        if latest:
            status = latest[-1]
            (folder / "status.json").write_text(json.dumps({
                "phase": status.phase, "coverage": status.coverage, "paths_suggested": status.paths_suggested,
                "paths_completed": status.paths_completed, "images_registered": status.images_registered}))
            if status.phase == "DONE" and summary.exists():
                time.sleep(0.5)        # the last path message, and summary.json completely written
                np.savez_compressed(folder / "paths.npz", **{f"path_{i:03d}": paths[i] for i in sorted(paths)})
                return 0
        time.sleep(0.5)


def _stop(process: subprocess.Popen, signal_number: int = signal.SIGINT) -> None:
    """SIGINT (roslaunch and roscore stop their nodes), then kill the process group it leads if it
    hangs."""
    if process.poll() is not None:
        return
    process.send_signal(signal_number)
    try:
        process.wait(timeout=STOP_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()


def _died(log_path: pathlib.Path) -> str | None:
    """The first 'process has died' line of roslaunch's log, if any."""
    try:
        text = log_path.read_text(errors="replace")
    except OSError:
        return None
    for line in text.splitlines():
        if "process has died" in line:
            return strip_colours(line).strip()
    return None


def strip_colours(text: str) -> str:
    """Text without the terminal colour codes roslaunch writes."""
    return re.sub(r"\x1b\[[0-9;]*m", "", text)


def _launch(spec: RunSpec, run_dir: pathlib.Path, config: RunnerConfig) -> tuple[str, str | None, float]:
    """Run one session; (status, reason, wall seconds)."""
    from ..ros.demo import free_port

    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_HOME=str(run_dir / "ros_home"))
    # Sessions run without the stop rule: the report replays it at any threshold (stopping only
    # cuts a session short; the paths before are the same).
    guide = yaml.safe_load(pathlib.Path(config.guide_config).read_text()) or {}
    guide.setdefault("session", {})["min_gain_rate"] = 0.0
    guide_config = run_dir / "guide.yaml"
    guide_config.write_text(yaml.safe_dump(guide, sort_keys=False))
    command = ["roslaunch", "--wait", "freehand_us_guide", "guide.launch", "rviz:=false",
               f"voxel_size:={spec.voxel_size}", f"results_dir:={run_dir}", f"strategy:={spec.strategy}",
               f"seed:={spec.seed}", f"phantom:={spec.phantom_path}",
               f"simulation_config:={config.simulation_config}", f"guide_config:={guide_config}",
               # The evaluation keeps the map snapshots; a recording of every run's images would fill the disk.
               "record:=false", f"sessions:={run_dir / 'sessions'}"]
    log_path = run_dir / "launch.log"
    started = time.monotonic()
    with open(log_path, "w", encoding="utf-8") as log:
        master = subprocess.Popen(["roscore", "-p", str(port)], stdout=log, stderr=subprocess.STDOUT, env=env,
                                  start_new_session=True)
        launch = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        watcher = subprocess.Popen([sys.executable, "-m", __name__, str(run_dir)], stdout=log,
                                   stderr=subprocess.STDOUT, env=env, start_new_session=True)
        status, reason = "failed", None
        try:
            while True:
                elapsed = time.monotonic() - started
                if watcher.poll() is not None:
                    if watcher.returncode == 0 and (run_dir / "summary.json").exists():
                        status = "ok"
                    else:
                        reason = f"watcher ended without a summary (exit code {watcher.returncode})"
                    break
                died = _died(log_path)
                if died:
                    reason = f"a node died: {died}"
                    break
                if launch.poll() is not None:
                    reason = f"roslaunch exited with code {launch.returncode} before DONE"
                    break
                if elapsed > config.timeout:
                    last = (run_dir / "status.json").read_text() if (run_dir / "status.json").exists() else "{}"
                    reason = f"timeout: no DONE within {config.timeout:.0f} s (last status {last})"
                    break
                time.sleep(1.0)
        finally:
            _stop(watcher, signal.SIGTERM)     # a plain Python process: SIGINT may be ignored in background
            _stop(launch)
            _stop(master)
    return status, reason, time.monotonic() - started


def load_snapshots(run_dir: pathlib.Path) -> list:
    """The voxel map after every completed path, in path order."""
    return [load_map(p) for p in sorted((run_dir / "maps").glob("map_after_path_*.npz"))]


def load_paths(run_dir: pathlib.Path, suggested: int) -> list[np.ndarray] | None:
    """Poses of every suggested path in order; None when the watcher missed one."""
    path_file = run_dir / "paths.npz"
    if not path_file.exists():
        return None
    with np.load(path_file) as archive:
        names = sorted(archive.files)
        if len(names) != suggested:
            return None
        return [archive[name] for name in names]


def score_run(spec: RunSpec, run_dir: pathlib.Path, config: RunnerConfig) -> dict:
    """Metrics of a finished run from its summary.json, map snapshots and recorded paths."""
    summary = json.loads((run_dir / "summary.json").read_text())
    snapshots = load_snapshots(run_dir)
    paths = load_paths(run_dir, len(summary.get("paths", [])))
    truth = ground_truth_for(spec, config)
    result = metrics.session_metrics(summary, snapshots, truth, paths, OPERATOR_START)
    result["ground_truth"] = truth.counts()
    result["phase"] = summary.get("phase")
    return result


def _commit() -> str | None:
    """The package's git commit (plus '+modified' for a dirty tree), to trace a run to its code."""
    try:
        folder = pathlib.Path(__file__).resolve().parent
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=folder, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=folder,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("+modified" if dirty else "")


def run(spec: RunSpec, out_dir: pathlib.Path, config: RunnerConfig) -> dict:
    """One run, launched and scored; the record says why when it failed."""
    run_dir = (out_dir / "runs" / spec.key).resolve()
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    record = {"key": spec.key, **asdict(spec), "status": "failed", "reason": None, "wall_time": None,
              "run_dir": str(run_dir), "metrics": None, "finished_at": None, "commit": _commit(),
              "simulation_config": config.simulation_config, "guide_config": config.guide_config}
    try:
        status, reason, wall = _launch(spec, run_dir, config)
        record.update(status=status, reason=reason, wall_time=wall)
        if status == "ok":
            record["metrics"] = score_run(spec, run_dir, config)
            shutil.rmtree(run_dir / "ros_home", ignore_errors=True)   # node logs duplicate launch.log
    except Exception as error:     # noqa: BLE001 (a broken run is recorded, the evaluation goes on)
        record.update(status="failed", reason=f"{type(error).__name__}: {error}")
    record["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    return record


if __name__ == "__main__":
    sys.exit(watch(sys.argv[1]))
