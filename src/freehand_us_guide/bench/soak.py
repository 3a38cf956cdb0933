"""Soak and scale benchmarks of a long and a fine session (issue 17, item 6); not timed tests.

``bench soak`` runs the real calculation_node (and probe_frames) against a private roscore on a
free loopback port, with config/probe.yaml in /probe and config/guide.yaml in /calculation_node
as guide.launch loads them (roi/voxel_size from ``--voxel-size``, no results_dir, the session
folder in a scratch directory). It publishes ``--rate`` mono8 459×394 frames a second for
``--minutes``: B-mode frames of the thesis phantom, rendered once before the soak at poses along
a slow figure of eight over the region of interest (a few mm/s, yaw and tilt rocking), cycled by
their place on that loop, each with its map → camera_link tf at the image's stamp (and one
between frames: the tracker runs at twice the frame rate). Every ``--confirm-period`` s the
suggested path is confirmed, so the node also plans; /guide/markers has a subscriber (raw bytes,
as an RViz would cost the node, without our deserialising them). The node's RSS is sampled from
/proc every ``--sample-period`` s; /guide/status gives images registered, drops by reason and
the latency from an image's stamp to its registration (median and p99 of the last 1000).

``bench scale`` is in-process, without ROS: on a 0.5 mm map of the configured region (6.9 M
voxels) the initial scan and a few guided paths of the thesis phantom are rendered, analysed and
registered with the session, planner and strategy the node uses; it times the next-path
decision (``plan_ms_0p5mm``), the whole path completion the node's main loop waits for,
registration of analysed frames (``register_fps_0p5mm``), the operator display's markers (built
and serialised as rospy publishes them) and the status figures.

Each prints one JSON object as its last line.
"""
from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
import os
import pathlib
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[3]
CONFIG = ROOT / "config"
GOALS = {"soak_rss_growth_mb": ("<=", 50.0), "soak_queue_full": ("<=", 0), "soak_latency_p99_ms": ("<=", 50.0),
         "plan_ms_0p5mm": ("<=", 100.0), "register_fps_0p5mm": (">=", 500.0)}
LATENCY_WINDOW = 1000     # registrations calculation_node's latency figures are taken over
# Drop reasons that count images (the rest count transforms and confirms).
TRANSFORM_OR_CONFIRM = ("bad_transform", "stale_transform", "stale_confirm")


# --- pure helpers (test/test_bench_soak.py) ---------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Loop:
    """The probe's slow figure of eight over the region: x, y in m about ``center``; period in s."""

    center: tuple = (0.0, 0.0)
    amplitude: tuple = (0.035, 0.03)
    period: float = 120.0
    surface_z: float = -0.10
    press: float = 5e-4            # m into the skin, so that every frame is coupled
    yaw: float = 0.35              # rad, amplitude of the yaw rocking
    tilt: float = 0.12             # rad, amplitude of the tilt about the contact line

    def pose(self, t: float) -> np.ndarray:
        """Probe pose in map at time t (s) along the loop."""
        from ..geometry import upright_probe_pose

        phase = 2.0 * math.pi * t / self.period
        x = self.center[0] + self.amplitude[0] * math.sin(phase)
        y = self.center[1] + self.amplitude[1] * math.sin(2.0 * phase)
        return upright_probe_pose(x, y, self.surface_z - self.press, self.yaw * math.sin(phase + 0.7),
                                  self.tilt * math.sin(3.0 * phase))

    def max_speed(self) -> float:
        """m/s, the fastest the probe face moves along the loop."""
        omega = 2.0 * math.pi / self.period
        return omega * math.hypot(self.amplitude[0], 2.0 * self.amplitude[1])


def frame_index(t: float, period: float, count: int) -> int:
    """Which of ``count`` frames, rendered at equal steps of one period, lies nearest time t."""
    return int(round(t / period * count)) % count


def camera_pose(probe_pose: np.ndarray, camera_to_probe: np.ndarray) -> np.ndarray:
    """map → camera_link for a probe pose in map: probe = camera · mount, so camera = probe · mount⁻¹."""
    return probe_pose @ np.linalg.inv(camera_to_probe)


def proc_status(pid: int) -> dict[str, int]:
    """kB figures (VmRSS, VmHWM, RssAnon, ...) and Threads of /proc/<pid>/status."""
    values = {}
    with open(f"/proc/{pid}/status", encoding="ascii") as status:
        for line in status:
            key, _, rest = line.partition(":")
            words = rest.split()
            if key.startswith(("Vm", "Rss")) and words:
                values[key] = int(words[0])
            elif key == "Threads":
                values[key] = int(words[0])
    return values


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, s."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_queue_wait(pid: int) -> float:
    """s the threads of a process spent runnable but waiting for a CPU (/proc/<pid>/task/*/schedstat)."""
    total = 0
    for task in pathlib.Path(f"/proc/{pid}/task").iterdir():
        try:
            total += int((task / "schedstat").read_text().split()[1])
        except (OSError, IndexError, ValueError):
            continue                                   # a thread that ended meanwhile
    return total / 1e9


def rss_summary(samples: list[tuple[float, float]], warmup: float, window: float = 60.0) -> dict:
    """RSS figures (MB) from (elapsed s, MB) samples: start is the first sample at or after warm-up,
    end the last; the slope is a least-squares line through the samples after warm-up, MB/h; the
    median growth compares the medians of the first and the last ``window`` s after warm-up (big
    temporaries come and go between samples)."""
    after = [(t, mb) for t, mb in samples if t >= warmup] or samples[-1:]
    if not after:
        return {}
    times = np.array([t for t, _ in after])
    values = np.array([mb for _, mb in after])
    slope = float(np.polyfit(times, values, 1)[0]) * 3600.0 if len(after) >= 3 and np.ptp(times) > 0 else None
    first = float(np.median(values[times < times[0] + window]))
    last = float(np.median(values[times > times[-1] - window]))
    return {"start": float(values[0]), "end": float(values[-1]), "growth": float(values[-1] - values[0]),
            "max": float(max(mb for _, mb in samples)), "slope_per_h": slope, "samples": len(after),
            "median_growth": last - first}


