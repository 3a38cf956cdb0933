"""demo: a complete simulated guided scan, headless, with progress on the terminal.

Runs guide.launch (rviz:=false) against its own ROS master on a free port, prints the session's
progress from /guide/status, and stops when the calculation node reports DONE and has written
summary.json and coverage.png into results/<time>/.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time


def free_port() -> int:
    """A TCP port on loopback that nothing listens on now (for a private ROS master)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="demo", description=__doc__.splitlines()[0])
    parser.add_argument("--results", default=os.path.join(os.getcwd(), "results", time.strftime("%Y%m%d-%H%M%S")),
                        help="folder for summary.json and coverage.png (default: ./results/<time>)")
    parser.add_argument("--voxel-size", type=float, default=0.002, help="m (default 0.002)")
    parser.add_argument("--seed", type=int, default=0, help="operator noise seed")
    parser.add_argument("--timeout", type=float, default=570.0, help="give up after this many seconds")
    parser.add_argument("--no-record", action="store_true",
                        help="do not record the session's inputs (by default into <results>/sessions/…)")
    args = parser.parse_args(argv)

    os.makedirs(args.results, exist_ok=True)
    os.environ["ROS_MASTER_URI"] = f"http://127.0.0.1:{free_port()}"
    os.environ.setdefault("ROS_HOME", os.path.join(args.results, "ros_home"))
    command = ["roslaunch", "--wait", "freehand_us_guide", "guide.launch", "rviz:=false",
               f"voxel_size:={args.voxel_size}", f"seed:={args.seed}", f"results_dir:={args.results}",
               f"record:={'false' if args.no_record else 'true'}",
               f"sessions:={os.path.join(args.results, 'sessions')}"]
    log_path = os.path.join(args.results, "launch.log")
    print(f"demo: starting the simulated session (voxel {args.voxel_size * 1000:.0f} mm, seed {args.seed}); "
          f"ROS log in {log_path}", flush=True)
    with open(log_path, "w", encoding="utf-8") as log:
        master = subprocess.Popen(["roscore", "-p", os.environ["ROS_MASTER_URI"].rsplit(":", 1)[1]],
                                  stdout=log, stderr=subprocess.STDOUT)
        launch = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
        try:
            return _watch(args, launch)
        finally:
            for process in (launch, master):
                if process.poll() is None:
                    process.send_signal(signal.SIGINT)
                    try:
                        process.wait(timeout=20)
                    except subprocess.TimeoutExpired:
                        process.kill()


def wait_for_master(timeout: float) -> bool:
    """True once the ROS master at ROS_MASTER_URI answers, False after ``timeout`` seconds."""
    import rosgraph

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if rosgraph.is_master_online():
            return True
        time.sleep(0.2)
    return False


def _watch(args, launch: subprocess.Popen) -> int:
    import rospy
    from freehand_us_guide.msg import GuideStatus

    if not wait_for_master(30.0):
        print("demo: the ROS master did not start within 30 s", file=sys.stderr)
        return 1
    rospy.init_node("demo", anonymous=True, disable_signals=True)
    latest: list[GuideStatus] = []
    rospy.Subscriber("/guide/status", GuideStatus, lambda m: latest.append(m), queue_size=5)
    summary_path = os.path.join(args.results, "summary.json")
    started = time.monotonic()
    last_key, last_print = None, 0.0
    while time.monotonic() - started < args.timeout:
        if launch.poll() is not None:
            print(f"demo: roslaunch exited with {launch.returncode}; see {args.results}/launch.log", file=sys.stderr)
            return 1
        if latest:
            status = latest[-1]
            line = (f"[{time.monotonic() - started:5.0f} s] {status.phase:8s} coverage {100 * status.coverage:5.1f} % "
                    f"paths {status.paths_completed}/{status.paths_suggested}  images {status.images_registered}  "
                    f"next: {status.next_action}")
            key = (status.phase, status.paths_suggested, status.paths_completed)
            if key != last_key or time.monotonic() - last_print >= 10.0:
                print(line, flush=True)
                last_key, last_print = key, time.monotonic()
            if status.phase == "DONE" and os.path.exists(summary_path):
                time.sleep(0.5)
                with open(summary_path, encoding="utf-8") as stream:
                    summary = json.load(stream)
                print(f"demo: done in {time.monotonic() - started:.0f} s: coverage "
                      f"{100 * summary['final_coverage']:.1f} %, paths {summary['path_counts']}, "
                      f"dropped inputs {sum(summary['dropped_inputs'].values())}")
                print(f"demo: results in {args.results} (summary.json, coverage.png)")
                return 0
        time.sleep(1.0)
    print(f"demo: no DONE within {args.timeout:.0f} s; see {args.results}/launch.log", file=sys.stderr)
    return 1
