"""Session logic of a guided scan (thesis Algorithm 2): initial scan, then plan → wait while the
operator scans → replan, then re-aim at blurred voxels, then done."""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from . import reach, refine, voxel_state
from .geometry import make_pose, rot_x
from .operator_time import path_duration
from .planner import Planner
from .scan_path import CompletionConfig, PathKind, PathProgress, ScanPath
from .strategies import STRATEGIES, Guided, make_strategy
from .validation import check_range
from .voxel_map import VoxelMap


class Phase(str, Enum):
    INITIAL = "INITIAL"
    GUIDING = "GUIDING"
    BLURRED = "BLURRED"
    DONE = "DONE"


@dataclass(frozen=True)
class SessionConfig:
    # Known share of the achievable voxels (known, or unknown and visible from an admissible pose
    # past the obstacles found so far) that ends the guided phase. 1.0: guidance goes on until
    # no sweep reveals planner min_gain voxels (the thesis's second stop clause) or min_gain_rate
    # ends it. The thesis stopped at 0.96 of the RoI, a share that obstacles may put out of reach.
    target_coverage: float = 1.0
    # Expected gain of the best path, as a share of the RoI's voxels, per second of the operator's
    # time (operator_time) below which the guided phase ends (0: never). 1 %/min: replayed on the
    # evaluation's guided sessions, the largest tried threshold whose coverage loss stayed under
    # 1.5 points in every cell (docs/evaluation.md, "stop rule replayed").
    min_gain_rate: float = 0.01 / 60.0
    achievable_cell: float = 0.004       # m, block length of the achievable-voxel estimate (reach.achievable)
    strategy: str = "guided"             # or a baseline: single_resolution, raster, random, initial_only
    seed: int = 0                        # for the random baseline
    max_paths: int = 40                  # guided sweeps at most (0: re-aim right after the initial scan)
    auto_complete: bool = True           # detect path completion from the tracked pose
    max_refine_paths: int = 3            # REFINE paths in the blurred phase
    refine_tilt: float = math.radians(10.0)  # REFINE paths rock the probe this much about the pose
    # REFINE views at most this far off the surface normal: 40° leaves room to the 60° grazing
    # limit for the rock and the operator's wobble, and admits vertical walls seen at the 60° tilt.
    refine_max_angle: float = math.radians(40.0)
    max_attempts: int = 2                # paths that predicted a voxel visible before it stops attracting
    completion: CompletionConfig = field(default_factory=CompletionConfig)

    def validate(self) -> None:
        check_range("session/target_coverage", self.target_coverage, 0.0, 1.0)
        check_range("session/min_gain_rate", self.min_gain_rate, 0.0, 1.0)
        check_range("session/achievable_cell", self.achievable_cell, 2e-4, 0.05)
        if self.strategy not in STRATEGIES:
            raise ValueError(f"parameter 'session/strategy' = {self.strategy!r} must be one of {', '.join(STRATEGIES)}")
        check_range("session/max_paths", self.max_paths, 0, 10000)
        check_range("session/max_refine_paths", self.max_refine_paths, 0, 100)
        check_range("session/refine_tilt", self.refine_tilt, 0.0, math.radians(45.0))
        check_range("session/max_attempts", self.max_attempts, 1, 255)
        check_range("session/refine_max_angle", self.refine_max_angle, 0.0, math.pi / 2)
        check_range("session/completion/position_tolerance", self.completion.position_tolerance, 1e-4, 0.1)
        check_range("session/completion/angle_tolerance", self.completion.angle_tolerance, 1e-3, math.pi)
        check_range("session/completion/required_fraction", self.completion.required_fraction, 0.0, 1.0)


@dataclass
class PathRecord:
    id: int
    kind: str
    poses: int
    expected_gain: float
    suggested_at: float
    completed_at: float | None = None
    completed_by: str | None = None      # "tracking" or "operator"
    coverage_at_start: float = 0.0
    coverage_at_end: float | None = None
    planning_time: float = 0.0
    expected_duration: float = 0.0      # s of operator time the path was expected to take


