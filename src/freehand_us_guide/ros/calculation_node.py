"""calculation_node: registers tracked B-mode images into the voxel map and guides the operator.

All core work (registration, planning, session) runs in the main loop, one step at a time; ROS
callbacks only queue inputs, so the core needs no locks and a slow plan never loses an image.
"""
from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import os
import threading
import time

import numpy as np
import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from dynamic_reconfigure.server import Server as TuningServer
from geometry_msgs.msg import Point
from interactive_markers.interactive_marker_server import InteractiveMarkerServer
from nav_msgs.msg import Path
from sensor_msgs.msg import Image, PointCloud2
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import InteractiveMarkerFeedback, MarkerArray

from freehand_us_guide.cfg import AnalysisConfig as AnalysisTuning, SessionConfig as SessionTuning
from freehand_us_guide.msg import GuideStatus, ScanPath as ScanPathMsg
from freehand_us_guide.srv import ConfirmPath, ConfirmPathResponse, EstimateScanPlane, EstimateScanPlaneRequest

from ..config import from_mapping
from ..geometry import ImageGeometry
from ..image_analysis import ImageAnalyzer
from ..io.tracked_frames import sweep_roi
from ..io.map_io import save_map
from ..io.session_state import RoiMismatch, SessionState, SessionStore, StateError, restore as restore_session, snapshot
from ..io.volume_export import export_guidance_labelmap
from ..planner import Planner
from ..probe import ProbeSetup
from ..registration import Registrar
from ..scan_speed import ScanSpeedMonitor
from ..session import GuideSession, Phase
from ..skin import SkinEstimate
from ..summary import write_summary
from ..voxel_map import RoiConfig, VoxelMap
from . import markers
from .conversions import (InvalidInput, cloud_to_points, diagnostics, image_to_array, labelled_cloud, points_to_cloud,
                          scan_path_to_msg, scan_path_to_path, scan_plane_estimates)
from .bag_io import recorded_inputs
from .params import CalculationNodeConfig, calculation_config, read_config, read_probe_setup
from .tracking import TrackedTransforms

# GuideStatus's constants NAME=name, in the message's order.
DROP_REASONS = tuple(value for name, value in vars(GuideStatus).items() if name.isupper() and value == name.lower())
TF_CACHE = 120.0          # s of transforms kept: images may queue behind a plan
RECOVERY_CACHE = 24 * 3600.0  # s of recorded transforms a recovery may span
RECOVERY_WAIT = 2.0       # s a recovery waits for the first live image
RECOVERY_SETTLE = 0.5     # s more, for the recorder to write what came before it
LATENCY_WINDOW = 1000     # registrations the status's latency figures are taken over
COVERAGE_LOG_PERIOD = 0.1  # s of image time between coverage log entries (a long session's log stays small)
DIAGNOSTICS_PERIOD = 1.0  # s between /diagnostics messages
# What dynamic_reconfigure may change while the node runs (cfg/Analysis.cfg, cfg/Session.cfg).
TUNABLE = {"analysis": ("signal_level", "shadow_level", "shadow_rest", "shadow_echoes", "shadow_length",
                        "obstacle_level", "inclusion_contrast", "inclusion_mean_contrast", "contact_min_mean"),
           "session": ("target_coverage", "min_gain_rate", "max_paths", "auto_complete")}


@dataclasses.dataclass
class QueuedImage:
    message: Image
    arrival: float            # time.monotonic() when it came


class PendingConfirm:
    """A confirm_path call, answered by the main loop (which owns the session) or abandoned."""

    def __init__(self, path_id: int):
        self.path_id = path_id
        self.answered = threading.Event()
        self.lock = threading.Lock()
        self.abandoned = False
        self.response = ConfirmPathResponse()

    def answer(self, success: bool, message: str, current: int) -> None:
        with self.lock:
            if not self.abandoned:
                self.response = ConfirmPathResponse(success=success, message=message, current_path_id=current)
                self.answered.set()

    def abandon(self) -> bool:
        """True when the main loop had not taken it yet (so it never will)."""
        with self.lock:
            self.abandoned = not self.answered.is_set()
            return self.abandoned


def session_folder(node: CalculationNodeConfig) -> tuple[str, bool]:
    """The session's folder, and whether the user asked to resume one (then it must hold a state)."""
    resume = node.resume.strip()
    if resume and resume.lower() != "false":
        return os.path.abspath(os.path.expanduser(resume)), True
    if node.session_dir:
        return os.path.abspath(os.path.expanduser(node.session_dir)), False
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return os.path.join(os.path.expanduser("~/.ros/freehand_us_guide/sessions"), f"{stamp}-{os.getpid()}"), False