def goals_met(result: dict) -> dict:
    """For each goal of issue 17 the result has: whether it is met."""
    met = {}
    for key, (relation, bound) in GOALS.items():
        value = result.get(key)
        if value is not None:
            met[key] = bool(value <= bound) if relation == "<=" else bool(value >= bound)
    return met


def load_average() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


# --- rendering the frames ---------------------------------------------------------------------
def render_loop_frames(loop: Loop, count: int, geometry, phantom: pathlib.Path, simulation: pathlib.Path,
                       analysis: dict | None = None) -> tuple[list[np.ndarray], int]:
    """``count`` frames at equal steps along one period of the loop, and how many have contact."""
    from ..config import from_mapping
    from ..image_analysis import AnalysisConfig, ImageAnalyzer
    from ..simulation import BModeSimulator, load_phantom, load_simulation_config

    renderer, _ = load_simulation_config(simulation)
    simulator = BModeSimulator(load_phantom(phantom), geometry, renderer)
    frames = [np.ascontiguousarray(simulator.render(loop.pose(k * loop.period / count)), dtype=np.uint8)
              for k in range(count)]
    analyzer = ImageAnalyzer(geometry, from_mapping(AnalysisConfig, analysis, "analysis"))
    return frames, sum(bool(analyzer.has_contact(frame)) for frame in frames)


def node_tree(commit: str) -> tuple[pathlib.Path, str]:
    """The package source and scripts/calculation_node of ``commit`` in a folder of the temporary
    directory (kept, so that numba's cache beside the source serves the next run), made a whole
    package with the messages built in the workspace: (script, PYTHONPATH entry)."""
    import freehand_us_guide.msg

    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", commit], check=True, capture_output=True,
                         text=True).stdout.strip()
    folder = pathlib.Path(tempfile.gettempdir()) / f"bench_soak_tree_{sha[:12]}"
    package = folder / "src" / "freehand_us_guide"
    if not (folder / "complete").exists():
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "src/freehand_us_guide",
                                  "scripts/calculation_node", "config"], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
        (folder / "complete").touch()
    # The generated modules (msg, srv, cfg, ...) of the workspace's build, as the devel space adds them.
    built = pathlib.Path(freehand_us_guide.msg.__file__).resolve().parents[1]
    for generated in built.iterdir():
        if generated.is_dir() and not generated.name.startswith("__") and not (package / generated.name).exists():
            (package / generated.name).symlink_to(generated)
    return folder / "scripts" / "calculation_node", str(folder / "src")


# Runs a node script under tracemalloc; a thread dumps a snapshot (and the traced total) every period.
TRACEMALLOC_WRAPPER = """
import runpy, sys, threading, time, tracemalloc
script, folder, period = sys.argv[1], sys.argv[2], float(sys.argv[3])
sys.argv = [script] + sys.argv[4:]
tracemalloc.start(8)
started = time.monotonic()
def dump():
    while True:
        time.sleep(period)
        tracemalloc.take_snapshot().dump(f"{folder}/{time.monotonic() - started:08.1f}.snapshot")
threading.Thread(target=dump, daemon=True).start()
runpy.run_path(script, run_name="__main__")
"""


# Runs calculation_node with its main-loop steps and the core calls under them timed (wall and
# thread CPU); writes the figures, and every call slower than 50 ms, as JSON when it ends.
TIMING_WRAPPER = """
import atexit, collections, functools, importlib, json, runpy, sys, threading, time
script, out = sys.argv[1], sys.argv[2]
sys.argv = [script] + sys.argv[3:]
TARGETS = ["freehand_us_guide.ros.calculation_node:CalculationNode." + name for name in (
    "_process_image", "_register", "_pose_at", "_complete", "_answer_confirms", "_track_pose",
    "_publish_status", "_publish_markers", "_publish_voxel_map", "_save_state", "_on_image", "_on_tf")] + [
    "freehand_us_guide.registration:Registrar.register", "freehand_us_guide.image_analysis:ImageAnalyzer.analyze",
    "freehand_us_guide.session:GuideSession.complete_current", "freehand_us_guide.ros.markers:GuideDisplay.markers",
    "freehand_us_guide.voxel_map:VoxelMap.counts", "freehand_us_guide.voxel_map:VoxelMap.coverage"]
stats = collections.defaultdict(lambda: [0, 0.0, 0.0, 0.0])     # calls, wall s, CPU s, max wall s
slow = []
arrivals = []      # s from an image's stamp to its callback here: transport, before the node's queue
started = time.monotonic()
def wrap(target):
    module, _, path = target.partition(":")
    owner_name, name = path.split(".")
    owner = getattr(importlib.import_module(module), owner_name)
    original = getattr(owner, name, None)
    if original is None:
        return
    label = owner_name + "." + name
    @functools.wraps(original)
    def timed(*args, **kwargs):
        if name == "_on_image" and len(arrivals) < 10 ** 6:
            arrivals.append(time.time() - args[1].header.stamp.to_sec())
        wall, cpu = time.perf_counter(), time.thread_time()
        try:
            return original(*args, **kwargs)
        finally:
            wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
            entry = stats[label]
            entry[0] += 1; entry[1] += wall; entry[2] += cpu; entry[3] = max(entry[3], wall)
            if wall > 0.05 and len(slow) < 5000:
                slow.append((round(time.monotonic() - started, 2), label, round(wall * 1e3, 1), round(cpu * 1e3, 1)))
    setattr(owner, name, timed)
import os
if os.environ.get("BENCH_SOAK_FAST_COUNTS"):     # the experiment of docs/benchmarks.md: counts by state
    import numpy as np
    from freehand_us_guide import voxel_state
    from freehand_us_guide.voxel_map import VoxelMap
    def counts(self):
        result = {name: int(np.count_nonzero(self.state == value)) for value, name in voxel_state.NAMES.items()}
        result["blurred"] = int(np.count_nonzero(self.blurred))
        result["weak"] = int(np.count_nonzero(self.weak))
        return result
    VoxelMap.counts = counts
for target in TARGETS:
    wrap(target)
def dump():
    figures = {label: {"calls": c, "wall_ms_mean": round(1e3 * w / c, 3), "cpu_ms_mean": round(1e3 * u / c, 3),
                       "wall_ms_max": round(1e3 * m, 1), "wall_s": round(w, 2), "cpu_s": round(u, 2)}
               for label, (c, w, u, m) in sorted(stats.items()) if c}
    ordered = sorted(arrivals)
    def at(q):
        return round(1e3 * ordered[min(len(ordered) - 1, int(q * len(ordered)))], 2) if ordered else None
    transport = {"median_ms": at(0.5), "p99_ms": at(0.99), "max_ms": at(1.0),
                 "over_50ms": sum(1 for a in arrivals if a > 0.05), "images": len(arrivals)}
    with open(out, "w") as f:
        json.dump({"figures": figures, "image_arrival_delay": transport, "slow_calls": len(slow),
                   "slowest": sorted(slow, key=lambda s: -s[2])[:25], "slow": slow[:400]}, f)
atexit.register(dump)
runpy.run_path(script, run_name="__main__")
"""