class GuideSession:
    """Owns the phase, the current path and its progress; the node feeds it poses and images."""

    def __init__(self, voxel_map: VoxelMap, planner: Planner, config: SessionConfig = SessionConfig(),
                 clock=time.monotonic):
        config.validate()
        self.map = voxel_map
        self.planner = planner
        self.config = config
        self.strategy = make_strategy(config.strategy, planner, config.seed, config.max_paths)
        self.clock = clock
        self.phase = Phase.INITIAL
        self.current: ScanPath | None = None
        self.progress: PathProgress | None = None
        self.records: list[PathRecord] = []
        self.refine_queue: list[ScanPath] = []
        self.last_planning_time = 0.0
        self._next_id = 0
        # How often a completed path predicted each voxel visible while it stayed unknown: voxels in
        # shadows the images reveal but the map does not explain yet stop attracting the planner.
        self.attempts = np.zeros(voxel_map.shape, dtype=np.uint8)
        self.before_refine: dict[str, int] | None = None    # blurred and weak voxels when that phase began
        self.refine_targets: np.ndarray | None = None       # the blurred voxels then
        self.refine_aimed: np.ndarray | None = None         # those a REFINE path was made for
        self.probe_pose: np.ndarray | None = None            # the last tracked probe pose (4×4)
        self.achievable: np.ndarray | None = None            # voxels still worth a view, at the last plan
        self.stop_reason = ""                                 # why the guided phase ended
        self._poses = reach.AdmissiblePoses.sparse(planner.config)

    def _suggest(self, path: ScanPath, planning_time: float) -> ScanPath:
        self._timed(path)
        self.current = path
        self.progress = PathProgress(path, self.config.completion)
        self.records.append(PathRecord(path.id, path.kind.name, len(path.poses), path.expected_gain,
                                       self.clock(), coverage_at_start=self.map.coverage(),
                                       planning_time=planning_time, expected_duration=path.expected_duration))
        return path

    def _timed(self, path: ScanPath) -> float:
        """The path's expected operator time, from the probe pose when the strategy gave none."""
        if path.expected_duration <= 0.0:
            path.expected_duration = path_duration(path.poses, self.probe_pose, self.planner.operator_time)
        return path.expected_duration

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def start(self) -> ScanPath:
        return self._suggest(self.planner.initial_scan(self.map, self._new_id()), 0.0)

    def observe_pose(self, probe_pose: np.ndarray) -> bool:
        """Track progress along the current path; True when it is complete by tracking."""
        self.probe_pose = np.array(probe_pose, dtype=float)
        if self.progress is None:
            return False
        self.progress.update(probe_pose)
        return self.config.auto_complete and self.progress.complete

    def complete_current(self, by: str) -> ScanPath | None:
        """Close the current path and suggest the next one (None: the caller must act on the phase).

        In phase BLURRED without queued REFINE paths the caller supplies them with
        ``start_refine`` (or calls ``finish``).
        """
        if self.current is None:
            return None
        record = self.records[-1]
        record.completed_at, record.completed_by = self.clock(), by
        record.coverage_at_end = self.map.coverage()
        self._count_attempts(self.current)
        if self.probe_pose is None:                 # untracked: the operator ended where the path does
            self.probe_pose = self.current.poses[-1].copy()
        self.current, self.progress = None, None
        if self.phase in (Phase.INITIAL, Phase.GUIDING):
            path = self._plan()
            if path is not None:
                self.phase = Phase.GUIDING
                return path
            # Re-aiming at blurred voxels is part of guidance; the baselines end here.
            self.phase = Phase.BLURRED if isinstance(self.strategy, Guided) else Phase.DONE
            return None
        if self.phase == Phase.BLURRED and self.refine_queue:
            return self._suggest(self.refine_queue.pop(0), 0.0)
        self.phase = Phase.DONE
        return None

    def _count_attempts(self, path: ScanPath) -> None:
        predicted = self.planner.visible_indices(self.map, path.poses)
        missed = predicted[self.map.state.reshape(-1)[predicted] == voxel_state.UNKNOWN]
        attempts = self.attempts.reshape(-1)
        attempts[missed] = np.minimum(attempts[missed] + 1, 255)

    @property
    def given_up(self) -> np.ndarray:
        """Unknown voxels that max_attempts paths predicted visible and did not reveal."""
        return (self.attempts >= self.config.max_attempts) & (self.map.state == voxel_state.UNKNOWN)

    def _planning_map(self) -> VoxelMap:
        given_up = self.given_up
        if not given_up.any():
            return self.map
        planning = self.map.copy()
        planning.state[given_up] = voxel_state.BACKGROUND   # worth nothing to the planner, blocks nothing
        return planning

    def update_achievable(self) -> None:
        """The voxels still worth a view: unknown, not given up, and visible from an admissible
        pose past the obstacles found so far (reach.achievable, 50-90 ms at 1 and 2 mm)."""
        seen = reach.achievable(self.map, self.planner.geometry, self._poses, self.planner.surface_of(self.map),
                                self.config.achievable_cell)
        self.achievable = seen & (self.map.state == voxel_state.UNKNOWN) & ~self.given_up

    def coverage_of_achievable(self) -> float:
        """Known voxels / (known + still achievable) at the last plan (the target_coverage measure)."""
        known = int((self.map.state != voxel_state.UNKNOWN).sum())
        left = 0 if self.achievable is None else int(self.achievable.sum())
        return known / (known + left) if known + left else 1.0

    @property
    def remaining_coverage(self) -> float:
        """Share of the RoI's voxels still unknown and achievable as of the last plan (NaN before one):
        the voxels learnt since drop out at once (1 ms at 1 mm)."""
        if self.achievable is None:
            return float("nan")
        return float(np.count_nonzero(self.achievable & (self.map.state == voxel_state.UNKNOWN)) / self.map.size)

    def _plan(self) -> ScanPath | None:
        guided = sum(1 for r in self.records if r.kind != PathKind.INITIAL.name)
        started = time.perf_counter()
        self.update_achievable()
        if self.coverage_of_achievable() >= self.config.target_coverage:
            return self._stop(f"{100 * self.coverage_of_achievable():.1f} % of the achievable voxels known "
                              f"(session/target_coverage {self.config.target_coverage:g})")
        if guided >= self.config.max_paths:
            return self._stop(f"{guided} guided paths (session/max_paths)")
        # Algorithm 2: the priority map follows the map before every plan (counted in the planning time).
        self.map.update_priority(self.planner.config.priority_margin)
        path = self.strategy.next_path(self._planning_map(), self._next_id, self.probe_pose)
        self.last_planning_time = time.perf_counter() - started
        if path is None:
            return self._stop("no path reveals enough voxels")
        rate = path.expected_gain / self.map.size / max(self._timed(path), 1e-3)
        if isinstance(self.strategy, Guided) and rate < self.config.min_gain_rate:
            return self._stop(f"the best path would add {100 * 60 * rate:.2f} % of the region per minute "
                              f"(session/min_gain_rate {100 * 60 * self.config.min_gain_rate:.2f} %/min)")
        self._next_id += 1
        return self._suggest(path, self.last_planning_time)

    def _stop(self, reason: str) -> None:
        """End the guided phase for ``reason`` (kept for the status and the summary)."""
        self.stop_reason = reason
        return None

    def refine_queries(self, max_queries: int) -> np.ndarray:
        """Phase BLURRED begins: note its blurred voxels (the targets) and return the centres to
        ask the scan-plane estimator about. Weak voxels are not targets: a view along the surface
        normal does not bring back a signal lost to attenuation (docs/scan_plane_estimator.md)."""
        counts = self.map.counts()
        self.before_refine = {"blurred": counts["blurred"], "weak": counts["weak"]}
        self.refine_targets = self.map.blurred.copy()
        return refine.sample_targets(self.map, self.refine_targets, max_queries)

    def refine_from_estimates(self, voxels: np.ndarray, valid: np.ndarray, inner_normals: np.ndarray,
                              skin_points: np.ndarray, probe_poses: np.ndarray) -> ScanPath | None:
        """The estimator's answers for ``voxels`` → REFINE paths: the views within refine_max_angle
        of the surface normal, grouped into at most max_refine_paths poses (the first suggested)."""
        along = refine.views_along_normal(voxels, inner_normals, skin_points, self.config.refine_max_angle)
        valid = np.asarray(valid, dtype=bool) & along
        groups, members = refine.group_poses(np.asarray(probe_poses).reshape(-1, 4, 4)[valid],
                                             self.config.max_refine_paths)
        served = np.concatenate(members) if members else np.zeros(0, dtype=int)
        flat, inside = self.map.index_of(np.asarray(voxels, dtype=float).reshape(-1, 3)[valid][served])
        self.refine_aimed = np.zeros(self.map.shape, dtype=bool)
        self.refine_aimed.flat[flat[inside]] = True
        return self.start_refine(groups, [float(len(m)) for m in members])

    def start_refine(self, probe_poses: list[np.ndarray], gains: list[float]) -> ScanPath | None:
        """Queue REFINE paths (a short rock about each pose) for the blurred phase; suggest the first.

        A pose at the tilt limit rocks only back from it: the probe never tilts beyond the
        planner's max_tilt."""
        tilt = self.config.refine_tilt
        limit = math.cos(self.planner.config.max_tilt) - 1e-9
        for pose, gain in list(zip(probe_poses, gains))[: self.config.max_refine_paths]:
            rocked = [pose @ make_pose(rot_x(a), np.zeros(3)) for a in (-tilt, 0.0, tilt)]
            poses = [p for p in rocked if p is rocked[1] or p[2, 2] >= limit]   # cos of the tilt from upright
            self.refine_queue.append(ScanPath(id=self._new_id(), kind=PathKind.REFINE, poses=poses, anchor=pose,
                                              expected_gain=gain,
                                              description=f"refine: rock ±{math.degrees(tilt):.0f}° about the "
                                                          "suggested pose to see blurred voxels along their normal"))
        if not self.refine_queue:
            self.phase = Phase.DONE
            return None
        return self._suggest(self.refine_queue.pop(0), 0.0)

    def finish(self) -> None:
        self.current, self.progress = None, None
        self.phase = Phase.DONE

    def state(self) -> dict:
        """Everything a restart needs to go on as if uninterrupted (copies; the map is saved apart).

        The strategy's name is kept to refuse resuming under another strategy, whose position
        (a raster lane, a random generator) would mean nothing.
        """
        return {"phase": self.phase.value,
                "current": None if self.current is None else self.current.state(),
                "progress": None if self.progress is None else self.progress.state(),
                "records": [dataclasses.asdict(record) for record in self.records],
                "refine_queue": [path.state() for path in self.refine_queue],
                "attempts": self.attempts.copy(),
                "next_id": self._next_id,
                "last_planning_time": self.last_planning_time,
                "before_refine": None if self.before_refine is None else dict(self.before_refine),
                "refine_targets": None if self.refine_targets is None else self.refine_targets.copy(),
                "refine_aimed": None if self.refine_aimed is None else self.refine_aimed.copy(),
                "strategy": self.config.strategy,
                "strategy_state": self.strategy.state(),
                "probe_pose": None if self.probe_pose is None else self.probe_pose.copy(),
                "stop_reason": self.stop_reason}

    @classmethod
    def restore(cls, state: dict, voxel_map: VoxelMap, planner: Planner, config: SessionConfig = SessionConfig(),
                clock=time.monotonic) -> "GuideSession":
        """The session saved by :meth:`state`, on the restored ``voxel_map``; planner and config are the caller's."""
        if state["strategy"] != config.strategy:
            raise ValueError(f"the saved session ran strategy {state['strategy']!r}, "
                             f"parameter 'session/strategy' is {config.strategy!r}")
        attempts = np.asarray(state["attempts"])
        if attempts.shape != voxel_map.shape or attempts.dtype != np.uint8:
            raise ValueError(f"saved attempts are {attempts.dtype} {attempts.shape}, "
                             f"the map is {voxel_map.shape}")
        session = cls(voxel_map, planner, config, clock)
        session.phase = Phase(state["phase"])
        if state["current"] is not None:
            session.current = ScanPath.from_state(state["current"])
            session.progress = PathProgress(session.current, config.completion)
            session.progress.restore(state["progress"])
        session.records = [PathRecord(**record) for record in state["records"]]
        session.refine_queue = [ScanPath.from_state(path) for path in state["refine_queue"]]
        session.attempts = attempts.copy()
        session._next_id = int(state["next_id"])
        session.last_planning_time = float(state["last_planning_time"])
        session.before_refine = state["before_refine"]
        session.refine_targets = None if state["refine_targets"] is None else np.asarray(state["refine_targets"], bool)
        session.refine_aimed = None if state.get("refine_aimed") is None else np.asarray(state["refine_aimed"], bool)
        session.strategy.restore(state["strategy_state"])
        session.probe_pose = None if state.get("probe_pose") is None else np.asarray(state["probe_pose"], float)
        session.stop_reason = str(state.get("stop_reason", ""))
        if session.phase == Phase.GUIDING:
            session.update_achievable()
        return session