class CalculationNode:
    def __init__(self):
        self.probe = read_probe_setup()
        self.config = read_config(calculation_config)
        node = self.config.node
        self.frames = self.probe.frames
        self.time_offset = rospy.Duration.from_sec(node.time_offset)
        self.next_geometry_read = 0.0
        self.last_arrival = 0.0
        self.roi_poses: dict = {}           # roi_auto: stamp → (pose, geometry) of the frames seen so far
        self.map = self.session = None
        self.geometry = self.probe.image
        self.drops = collections.Counter({reason: 0 for reason in DROP_REASONS})
        self.images: collections.deque[QueuedImage] = collections.deque()
        self.queued_bytes = 0
        self.queue_lock = threading.Lock()
        self.first_live_stamp: rospy.Time | None = None    # images from here on come live, not from the recording
        self.confirms: collections.deque[PendingConfirm] = collections.deque()
        self.images_registered = 0
        self.images_recovered = 0
        self.last_stamp = rospy.Time(0)
        self.last_pose: np.ndarray | None = None
        # (path id, time) of a completion seen on the tracker while images stamped before it queue.
        self.completing: tuple[int, rospy.Time] | None = None
        self.coverage_log: list[tuple[float, float]] = []
        self.latencies: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)
        self.results_written = False

        self.session_dir, resume_asked = session_folder(node)
        self.store = SessionStore(self.session_dir, report=lambda path, reason: rospy.logwarn(
            f"session state {path}: {reason}; using an older one"))
        self.resumed_from = ""
        loaded = self.store.load_latest()
        if loaded is None and resume_asked:
            rospy.logfatal(f"calculation_node: parameter 'node/resume' = {node.resume!r}: no usable session state "
                           f"in {self.store.directory}")
            raise SystemExit(2)
        if loaded is not None:
            self._resume(*loaded)
        elif not node.roi_auto:
            self._build_core(VoxelMap(self.config.roi), self.probe.image, self.config.planner)

        self.tracking = TrackedTransforms(TF_CACHE, node.max_future, node.max_tf_gap, chain=self._chain())
        rospy.Subscriber("/tf", TFMessage, self._on_tf, callback_args=False, queue_size=200)
        rospy.Subscriber("/tf_static", TFMessage, self._on_tf, callback_args=True, queue_size=200)
        self.status_pub = rospy.Publisher("guide/status", GuideStatus, queue_size=5)
        self.path_pub = rospy.Publisher("guide/scan_path", ScanPathMsg, queue_size=1, latch=True)
        self.marker_pub = rospy.Publisher("guide/markers", MarkerArray, queue_size=2)
        self.surface_pub = rospy.Publisher("guide/inner_surface", PointCloud2, queue_size=1, latch=True)
        self.skin_pub = rospy.Publisher("guide/skin_estimate", PointCloud2, queue_size=1, latch=True)
        self.skin_clouds: collections.deque[np.ndarray] = collections.deque(maxlen=10)
        if self.config.skin.depth_camera:
            rospy.Subscriber("guide/skin_surface", PointCloud2, self._on_skin_cloud, queue_size=2, buff_size=2 ** 24)
        self.voxel_map_pub = rospy.Publisher("guide/voxel_map", PointCloud2, queue_size=1)
        self.plan_pub = rospy.Publisher("guide/path", Path, queue_size=1, latch=True)
        self.diagnostics_pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=2)
        rospy.Service("guide/confirm_path", ConfirmPath, self._on_confirm)
        # "Path done" in RViz: a button at the suggested path, clicked = a confirm naming that path.
        self.done_button = InteractiveMarkerServer("guide/path_done")
        self.tuning: collections.deque[tuple[str, object]] = collections.deque()
        self.tuning_servers = [TuningServer(kind, functools.partial(self._on_tuning, section), namespace=f"~{section}")
                               for section, kind in (("analysis", AnalysisTuning), ("session", SessionTuning))]
        rospy.Subscriber("us/image", Image, self._on_image, queue_size=50, buff_size=2 ** 24)

    def _chain(self) -> dict:
        """The probe's frames, each with the only parent it may have and whether it is static."""
        f = self.frames
        return {f.camera: (f.map, False), f.probe: (f.camera, True), f.image: (f.probe, True)}

    def _build_core(self, voxel_map: VoxelMap, geometry: ImageGeometry, planner_config,
                    session: GuideSession | None = None) -> None:
        """Everything that depends on the region of interest and the image geometry."""
        cfg = self.config
        self.map, self.geometry = voxel_map, geometry
        self.analyzer = ImageAnalyzer(geometry, cfg.analysis)
        self.registrar = Registrar(geometry, self.map)
        planner = Planner(geometry, planner_config, operator_time=cfg.operator_time)
        self.session = session or GuideSession(self.map, planner, cfg.session, clock=rospy.get_time)
        lo, hi = voxel_map.bounds()
        self.skin = SkinEstimate(tuple((lo[:2] + hi[:2]) / 2.0), tuple(hi[:2] - lo[:2]), float(hi[2]), cfg.skin)
        self.display = markers.GuideDisplay(self.frames, geometry)
        self.speed = ScanSpeedMonitor(geometry, voxel_map.voxel_size, cfg.speed)

    def _planner_for(self, roi: RoiConfig):
        """roi_auto: the planner's workspace is the automatic region's footprint."""
        return dataclasses.replace(self.config.planner, workspace_center=tuple(roi.center[:2]),
                                   workspace_size=float(min(1.0, max(roi.size[:2]))))

    # --- the session's state: saved as it goes, resumed after a restart -------------------------
    def _resume(self, state: SessionState, path) -> None:
        extras = state.extras
        auto = bool(extras["roi_auto"])
        planner_config = self._planner_for(from_mapping(RoiConfig, state.roi, "roi")) if auto else self.config.planner
        try:
            planner = Planner(self.geometry, planner_config, operator_time=self.config.operator_time)
            session = restore_session(state, planner, self.config.session,
                                      roi=None if auto else self.config.roi, clock=rospy.get_time)
        except (RoiMismatch, StateError, ValueError, KeyError) as error:
            rospy.logfatal(f"calculation_node: cannot resume the session in {self.session_dir} from {path}: {error} "
                           "(resume:=false starts a new one)")
            raise SystemExit(2) from error
        self._build_core(session.map, self.geometry, planner_config, session)
        self.coverage_log = [tuple(entry) for entry in extras["coverage_log"]]
        self.drops.update({reason: int(count) for reason, count in extras["drops"].items()
                           if reason in self.drops})
        self.images_registered = int(extras["images_registered"])
        self.last_stamp = rospy.Time(nsecs=int(extras["last_stamp_ns"]))
        self.resumed_from = str(path)
        current = session.current
        rospy.loginfo(f"resumed the session in {self.session_dir} from {path}: phase {session.phase.value}, "
                      f"{len(session.records)} paths, " + (f"path {current.id} suggested, " if current else "")
                      + f"coverage {100 * session.map.coverage():.1f} %, {self.images_registered} images")

    def _save_state(self) -> None:
        """A snapshot now (cheap); the store writes it on its own thread (atomically)."""
        extras = {"coverage_log": self.coverage_log, "drops": dict(self.drops),
                  "images_registered": self.images_registered, "last_stamp_ns": self.last_stamp.to_nsec(),
                  "roi_auto": self.config.node.roi_auto}
        self.store.save_async(snapshot(self.session, extras))

    def _recover_from_recording(self) -> None:
        """Register the images that came while the node was down (and after its last saved state)
        from the session's recording, in order, before the live ones: nothing acquired is lost."""
        since = self.last_stamp
        # The images stamped before the first live one are all in the recording once the recorder
        # has written them: wait for the first live image (or 2 s without one), then a little.
        deadline = time.monotonic() + RECOVERY_WAIT
        while self.first_live_stamp is None and time.monotonic() < deadline and not rospy.is_shutdown():
            time.sleep(0.02)
        time.sleep(RECOVERY_SETTLE)
        tracking = TrackedTransforms(RECOVERY_CACHE, self.config.node.max_future, self.config.node.max_tf_gap,
                                     chain=self._chain())
        recovered = []
        for kind, message in recorded_inputs(self.session_dir, rospy.resolve_name("us/image"), since.to_sec()):
            if kind == "image":
                if message.header.stamp > since:
                    recovered.append(message)
                continue
            for transform in message.transforms:
                with contextlib.suppress(InvalidInput):       # counted by the node that received it
                    tracking.add(transform, kind == "tf_static")
        registered = self.images_registered
        for message in sorted(recovered, key=lambda m: m.header.stamp):
            if self.first_live_stamp is not None and message.header.stamp >= self.first_live_stamp:
                break
            try:
                checked = self._check_image(message, None, tracking)
            except InvalidInput as error:
                self._drop(error.reason, f"recorded image: {error}")
                continue
            self._register(*checked, message.header.stamp, live=False)
        self.images_recovered = self.images_registered - registered
        if recovered:
            rospy.loginfo(f"registered {self.images_recovered} of the {len(recovered)} images recorded since "
                          f"{since.to_sec():.3f} (the last saved state) from the recording; the rest came live")

    def _save_map(self, path_id: int) -> None:
        folder = self.config.node.map_dir or (os.path.join(self.config.node.results_dir, "maps")
                                              if self.config.node.results_dir else "")
        if folder:
            os.makedirs(folder, exist_ok=True)
            save_map(os.path.join(folder, f"map_after_path_{path_id:03d}.npz"), self.map)

    # --- callbacks: queue only ---------------------------------------------------------------
    def _on_tf(self, message: TFMessage, static: bool) -> None:
        for transform in message.transforms:
            try:
                self.tracking.add(transform, static)
            except InvalidInput as error:
                self._drop(error.reason, f"transform {transform.header.frame_id} → {transform.child_frame_id}: {error}")

    def _on_image(self, message: Image) -> None:
        """Queue, bounded in count and in bytes: the oldest images go first, each counted."""
        self.last_arrival = time.monotonic()
        size = len(message.data)
        if size > self.config.node.queue_bytes:
            self._drop(GuideStatus.BAD_SIZE, f"{size} bytes, more than node/queue_bytes {self.config.node.queue_bytes}")
            return
        if message.header.stamp.is_zero():
            self._drop(GuideStatus.BAD_STAMP, "image stamped 0")
            return
        ahead = (message.header.stamp - rospy.Time.now()).to_sec()
        if ahead > self.config.node.max_future:
            self._drop(GuideStatus.FUTURE_STAMP, f"image stamped {ahead:.3f} s ahead of the clock")
            return
        with self.queue_lock:
            while self.images and (len(self.images) >= self.config.node.queue_size
                                   or self.queued_bytes + size > self.config.node.queue_bytes):
                self.queued_bytes -= len(self.images.popleft().message.data)
                self._drop(GuideStatus.QUEUE_FULL, "registration is behind; dropped the oldest image")
            self.images.append(QueuedImage(message, self.last_arrival))
            self.queued_bytes += size
            if self.first_live_stamp is None:
                self.first_live_stamp = message.header.stamp

    def _on_confirm(self, request) -> ConfirmPathResponse:
        pending = PendingConfirm(request.path_id)
        self.confirms.append(pending)
        if pending.answered.wait(timeout=5.0) or not pending.abandon():
            return pending.response
        return ConfirmPathResponse(success=False, message="the node is busy (planning); confirm again",
                                   current_path_id=request.path_id)

    def _answer_confirms(self) -> None:
        """Complete the current path only for a confirm that names it: a second press, or one that
        crossed a completion by tracking, is refused with the reason instead of completing the next."""
        while self.confirms:
            pending = self.confirms.popleft()
            if pending.abandoned:
                continue
            current = self.session.current if self.session is not None else None
            if current is not None and pending.path_id == current.id:
                self._complete("operator")
                now = self.session.current
                pending.answer(True, f"path {pending.path_id} confirmed", now.id if now is not None else 0)
                continue
            done = {r.id: r.completed_by for r in self.session.records if r.completed_at is not None} \
                if self.session is not None else {}
            if pending.path_id in done:
                reason = f"path {pending.path_id} was already completed ({done[pending.path_id]})"
            elif current is None:
                phase = "waiting for the region of interest" if self.session is None else self.session.phase.value
                reason = f"no path to confirm ({phase})"
            else:
                reason = f"path {pending.path_id} is not the suggested path"
            if current is not None:
                reason += f"; the suggested path is {current.id}"
            self._drop(GuideStatus.STALE_CONFIRM, reason)
            pending.answer(False, reason, current.id if current is not None else 0)

    def _on_tuning(self, section: str, values, _level: int):
        """dynamic_reconfigure: a change valid with the rest of the config is queued for the main
        loop (the next image, the next planning); otherwise the values in force are kept."""
        current = getattr(self.config, section)
        try:
            changed = dataclasses.replace(current, **{name: values[name] for name in TUNABLE[section]})
            changed.validate()
        except ValueError as error:
            rospy.logwarn(f"dynamic_reconfigure of ~{section} refused: {error}")
            for name in TUNABLE[section]:
                values[name] = getattr(current, name)
            return values
        self.tuning.append((section, changed))
        return values

    def _apply_tuning(self) -> None:
        while self.tuning:
            section, changed = self.tuning.popleft()
            if changed == getattr(self.config, section):
                continue
            self.config = dataclasses.replace(self.config, **{section: changed})
            if section == "analysis" and self.session is not None:
                self.analyzer = ImageAnalyzer(self.geometry, changed)
            elif section == "session" and self.session is not None:
                self.session.config = changed
            tuned = ", ".join(f"{name} {getattr(changed, name)}" for name in TUNABLE[section])
            rospy.loginfo(f"~{section} tuned: {tuned}")

    def _on_done_button(self, feedback: InteractiveMarkerFeedback) -> None:
        if feedback.event_type == InteractiveMarkerFeedback.BUTTON_CLICK and feedback.marker_name.startswith("path_"):
            with contextlib.suppress(ValueError):
                self.confirms.append(PendingConfirm(int(feedback.marker_name[len("path_"):])))

    def _drop(self, reason: str, detail: str) -> None:
        self.drops[reason] += 1
        rospy.logwarn_throttle(2.0, f"dropped input ({reason}): {detail}")

    # --- main loop -----------------------------------------------------------------------------
    def run(self) -> None:
        while self.map is None and not rospy.is_shutdown():
            if not self._collect_roi():
                time.sleep(0.02)
        if rospy.is_shutdown():
            return
        if self.resumed_from:
            self._continue()
            self._recover_from_recording()
        else:
            self._suggest(self.session.start())
        self._save_state()
        next_status = next_markers = next_pose = next_map = next_diagnostics = 0.0
        next_save = time.monotonic() + self.config.node.save_period
        while not rospy.is_shutdown():
            worked = self._process_image()
            now = time.monotonic()
            # Images waiting go before the display (up to a second late): status and markers cost
            # as much as several registrations (bench soak --node-timing).
            behind = worked and bool(self.images)
            if now >= next_save:
                self._save_state()
                next_save = now + self.config.node.save_period
            if now >= next_pose:
                self._track_pose()
                next_pose = now + 0.05
            self._complete_when_registered()
            self._answer_confirms()
            self._apply_tuning()
            if now >= next_diagnostics:
                self._publish_diagnostics()
                next_diagnostics = now + DIAGNOSTICS_PERIOD
            if now >= next_status and (not behind or now >= next_status + 1.0):
                self._publish_status()
                next_status = now + 1.0 / self.config.node.status_rate
            if now >= next_markers and (not behind or now >= next_markers + 1.0):
                self._publish_markers()
                next_markers = now + 1.0 / self.config.node.marker_rate
            if self.config.node.map_period and now >= next_map:
                self._publish_voxel_map()
                next_map = now + self.config.node.map_period
            if not worked:
                time.sleep(0.005)
        self._save_state()
        if not self.store.flush(timeout=10.0):
            rospy.logwarn(f"the last session state was not written within 10 s ({self.store.directory})")

    def _continue(self) -> None:
        """After a resume: the same suggestion again, or what the saved phase had still to do."""
        if self.session.current is not None:
            self._suggest(self.session.current)
        elif self.session.phase == Phase.BLURRED:
            path = self._start_blurred_phase()
            if path is None:
                self._finish()
            else:
                self._suggest(path)
        elif self.session.phase == Phase.DONE:
            self._finish()
        else:
            self._suggest(self.session.start())

    def _process_image(self) -> bool:
        """Register the oldest queued image if its pose is known; False when there was nothing to do."""
        with self.queue_lock:
            if not self.images:
                return False
            queued = self.images[0]
        try:
            checked = self._check_image(queued.message, queued.arrival)
        except InvalidInput as error:
            if self._pop_image(queued):
                self._drop(error.reason, str(error))
            return True
        if checked is None:
            return False            # wait for tf a little longer
        if self._pop_image(queued):
            self._register(*checked, queued.message.header.stamp)
        return True

    def _check_image(self, message: Image, arrival: float | None,
                     recorded: TrackedTransforms | None = None) -> tuple[np.ndarray, np.ndarray] | None:
        """(image, pose) of a message fit to register; None while its pose may still come; InvalidInput
        with the reason it is not. ``recorded``: the recording's transforms (recovery), then the live ones."""
        stamp = message.header.stamp
        if stamp <= self.last_stamp:
            raise InvalidInput(GuideStatus.OUT_OF_ORDER,
                               f"stamp {stamp.to_sec():.3f} not after {self.last_stamp.to_sec():.3f}")
        if message.header.frame_id != self.frames.image:
            raise InvalidInput(GuideStatus.BAD_FRAME,
                               f"frame '{message.header.frame_id}', expected '{self.frames.image}'")
        self._follow_geometry(message)
        image = image_to_array(message, self.geometry.rows, self.geometry.columns)
        pose = self._pose_at(stamp, arrival, recorded)
        if pose is None:
            return None
        if not self.analyzer.has_contact(image):
            raise InvalidInput(GuideStatus.NO_CONTACT, "image is dark: the probe is not coupled to the skin")
        return image, pose

    def _pop_image(self, queued: QueuedImage) -> bool:
        """Take ``queued`` off the queue; False when _on_image evicted it meanwhile (counted queue_full)."""
        with self.queue_lock:
            if not self.images or self.images[0] is not queued:
                return False
            self.images.popleft()
            self.queued_bytes -= len(queued.message.data)
            return True

    def _register(self, image: np.ndarray, pose: np.ndarray, stamp: rospy.Time, live: bool = True) -> None:
        self.last_stamp = stamp
        self.registrar.register(self.analyzer.analyze(image), pose)
        self.skin.add_image(image, pose, self.geometry)      # an image that registers is in contact
        self.images_registered += 1
        if live:
            self.latencies.append((rospy.Time.now() - stamp).to_sec())
            self.speed.update(pose, stamp.to_sec())
        t = stamp.to_sec()
        if not self.coverage_log or t - self.coverage_log[-1][0] >= COVERAGE_LOG_PERIOD:
            self.coverage_log.append((t, self.map.coverage()))
        if self.session.observe_pose(pose):
            self._complete("tracking")

    def _lookup_pose(self, stamp: rospy.Time, arrival: float | None = None,
                     recorded: TrackedTransforms | None = None) -> np.ndarray | None:
        """Probe pose in map at stamp + node/time_offset; None while it may still arrive: for at most
        node/tf_timeout after the image came and after its stamp, so no image holds up the others."""
        when = stamp + self.time_offset
        lookups = ([recorded] if recorded is not None else []) + [self.tracking]
        for tracking in lookups:
            try:
                return tracking.lookup(self.frames.map, self.frames.probe, when)
            except (tf2_ros.LookupException, tf2_ros.ExtrapolationException, tf2_ros.ConnectivityException) as error:
                failure = error
        timeout = self.config.node.tf_timeout
        waited = time.monotonic() - arrival if arrival is not None else 0.0
        if recorded is None and (rospy.Time.now() - when).to_sec() < timeout and waited < timeout:
            return None
        raise InvalidInput(GuideStatus.NO_TF,
                           f"no {self.frames.map} → {self.frames.probe} at {when.to_sec():.3f}: {failure}")

    def _pose_at(self, stamp: rospy.Time, arrival: float | None,
                 recorded: TrackedTransforms | None = None) -> np.ndarray | None:
        """Probe pose in map for an image stamp; None while it may still arrive; InvalidInput when not."""
        pose = self._lookup_pose(stamp, arrival, recorded)
        if pose is None:
            return None
        lo, hi = self.map.bounds()
        distance = np.linalg.norm(np.maximum(0.0, np.maximum(lo - pose[:3, 3], pose[:3, 3] - hi)))
        if distance > self.config.node.max_pose_distance:
            raise InvalidInput(GuideStatus.POSE_OUTSIDE, f"probe {distance:.3f} m away from the region of interest")
        return pose

    def _track_pose(self) -> None:
        """Follow the latest tracked pose, so progress counts also while no image arrives."""
        try:
            self.last_pose = self.tracking.latest(self.frames.map, self.frames.probe)
        except (tf2_ros.TransformException, InvalidInput):
            return
        if self.session.observe_pose(self.last_pose) and self.completing is None:
            self.completing = (self.session.current.id, rospy.Time.now())

    def _complete_when_registered(self) -> None:
        """A path the tracker saw completed ends once the images stamped before that are registered
        (or dropped): the map it is scored and planned on then holds the whole path, however far
        registration lags behind the tracker."""
        if self.completing is None:
            return
        path_id, stamp = self.completing
        with self.queue_lock:
            if self.images and self.images[0].message.header.stamp <= stamp:
                return
        self.completing = None
        if self.session.current is not None and self.session.current.id == path_id:
            self._complete("tracking")

    # --- the device's image geometry and the automatic region of interest ----------------------
    def _source_geometry(self, rows: int, columns: int) -> ImageGeometry | None:
        """The ``probe/image`` geometry, re-read (at most once a second) when an image does not fit
        the current one: a source (replay, igtl_bridge, video_source, tcp_stream) sets it there."""
        if (rows, columns) == (self.geometry.rows, self.geometry.columns):
            return self.geometry
        now = time.monotonic()
        if now < self.next_geometry_read:
            return None
        self.next_geometry_read = now + 1.0
        try:
            geometry = ProbeSetup.from_mapping(rospy.get_param("probe", {})).image
        except (ValueError, KeyError, TypeError) as error:
            rospy.logwarn_throttle(5.0, f"parameters 'probe/image': {error}")
            return None
        return geometry if (geometry.rows, geometry.columns) == (rows, columns) else None

    def _follow_geometry(self, message: Image) -> None:
        """Take the device's image size before the first registered frame; later it must stay."""
        geometry = self._source_geometry(message.height, message.width)
        if geometry is None or geometry == self.geometry:
            return
        if self.images_registered:
            raise InvalidInput(GuideStatus.BAD_SIZE, f"{message.height}×{message.width} after {self.images_registered} "
                               f"frames of {self.geometry.rows}×{self.geometry.columns}")
        rospy.loginfo(f"image geometry from the source: {geometry.rows}×{geometry.columns} pixels of "
                      f"{geometry.spacing_u * 1e3:.4f} × {geometry.spacing_v * 1e3:.4f} mm")
        self._build_core(self.map, geometry, self.session.planner.config)
        self._suggest(self.session.start())

    def _collect_roi(self) -> bool:
        """node/roi_auto: note the pose of each queued image; once roi_auto_frames have one, or no
        image came for roi_auto_idle s, the region of interest is the box around their planes."""
        node, worked = self.config.node, False
        for queued in list(self.images):
            message = queued.message
            key = message.header.stamp
            if key in self.roi_poses:
                continue
            geometry = self._source_geometry(message.height, message.width)
            if geometry is None:
                self.roi_poses[key] = None
                continue
            try:
                pose = self._lookup_pose(key, queued.arrival)
            except InvalidInput:
                self.roi_poses[key] = None
                continue
            if pose is None:
                break                   # tf may still come; keep the order
            self.geometry = geometry
            self.roi_poses[key] = (pose, geometry)
            worked = True
        found = [entry for entry in self.roi_poses.values() if entry is not None]
        idle = self.last_arrival and time.monotonic() - self.last_arrival >= node.roi_auto_idle
        if not found or (len(found) < node.roi_auto_frames and not idle):
            return worked
        geometry = found[-1][1]
        poses = [pose for pose, g in found if g == geometry]
        roi = sweep_roi(poses, geometry, self.config.roi.voxel_size, node.roi_auto_margin,
                        self.config.roi.priority_boxes)
        planner = self._planner_for(roi)
        rospy.loginfo(f"roi_auto: region of interest around {len(poses)} frames: centre "
                      f"{np.round(roi.center, 4).tolist()} m, size {np.round(roi.size, 4).tolist()} m")
        self._build_core(VoxelMap(roi), geometry, planner)
        self.roi_poses.clear()
        return True

    # --- guidance ------------------------------------------------------------------------------
    def _suggest(self, path) -> None:
        now = rospy.Time.now()
        self.path_pub.publish(scan_path_to_msg(path, self.frames.map, now))
        self.plan_pub.publish(scan_path_to_path(path, self.frames.map, now))
        self.done_button.clear()
        self.done_button.insert(markers.done_button(path, self.frames.map), self._on_done_button)
        self.done_button.applyChanges()
        rospy.loginfo(f"path {path.id} ({path.kind.name}): {path.description}; expected gain "
                      f"{path.expected_gain:.0f} voxels; coverage {100 * self.map.coverage():.1f} %")

    def _use_skin(self) -> None:
        """Before a plan: the skin estimate as it stands, for the planner (skin/estimate) and
        published for the scan-plane estimator and RViz (its fitted nodes)."""
        if self.config.skin.estimate:
            self.session.planner.surface = self.skin.surface()
        self.skin_pub.publish(points_to_cloud(self.skin.node_points(), self.frames.map, rospy.Time.now()))

    def _on_skin_cloud(self, message: PointCloud2) -> None:
        """A depth camera's skin points (map frame); fused before the next plan (the main loop's)."""
        if message.header.frame_id != self.frames.map:
            rospy.logwarn_throttle(10.0, f"guide/skin_surface: frame '{message.header.frame_id}', expected "
                                         f"'{self.frames.map}': ignored")
            return
        self.skin_clouds.append(cloud_to_points(message))

    def _complete(self, by: str) -> None:
        if self.session.current is None:
            return
        rospy.loginfo(f"path {self.session.current.id} completed ({by})")
        self._fuse_clouds()
        self._use_skin()
        self.surface_pub.publish(points_to_cloud(self.map.inclusion_boundary(), self.frames.map, rospy.Time.now()))
        self._save_map(self.session.current.id)
        path = self.session.complete_current(by)
        if path is None and self.session.phase == Phase.BLURRED:
            path = self._start_blurred_phase()
        if path is not None:
            self._suggest(path)
        elif self.session.phase == Phase.DONE:
            self._finish()
        self._save_state()

    def _fuse_clouds(self) -> None:
        while self.skin_clouds:
            self.skin.add_cloud(self.skin_clouds.popleft())

    def _start_blurred_phase(self):
        """The session chooses the blurred voxels and makes the REFINE paths; the node asks the
        scan-plane estimator about them."""
        chosen = self.session.refine_queries(self.config.node.blurred_queries)
        if len(chosen) == 0:
            rospy.loginfo("no blurred voxels: nothing to re-aim at")
            return self.session.start_refine([], [])
        service = "guide/estimate_scan_plane"
        try:
            rospy.wait_for_service(service, timeout=self.config.node.estimator_timeout)
            viewpoint = self.last_pose[:3, 3] if self.last_pose is not None else np.array([0.0, 0.0, 0.0])
            response = rospy.ServiceProxy(service, EstimateScanPlane)(EstimateScanPlaneRequest(
                voxels=[Point(*c) for c in chosen.tolist()], viewpoint=Point(*map(float, viewpoint))))
        except (rospy.ROSException, rospy.ServiceException) as error:
            rospy.logwarn(f"blurred phase skipped: the scan_plane_estimator service '{service}' is not available "
                          f"({error}); start scan_plane_estimator_node to re-aim at {len(chosen)} blurred voxels")
            return self.session.start_refine([], [])
        path = self.session.refine_from_estimates(chosen, *scan_plane_estimates(response))
        rospy.loginfo(f"blurred phase: {sum(response.valid)} of {len(chosen)} blurred voxels have a scan plane; "
                      f"{len(self.session.refine_queue) + (path is not None)} REFINE paths")
        return path

    def _finish(self) -> None:
        self.done_button.clear()
        self.done_button.applyChanges()
        # The log is thinned to COVERAGE_LOG_PERIOD: its last entry must be the map summary.json describes.
        self.coverage_log.append((self.last_stamp.to_sec(), self.map.coverage()))
        counts = self.map.counts()
        rospy.loginfo(f"session DONE: coverage {100 * self.map.coverage():.1f} %, {counts['blurred']} blurred "
                      f"and {counts['weak']} weak voxels")
        if self.config.node.results_dir and not self.results_written:
            # The labelmap first: summary.json's arrival tells a watcher that the session's files are all there.
            os.makedirs(self.config.node.results_dir, exist_ok=True)
            targets, aimed = self.session.refine_targets, self.session.refine_aimed
            labelmap, colours = export_guidance_labelmap(
                self.map, os.path.join(self.config.node.results_dir, "guidance"))
            json_path, png_path = write_summary(
                self.config.node.results_dir, coverage_log=self.coverage_log, records=self.session.records,
                drops=dict(self.drops), counts=counts, phase=self.session.phase.value,
                extra={"voxel_size": self.map.voxel_size, "images_registered": self.images_registered,
                       "before_refine": self.session.before_refine,
                       "refine_targets": None if targets is None else int(targets.sum()),
                       "refine_targets_left": None if targets is None else int((targets & self.map.blurred).sum()),
                       "refine_aimed": None if aimed is None else int(aimed.sum()),
                       "refine_aimed_left": None if aimed is None else int((aimed & self.map.blurred).sum()),
                       "given_up_voxels": int(self.session.given_up.sum()),
                       "stop_reason": self.session.stop_reason})
            self.results_written = True
            rospy.loginfo(f"results written: {labelmap} with {colours} (3D Slicer), {json_path}, {png_path}")

    # --- output --------------------------------------------------------------------------------
    def _publish_status(self) -> None:
        counts = self.map.counts()
        status = GuideStatus(phase=self.session.phase.value, coverage=1.0 - counts["unknown"] / self.map.size,
                             voxels_unknown=counts["unknown"], voxels_background=counts["background"],
                             voxels_inclusion=counts["inclusion"], voxels_obstacle=counts["obstacle"],
                             voxels_blurred=counts["blurred"], voxels_weak=counts["weak"],
                             images_registered=self.images_registered, last_image_stamp=self.last_stamp,
                             paths_suggested=len(self.session.records),
                             paths_completed=sum(r.completed_at is not None for r in self.session.records),
                             drop_reasons=list(self.drops), drop_counts=list(self.drops.values()),
                             last_planning_time=self.session.last_planning_time,
                             latency_median=float(np.median(self.latencies)) if self.latencies else 0.0,
                             latency_p99=float(np.percentile(self.latencies, 99)) if self.latencies else 0.0)
        status.header.stamp = rospy.Time.now()
        status.session_dir, status.resumed_from = self.session_dir, self.resumed_from
        status.speed_warning = self.speed.warning(rospy.get_time())
        status.remaining_coverage, status.stop_reason = self.session.remaining_coverage, self.session.stop_reason
        current = self.session.current
        if current is not None:
            status.current_path_id = current.id
            status.current_path_progress = self.session.progress.fraction
            status.next_action = current.description
            status.path_expected_duration = current.expected_duration
        else:
            status.next_action = "done" if self.session.phase == Phase.DONE else "planning"
        self.status_pub.publish(status)

    def _publish_diagnostics(self) -> None:
        """Node health for rqt_robot_monitor and the like: a warning while registration falls behind."""
        queued = len(self.images)
        p99 = float(np.percentile(self.latencies, 99)) if self.latencies else 0.0
        behind = queued > self.config.node.queue_size // 2 or self.queued_bytes > self.config.node.queue_bytes // 2
        level = DiagnosticStatus.WARN if behind or p99 > 1.0 else DiagnosticStatus.OK
        message = ("registration is behind" if behind else "registration latency p99 over 1 s" if p99 > 1.0
                   else "registering")
        values = {"phase": self.session.phase.value if self.session else "waiting for the region of interest",
                  "coverage": f"{self.map.coverage():.4f}" if self.map is not None else "0",
                  "images_registered": self.images_registered, "images_queued": queued,
                  "bytes_queued": self.queued_bytes, "latency_p99_s": f"{p99:.4f}",
                  "session_dir": self.session_dir, "resumed_from": self.resumed_from,
                  **{f"dropped_{reason}": count for reason, count in self.drops.items()}}
        self.diagnostics_pub.publish(diagnostics(f"calculation_node: {rospy.get_name()}", level, message, values,
                                                 rospy.Time.now()))

    def _publish_voxel_map(self) -> None:
        """Known voxels' centres with their label (1 background, 2 inclusion, 3 obstacle, 4 blurred,
        5 weak) for igtl_bridge's labelmap; nothing while nobody subscribes."""
        if self.voxel_map_pub.get_num_connections() == 0:
            return
        labels = self.map.state.astype(np.float32)
        labels[self.map.weak] = 5.0
        labels[self.map.blurred] = 4.0
        known = np.flatnonzero(self.map.state.reshape(-1))
        self.voxel_map_pub.publish(labelled_cloud(self.map.centers_of(known), labels.reshape(-1)[known],
                                                  self.frames.map, rospy.Time.now()))

    def _publish_markers(self) -> None:
        if self.marker_pub.get_num_connections() == 0:
            return                      # nobody watches: a headless session spends nothing on the display
        self.marker_pub.publish(self.display.markers(self.map, self.session, rospy.Time.now(),
                                                     self.speed.warning(rospy.get_time())))


def main() -> None:
    rospy.init_node("calculation_node")
    CalculationNode().run()