def tracemalloc_growth(folder: pathlib.Path, warmup: float, top: int = 8) -> dict:
    """Python allocations of the node: traced MB in the first snapshot after warm-up and the last,
    and the source lines that grew most between them."""
    import tracemalloc

    snapshots = sorted(folder.glob("*.snapshot"))
    if len(snapshots) < 2:
        return {"snapshots": len(snapshots)}
    after = [s for s in snapshots if float(s.stem) >= warmup] or snapshots[-2:]
    first, last = (tracemalloc.Snapshot.load(str(s)) for s in (after[0], snapshots[-1]))
    total = [sum(stat.size for stat in snap.statistics("filename")) / 2 ** 20 for snap in (first, last)]
    growth = last.compare_to(first, "lineno")[:top]
    return {"from_s": float(after[0].stem), "to_s": float(snapshots[-1].stem),
            "traced_mb": [round(total[0], 2), round(total[1], 2)],
            "top_growth": [f"{stat.traceback[0].filename.rsplit('/', 2)[-1]}:{stat.traceback[0].lineno} "
                           f"{stat.size_diff / 2 ** 10:+.0f} kB ({stat.count_diff:+d} blocks)" for stat in growth]}


def node_source(commit: str | None) -> dict:
    """Which calculation_node ran: a commit, or the working tree (and whether its file differs from HEAD)."""
    def git(*words) -> str:
        return subprocess.run(["git", "-C", str(ROOT), *words], capture_output=True, text=True).stdout.strip()

    if commit:
        return {"commit": git("rev-parse", "--short", commit)}
    path = "src/freehand_us_guide/ros/calculation_node.py"
    return {"working_tree_of": git("rev-parse", "--short", "HEAD"),
            "calculation_node_modified": bool(git("status", "--porcelain", "--", path)),
            "calculation_node_sha1": git("hash-object", path)[:12]}


# --- bench soak -------------------------------------------------------------------------------
class Processes:
    """The processes this benchmark started, each the leader of its own session; stopped in reverse."""

    def __init__(self):
        self.started: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, command: list[str], log: pathlib.Path, env: dict) -> subprocess.Popen:
        with open(log, "w", encoding="utf-8") as out:
            process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=env,
                                       start_new_session=True)
        self.started.append((name, process))
        return process

    def stop_all(self, timeout: float = 20.0) -> None:
        for _, process in reversed(self.started):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for _, process in reversed(self.started):
            try:
                process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)     # the group this process leads, nothing else
                process.wait()


class StatusWatch:
    """/guide/status as it comes: the last one, and the worst latency p99 seen after warm-up."""

    def __init__(self, warmup: float, started: float):
        self.warmup, self.started = warmup, started   # warmup: s before a p99 counts as the worst
        self.lock = threading.Lock()
        self.last = None
        self.count = 0
        self.worst_p99 = 0.0          # s, after warm-up
        self.worst_p99_all = 0.0      # s, from the first registration
        self.worst_median = 0.0
        self.p99s: list[float] = []   # after warm-up, one per status
        self.planning_times: list[float] = []   # each decision's, in order
        self.phases: list[tuple[float, str]] = []

    def __call__(self, status) -> None:
        elapsed = time.monotonic() - self.started
        with self.lock:
            self.last, self.count = status, self.count + 1
            if status.images_registered:
                self.worst_p99_all = max(self.worst_p99_all, status.latency_p99)
                if elapsed >= self.warmup:
                    self.worst_p99 = max(self.worst_p99, status.latency_p99)
                    self.worst_median = max(self.worst_median, status.latency_median)
                    self.p99s.append(status.latency_p99)
            if status.last_planning_time and (not self.planning_times
                                              or self.planning_times[-1] != status.last_planning_time):
                self.planning_times.append(status.last_planning_time)
            if not self.phases or self.phases[-1][1] != status.phase:
                self.phases.append((round(elapsed, 1), status.phase))


def _wait_for(predicate, timeout: float, step: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return False


def _confirmer(watch: StatusWatch, period: float, stop: threading.Event, tally: dict) -> None:
    """Confirm the suggested path every ``period`` s (answers may take a plan's time)."""
    import rospy
    from freehand_us_guide.srv import ConfirmPath

    proxy = rospy.ServiceProxy("/guide/confirm_path", ConfirmPath)
    while not stop.wait(period):
        with watch.lock:
            status = watch.last
        if status is None or status.phase == "DONE" or not status.next_action or status.next_action == "planning":
            continue
        started = time.monotonic()
        try:
            answer = proxy(path_id=status.current_path_id)
        except rospy.ServiceException as error:
            tally["errors"].append(str(error))
            continue
        tally["answer_s"].append(time.monotonic() - started)
        tally["ok" if answer.success else "refused"] += 1


def soak_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench soak", description=__doc__.splitlines()[0],
                                     epilog="\n".join(__doc__.splitlines()[1:]),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0, help="length of the soak (default 10)")
    parser.add_argument("--voxel-size", type=float, default=0.001, help="m (default 0.001; 0.0005: 6.9 M voxels)")
    parser.add_argument("--rate", type=float, default=30.0, help="frames per second (default 30)")
    parser.add_argument("--frames", type=int, default=120, help="distinct frames rendered along the loop")
    parser.add_argument("--period", type=float, default=120.0, help="s, one round of the probe's loop")
    parser.add_argument("--warmup", type=float, default=None,
                        help="s before the RSS start and the worst p99 count (default: 10 %% of the run, at "
                             "least 60 s, at most a third of it)")
    parser.add_argument("--sample-period", type=float, default=5.0, help="s between RSS samples")
    parser.add_argument("--confirm-period", type=float, default=30.0,
                        help="s between confirms of the suggested path (0: never; the node then never plans)")
    parser.add_argument("--no-markers", action="store_true", help="no subscriber on /guide/markers")
    parser.add_argument("--guide-config", type=pathlib.Path, default=None,
                        help="calculation_node parameters (default: config/guide.yaml of the node's tree)")
    parser.add_argument("--probe-config", type=pathlib.Path, default=None,
                        help="default: config/probe.yaml of the node's tree")
    parser.add_argument("--phantom", type=pathlib.Path, default=CONFIG / "phantom_thesis.yaml")
    parser.add_argument("--simulation-config", type=pathlib.Path, default=CONFIG / "simulation.yaml")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=YAML",
                        help="extra calculation_node parameter, e.g. node/marker_rate=1.0 (repeatable)")
    parser.add_argument("--node-commit", default=None, metavar="REV",
                        help="run the calculation_node of this git commit (its src/ extracted to the scratch "
                             "folder, with the built messages) instead of the working tree's")
    parser.add_argument("--node-nice", type=int, default=0,
                        help="start the node at this nice value (negative: before the others' processes; a "
                             "diagnosis of CPU contention, needs root)")
    parser.add_argument("--node-env", action="append", default=[], metavar="KEY=VALUE",
                        help="environment of the node only, e.g. MALLOC_ARENA_MAX=2 (repeatable)")
    parser.add_argument("--tracemalloc", type=float, default=0.0, metavar="PERIOD",
                        help="trace the node's Python allocations and dump a snapshot every PERIOD s into "
                             "the scratch folder (kept; costs CPU); the JSON names the biggest growth")
    parser.add_argument("--node-timing", action="store_true",
                        help="time the node's main-loop steps (its methods wrapped at start, the file "
                             "untouched): calls, wall and CPU time, each call over 50 ms; into the JSON")
    parser.add_argument("--profile", type=pathlib.Path, default=None,
                        help="run the node under cProfile and write its stats here (costs latency)")
    parser.add_argument("--keep", action="store_true", help="keep the scratch folder (logs, session)")
    args = parser.parse_args(argv)
    seconds = 60.0 * args.minutes
    warmup = args.warmup if args.warmup is not None else min(max(60.0, 0.1 * seconds), seconds / 3.0)

    import yaml
    from ..config import load_yaml
    from ..probe import ProbeSetup
    from ..ros.demo import free_port

    # The node's parameters come from its own tree: a committed node may not know a newer key.
    node_config = pathlib.Path(node_tree(args.node_commit)[1]).parent / "config" if args.node_commit else CONFIG
    args.guide_config = args.guide_config or node_config / "guide.yaml"
    args.probe_config = args.probe_config or node_config / "probe.yaml"
    probe_params, guide_params = load_yaml(str(args.probe_config)), load_yaml(str(args.guide_config))
    setup = ProbeSetup.from_mapping(probe_params)
    roi = guide_params.get("roi", {})
    loop = Loop(center=tuple(guide_params.get("planner", {}).get("workspace_center", (0.0, 0.0))),
                period=args.period)
    print(f"bench soak: rendering {args.frames} frames along the loop (max speed "
          f"{loop.max_speed() * 1e3:.1f} mm/s, period {loop.period:.0f} s) ...", flush=True)
    frames, coupled = render_loop_frames(loop, args.frames, setup.image, args.phantom, args.simulation_config,
                                         guide_params.get("analysis"))
    print(f"bench soak: {coupled} of {len(frames)} frames have contact", flush=True)

    scratch = pathlib.Path(tempfile.mkdtemp(prefix="bench_soak_"))
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
               ROS_HOME=str(scratch / "ros_home"), PYTHONUNBUFFERED="1")
    env.pop("ROS_HOSTNAME", None)
    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOME")})
    os.environ.pop("ROS_HOSTNAME", None)
    processes = Processes()
    result: dict = {"bench": "soak"}
    try:
        processes.start("roscore", ["roscore", "-p", str(port)], scratch / "roscore.log", env)
        import rosgraph
        if not _wait_for(lambda: rosgraph.Master("/bench_soak").is_online(), 30.0, 0.2):
            raise RuntimeError(f"roscore on port {port} did not come up (log: {scratch / 'roscore.log'})")
        import rospy
        rospy.init_node("bench_soak", disable_signals=True)
        rospy.set_param("/probe", probe_params)
        rospy.set_param("/calculation_node", guide_params)
        rospy.set_param("/calculation_node/roi/voxel_size", args.voxel_size)
        rospy.set_param("/calculation_node/node/results_dir", "")
        rospy.set_param("/calculation_node/node/map_dir", "")
        rospy.set_param("/calculation_node/node/session_dir", str(scratch / "session"))
        for item in args.param:
            key, _, value = item.partition("=")
            rospy.set_param(f"/calculation_node/{key}", yaml.safe_load(value))
        processes.start("probe_frames", ["rosrun", "freehand_us_guide", "probe_frames"],
                        scratch / "probe_frames.log", env)
        node_command = ["rosrun", "freehand_us_guide", "calculation_node"]
        node_env = env
        script = ROOT / "scripts" / "calculation_node"
        if args.node_commit:
            script, python_path = node_tree(args.node_commit)
            node_env = dict(env, PYTHONPATH=os.pathsep.join([python_path, env.get("PYTHONPATH", "")]))
            node_command = [sys.executable, str(script), "__name:=calculation_node"]
        if args.profile:
            node_command = [sys.executable, "-m", "cProfile", "-o", str(args.profile.resolve()), str(script),
                            "__name:=calculation_node"]
        elif args.node_timing:
            node_command = [sys.executable, "-c", TIMING_WRAPPER, str(script), str(scratch / "node_timing.json"),
                            "__name:=calculation_node"]
        elif args.tracemalloc:
            (scratch / "tracemalloc").mkdir()
            node_command = [sys.executable, "-c", TRACEMALLOC_WRAPPER, str(script), str(scratch / "tracemalloc"),
                            str(args.tracemalloc), "__name:=calculation_node"]
            args.keep = True
        node_env = dict(node_env, **dict(item.split("=", 1) for item in args.node_env))
        if args.node_nice:
            node_command = ["nice", "-n", str(args.node_nice)] + node_command     # nice execs: same pid
        result["node_source"] = node_source(args.node_commit)
        result.update({"node_nice": args.node_nice, "node_env": args.node_env, "params": args.param,
                       "confirm_period_s": args.confirm_period})
        node = processes.start("calculation_node", node_command, scratch / "calculation_node.log", node_env)
        result.update(_soak(args, seconds, warmup, loop, frames, setup, node, scratch))
    finally:
        processes.stop_all()
        if args.tracemalloc:
            result["tracemalloc"] = tracemalloc_growth(scratch / "tracemalloc", warmup)
        if args.node_timing and (scratch / "node_timing.json").exists():
            result["node_timing"] = json.loads((scratch / "node_timing.json").read_text())
        node_log = scratch / "calculation_node.log"
        if node_log.exists() and result.get("node_alive") is False:
            print(node_log.read_text(errors="replace")[-4000:], file=sys.stderr)
        if args.keep:
            print(f"bench soak: scratch folder kept: {scratch}", flush=True)
        else:
            shutil.rmtree(scratch, ignore_errors=True)
    result.update({"voxel_size": args.voxel_size, "rate": args.rate, "distinct_frames": len(frames),
                   "frames_with_contact": coupled, "loop_max_speed_mm_s": round(loop.max_speed() * 1e3, 2),
                   "roi_size": roi.get("size"), "machine": _machine(), "goals_met": goals_met(result)})
    print(json.dumps(result))
    return 0 if result.get("node_alive", False) else 1


def _soak(args, seconds: float, warmup: float, loop: Loop, frames: list[np.ndarray], setup, node, scratch) -> dict:
    import rospy
    import tf2_ros
    from rospy import AnyMsg
    from sensor_msgs.msg import Image

    from freehand_us_guide.msg import GuideStatus
    from ..ros.conversions import array_to_image, matrix_to_transform

    names = setup.frames
    mount = setup.camera_to_probe.matrix()
    started_wall = time.monotonic()
    # The node's p99 is over its last 1000 registrations: it counts as the worst once that window
    # lies after the warm-up.
    watch = StatusWatch(warmup + LATENCY_WINDOW / args.rate, started_wall)
    rospy.Subscriber("/guide/status", GuideStatus, watch, queue_size=10)
    marker_bytes = {"messages": 0, "bytes": 0}

    def on_markers(message):
        marker_bytes["messages"] += 1
        marker_bytes["bytes"] += len(message._buff)

    if not args.no_markers:
        rospy.Subscriber("/guide/markers", AnyMsg, on_markers, queue_size=2, buff_size=2 ** 24)
    broadcaster = tf2_ros.TransformBroadcaster()
    images = rospy.Publisher("/us/image", Image, queue_size=30)
    messages = [array_to_image(frame, names.image, rospy.Time(0)) for frame in frames]
    if not _wait_for(lambda: (watch.last is not None and images.get_num_connections() > 0)
                     or node.poll() is not None, 120.0) or node.poll() is not None:
        return {"node_alive": node.poll() is None, "error": "no /guide/status or no image subscriber in 120 s"}
    _wait_for(lambda: broadcaster.pub_tf.get_num_connections() > 0, 10.0)
    time.sleep(1.0)                                   # the node's tf subscriber has its latched statics

    stop = threading.Event()
    tally = {"ok": 0, "refused": 0, "answer_s": [], "errors": []}
    confirmer = None
    if args.confirm_period > 0:
        confirmer = threading.Thread(target=_confirmer, args=(watch, args.confirm_period, stop, tally), daemon=True)
    rss_samples: list[tuple[float, float]] = []
    anon_samples: list[tuple[float, float]] = []
    threads: list[int] = []
    half = 0.5 / args.rate
    frames_sent = late = 0
    load_start = load_average()
    cpu_start, wait_start = cpu_seconds(node.pid), run_queue_wait(node.pid)
    series: list[list] = []                           # per minute: min, RSS MB, registered, median ms, p99 ms, load
    t0 = time.monotonic()
    watch.started = t0
    if confirmer is not None:
        confirmer.start()
    next_sample = t0
    tick = 0
    print(f"bench soak: {seconds / 60:.1f} min at {args.rate:g} fps, voxel {args.voxel_size * 1e3:g} mm, "
          f"warm-up {warmup:.0f} s; load average {load_start}", flush=True)
    while True:
        target = t0 + tick * half
        now = time.monotonic()
        if now - t0 >= seconds or node.poll() is not None:
            break
        if target > now:
            time.sleep(target - now)
        elif now - target > half:                     # starved: skip, never burst
            skipped = int((now - target) / half)
            late += skipped
            tick += skipped
            continue
        elapsed = time.monotonic() - t0
        stamp = rospy.Time.now()
        probe = loop.pose(elapsed)
        broadcaster.sendTransform(matrix_to_transform(camera_pose(probe, mount), names.map, names.camera, stamp))
        if tick % 2 == 0:
            message = messages[frame_index(elapsed, loop.period, len(messages))]
            message.header.stamp = stamp
            images.publish(message)
            frames_sent += 1
        tick += 1
        if time.monotonic() >= next_sample:
            status = proc_status(node.pid)
            t = time.monotonic() - t0
            rss_samples.append((t, status["VmRSS"] / 1024.0))
            anon_samples.append((t, status.get("RssAnon", 0) / 1024.0))
            threads.append(status.get("Threads", 0))
            next_sample += args.sample_period
            if len(rss_samples) % max(1, int(60 / args.sample_period)) == 0:
                with watch.lock:
                    last = watch.last
                series.append([round(t / 60, 1), round(rss_samples[-1][1], 1), last.images_registered,
                               round(1e3 * last.latency_median, 1), round(1e3 * last.latency_p99, 1),
                               load_average()[0]])
                print(f"  {t / 60:5.1f} min: RSS {rss_samples[-1][1]:.1f} MB, sent {frames_sent}, registered "
                      f"{last.images_registered}, latency median {1e3 * last.latency_median:.1f} ms, p99 "
                      f"{1e3 * last.latency_p99:.1f} ms, phase {last.phase}, load {load_average()[0]}", flush=True)
    sent_s = time.monotonic() - t0
    stop.set()
    alive = node.poll() is None
    # Let the queue drain: the registered count stops moving for two statuses.
    last_count, steady = -1, 0
    deadline = time.monotonic() + 20.0
    while alive and time.monotonic() < deadline and steady < 2:
        time.sleep(1.0 / max(0.5, rospy.get_param("/calculation_node/node/status_rate", 2.0)))
        with watch.lock:
            count = watch.last.images_registered
        steady = steady + 1 if count == last_count else 0
        last_count = count
    if alive:
        status = proc_status(node.pid)
        t = time.monotonic() - t0
        rss_samples.append((t, status["VmRSS"] / 1024.0))
        anon_samples.append((t, status.get("RssAnon", 0) / 1024.0))
        hwm = status.get("VmHWM", 0) / 1024.0
        cpu = cpu_seconds(node.pid) - cpu_start
        waited = run_queue_wait(node.pid) - wait_start
    else:
        hwm, cpu, waited = None, None, None
    with watch.lock:
        last = watch.last
        worst_p99, worst_p99_all, worst_median = watch.worst_p99, watch.worst_p99_all, watch.worst_median
        p99s, planning, phases = list(watch.p99s), list(watch.planning_times), list(watch.phases)
    drops = dict(zip(last.drop_reasons, last.drop_counts))
    rss, anon = rss_summary(rss_samples, warmup), rss_summary(anon_samples, warmup)
    if not rss:
        rss = anon = {"start": math.nan, "end": math.nan, "growth": math.nan, "max": math.nan, "slope_per_h": None,
                      "median_growth": math.nan}
    session_bytes = sum(f.stat().st_size for f in (scratch / "session").rglob("*") if f.is_file()) \
        if (scratch / "session").exists() else 0
    return {
        "node_alive": alive,
        "soak_minutes": round(sent_s / 60.0, 2), "warmup_s": round(warmup, 1),
        "frames_expected": int(round(sent_s * args.rate)), "frames_sent": frames_sent, "ticks_skipped": late,
        "images_registered": last.images_registered,
        "registered_of_sent": round(last.images_registered / frames_sent, 4) if frames_sent else None,
        "soak_queue_full": drops.get("queue_full", 0),
        "drops": {k: v for k, v in drops.items() if v},
        "image_drops": sum(v for k, v in drops.items() if k not in TRANSFORM_OR_CONFIRM),
        "soak_rss_start_mb": round(rss["start"], 1), "soak_rss_end_mb": round(rss["end"], 1),
        "soak_rss_growth_mb": round(rss["growth"], 1), "soak_rss_max_mb": round(rss["max"], 1),
        "soak_rss_slope_mb_per_h": None if rss["slope_per_h"] is None else round(rss["slope_per_h"], 1),
        "soak_rss_growth_median_mb": round(rss["median_growth"], 1),
        "soak_rss_anon_growth_mb": round(anon["growth"], 1), "soak_rss_hwm_mb": None if hwm is None else round(hwm, 1),
        "rss_samples_mb": [round(mb, 1) for _, mb in rss_samples[:: max(1, len(rss_samples) // 20)]],
        "node_threads": [min(threads), max(threads)] if threads else None,
        "soak_latency_median_ms": round(1e3 * last.latency_median, 2),
        "soak_latency_p99_ms": round(1e3 * last.latency_p99, 2),
        "soak_latency_p99_worst_ms": round(1e3 * worst_p99, 2),
        "latency_worst_counted_after_s": round(watch.warmup, 1),
        "soak_latency_p99_median_ms": round(1e3 * statistics.median(p99s), 2) if p99s else None,
        "soak_latency_median_worst_ms": round(1e3 * worst_median, 2),
        "soak_latency_p99_worst_incl_warmup_ms": round(1e3 * worst_p99_all, 2),
        "phase": last.phase, "phases": phases, "coverage": round(last.coverage, 4),
        "paths_completed": last.paths_completed, "paths_suggested": last.paths_suggested,
        "planning_ms": [round(1e3 * p, 1) for p in planning],
        "confirms_ok": tally["ok"], "confirms_refused": tally["refused"], "confirm_errors": len(tally["errors"]),
        "confirm_answer_ms_max": round(1e3 * max(tally["answer_s"]), 1) if tally["answer_s"] else None,
        "markers_subscribed": not args.no_markers, "marker_messages": marker_bytes["messages"],
        "marker_mb_per_message": round(marker_bytes["bytes"] / max(1, marker_bytes["messages"]) / 2 ** 20, 3),
        "node_cpu_percent": None if cpu is None else round(100.0 * cpu / (time.monotonic() - t0), 1),
        "node_cpu_ms_per_image": None if cpu is None else round(1e3 * cpu / max(1, last.images_registered), 2),
        # Time the node's threads were ready to run but had no CPU (other processes had it), % of the run.
        "node_run_queue_wait_percent": None if waited is None else round(100.0 * waited / (time.monotonic() - t0), 1),
        "series": series,
        "session_dir_mb": round(session_bytes / 2 ** 20, 1),
        "load_average_start": load_start, "load_average_end": load_average(),
        "statuses": watch.count,
    }


# --- bench scale ------------------------------------------------------------------------------
def scale_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bench scale", description=__doc__.splitlines()[0],
                                     epilog="\n".join(__doc__.splitlines()[1:]),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--voxel-size", type=float, default=0.0005, help="m (default 0.0005)")
    parser.add_argument("--decisions", type=int, default=4, help="guided paths after the initial scan")
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats of each decision")
    parser.add_argument("--marker-every", type=int, default=15,
                        help="frames registered between two marker updates (30 fps at marker_rate 2 Hz)")
    parser.add_argument("--guide-config", type=pathlib.Path, default=CONFIG / "guide.yaml")
    parser.add_argument("--probe-config", type=pathlib.Path, default=CONFIG / "probe.yaml")
    parser.add_argument("--phantom", type=pathlib.Path, default=CONFIG / "phantom_thesis.yaml")
    parser.add_argument("--simulation-config", type=pathlib.Path, default=CONFIG / "simulation.yaml")
    parser.add_argument("--commit", default=None, metavar="REV",
                        help="measure the package (and config/) of this git commit instead of the working tree's")
    args = parser.parse_args(argv)
    if args.commit:
        _, python_path = node_tree(args.commit)
        rest = [a for i, a in enumerate(argv) if a != "--commit" and (i == 0 or argv[i - 1] != "--commit")
                and not a.startswith("--commit=")]
        code = "import sys; from freehand_us_guide.bench.soak import scale_main; sys.exit(scale_main(sys.argv[1:]))"
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([python_path, os.environ.get("PYTHONPATH", "")]))
        return subprocess.run([sys.executable, "-c", code, *rest], env=env).returncode
    import rospy

    from ..config import load_yaml
    from ..image_analysis import ImageAnalyzer
    from ..planner import Planner
    from ..probe import ProbeSetup
    from ..registration import Registrar
    from ..ros.markers import GuideDisplay
    from ..ros.params import calculation_config
    from ..session import GuideSession
    from ..simulation import BModeSimulator, load_phantom, load_simulation_config
    from ..voxel_map import VoxelMap

    config = calculation_config(load_yaml(str(args.guide_config)))
    roi = dataclasses.replace(config.roi, voxel_size=args.voxel_size)
    setup = ProbeSetup.from_mapping(load_yaml(str(args.probe_config)))
    geometry = setup.image
    renderer, _ = load_simulation_config(args.simulation_config)
    simulator = BModeSimulator(load_phantom(args.phantom), geometry, renderer)
    analyzer = ImageAnalyzer(geometry, config.analysis)
    tag = _tag(args.voxel_size)

    # Warm-up on a 5 mm map (numba compilation, first calls), not timed.
    scratch = VoxelMap(dataclasses.replace(roi, voxel_size=0.005))
    planner = Planner(geometry, config.planner, operator_time=config.operator_time)
    scratch_session = GuideSession(scratch, planner, config.session)
    first = scratch_session.start()
    Registrar(geometry, scratch).register(analyzer.analyze(simulator.render(first.poses[0])), first.poses[0])
    scratch_session.complete_current("operator")
    GuideDisplay(setup.frames, geometry).markers(scratch, scratch_session, rospy.Time.from_sec(time.time()))

    built = time.perf_counter()
    voxel_map = VoxelMap(roi)
    registrar = Registrar(geometry, voxel_map)
    session = GuideSession(voxel_map, planner, config.session)
    display = GuideDisplay(setup.frames, geometry)
    build_s = time.perf_counter() - built
    # Wall-clock times, and the CPU time of this thread (what the load of others does not change).
    times = {"register": [], "register_cpu": [], "analyze": [], "markers": [], "markers_cpu": [], "serialize": [],
             "marker_bytes": []}

    def markers() -> None:
        started, started_cpu = time.perf_counter(), time.thread_time()
        message = display.markers(voxel_map, session, rospy.Time.from_sec(time.time()))
        built_at = time.perf_counter()
        times["markers_cpu"].append(time.thread_time() - started_cpu)
        buffer = io.BytesIO()
        message.serialize(buffer)
        times["markers"].append(built_at - started)
        times["serialize"].append(time.perf_counter() - built_at)
        times["marker_bytes"].append(buffer.tell())

    def scan(poses) -> None:
        for count, pose in enumerate(poses, 1):
            image = simulator.render(pose)
            started = time.perf_counter()
            labels = analyzer.analyze(image)
            analysed, analysed_cpu = time.perf_counter(), time.thread_time()
            registrar.register(labels, pose)
            times["register_cpu"].append(time.thread_time() - analysed_cpu)
            times["analyze"].append(analysed - started)
            times["register"].append(time.perf_counter() - analysed)
            if count % args.marker_every == 0:
                markers()

    print(f"bench scale: {voxel_map.size / 1e6:.2f} M voxels of {args.voxel_size * 1e3:g} mm "
          f"({'×'.join(map(str, voxel_map.shape))})", flush=True)
    markers()                                           # the first update sends everything (empty map)
    initial = session.start()
    scan(initial.poses)
    first_full = time.perf_counter()
    GuideDisplay(setup.frames, geometry).markers(voxel_map, session, rospy.Time.from_sec(time.time()))
    full_markers_s = time.perf_counter() - first_full
    print(f"bench scale: initial scan of {len(initial.poses)} frames registered; coverage "
          f"{100 * voxel_map.coverage():.1f} %", flush=True)
    plans, completes, kinds = [], [], []
    for _ in range(args.decisions):
        started = time.perf_counter()
        path = session.complete_current("operator")
        completes.append(time.perf_counter() - started)
        if path is None:
            break
        planning_map = session._planning_map()          # as GuideSession._plan times it
        for _ in range(args.repeats):
            started = time.perf_counter()
            session.strategy.next_path(planning_map, path.id, session.probe_pose)
            plans.append(time.perf_counter() - started)
        plans.append(session.last_planning_time)
        kinds.append(path.kind.name)
        scan(path.poses)
        print(f"bench scale: path {path.id} ({path.kind.name}, {len(path.poses)} poses) planned in "
              f"{1e3 * session.last_planning_time:.1f} ms; coverage {100 * voxel_map.coverage():.1f} %", flush=True)
    status_s, status_cpu = [], []
    for _ in range(10):
        started, started_cpu = time.perf_counter(), time.thread_time()
        voxel_map.counts()
        voxel_map.coverage()
        status_s.append(time.perf_counter() - started)
        status_cpu.append(time.thread_time() - started_cpu)
    coverage_s = []
    for _ in range(10):
        started = time.perf_counter()
        voxel_map.coverage()
        coverage_s.append(time.perf_counter() - started)
    started = time.perf_counter()
    voxel_map.inclusion_boundary()
    boundary_s = time.perf_counter() - started
    state = _time_state(session)

    register, analyze = np.array(times["register"]), np.array(times["analyze"])
    ms = 1e3
    result = {
        "bench": "scale", "voxel_size": args.voxel_size, "voxels": voxel_map.size, "shape": list(voxel_map.shape),
        f"plan_ms_{tag}": round(ms * statistics.median(plans), 2) if plans else None,
        f"plan_ms_max_{tag}": round(ms * max(plans), 2) if plans else None,
        f"complete_ms_{tag}": round(ms * statistics.median(completes), 1) if completes else None,
        f"complete_ms_max_{tag}": round(ms * max(completes), 1) if completes else None,
        "decisions": len(kinds), "kinds": kinds,
        f"register_fps_{tag}": round(len(register) / register.sum(), 1),
        f"register_ms_median_{tag}": round(ms * float(np.median(register)), 3),
        f"register_ms_p99_{tag}": round(ms * float(np.percentile(register, 99)), 3),
        f"register_cpu_fps_{tag}": round(len(register) / sum(times["register_cpu"]), 1),
        f"register_cpu_ms_median_{tag}": round(ms * statistics.median(times["register_cpu"]), 3),
        "frames_registered": len(register),
        "analyze_fps": round(len(analyze) / analyze.sum(), 1),
        f"markers_ms_{tag}": round(ms * statistics.median(times["markers"][1:]), 1),
        f"markers_ms_max_{tag}": round(ms * max(times["markers"][1:]), 1),
        f"markers_cpu_ms_{tag}": round(ms * statistics.median(times["markers_cpu"][1:]), 1),
        f"markers_serialize_ms_{tag}": round(ms * statistics.median(times["serialize"][1:]), 1),
        f"markers_publish_ms_{tag}": round(ms * statistics.median(
            [a + b for a, b in zip(times["markers"][1:], times["serialize"][1:])]), 1),
        f"markers_mb_{tag}": round(statistics.median(times["marker_bytes"][1:]) / 2 ** 20, 3),
        f"markers_full_ms_{tag}": round(ms * full_markers_s, 1),
        "marker_updates": len(times["markers"]) - 1, "marker_every_frames": args.marker_every,
        f"status_ms_{tag}": round(ms * statistics.median(status_s), 2),
        f"status_cpu_ms_{tag}": round(ms * statistics.median(status_cpu), 2),
        f"coverage_ms_{tag}": round(ms * statistics.median(coverage_s), 2),
        f"inclusion_boundary_ms_{tag}": round(ms * boundary_s, 1),
        **{f"{key}_{tag}": value for key, value in state.items()},
        "map_build_s": round(build_s, 3), "coverage": round(voxel_map.coverage(), 4),
        "rss_mb": round(proc_status(os.getpid())["VmHWM"] / 1024.0, 1),
        "load_average": load_average(), "machine": _machine(), "source": str(ROOT),
    }
    if tag == "0p5mm":
        result["goals_met"] = goals_met(result)
    print(json.dumps(result))
    return 0


def _time_state(session) -> dict:
    """The crash-safe state's cost where the module exists: the snapshot the main loop takes
    (every node/save_period s and after each path) and the write its store thread does."""
    try:
        from ..io.session_state import snapshot, write_state
    except ImportError:
        return {}
    extras = {"coverage_log": [(float(t), 0.5) for t in range(6000)], "drops": {}}   # 10 min of the 10 Hz log
    times = []
    for _ in range(5):
        started = time.perf_counter()
        state = snapshot(session, extras)
        times.append(time.perf_counter() - started)
    with tempfile.TemporaryDirectory() as folder:
        path = pathlib.Path(folder) / "state.npz"
        started, started_cpu = time.perf_counter(), time.thread_time()
        write_state(path, state)
        write_s, write_cpu = time.perf_counter() - started, time.thread_time() - started_cpu
        size = path.stat().st_size
    return {"state_snapshot_ms": round(1e3 * statistics.median(times), 1), "state_write_ms": round(1e3 * write_s, 1),
            "state_write_cpu_ms": round(1e3 * write_cpu, 1), "state_mb": round(size / 2 ** 20, 2)}


def _tag(voxel_size: float) -> str:
    mm = round(voxel_size * 1e3, 3)
    return f"{mm:g}mm".replace(".", "p")


def _machine() -> str:
    from .planner import _cores, _cpu_model

    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30
    return f"{_cpu_model()}, {_cores()} cores, {memory:.0f} GB"


main = soak_main

if __name__ == "__main__":
    sys.exit(soak_main(sys.argv[1:]))
