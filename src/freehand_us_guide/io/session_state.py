"""Crash-safe session state: the voxel map, the guide session and the node's own counters, saved so
that a restarted calculation node goes on where it stopped (issue 17, item 1).

A save comes in two steps so that the main loop does not wait for the disk: :func:`snapshot`
copies whatever the loop goes on changing, then :meth:`SessionStore.save` (or ``save_async``, on
a thread of its own) encodes, compresses, checksums and writes that copy, which nobody else holds.

One file a save, ``<folder>/state/<seq:06d>.npz``, readable with ``np.load(allow_pickle=False)``
(nothing is pickled: a state file can be read without trusting its author). Entries:
``format_version``; ``document``, the state as UTF-8 JSON with every array replaced by the name
of its entry; the arrays (bool grids bit-packed); ``sha256``, the digest of every other entry's
name, dtype, shape and bytes. The file is written under a temporary name, fsynced, renamed over
its final name and its folder fsynced: a crash leaves the previous file or the whole new one. The
digest catches what a disk or a copy damaged later. The last ``KEEP`` files are kept, so a file
found damaged still leaves an older one to resume from.

Measured on the RoI of config/guide.yaml (120 × 120 × 60 mm), a map with boundaries at voxel
scale, 40 records and the blurred-phase targets as an extra; 2 shared cores under a load of
about 2; min/median of 7, ms (write: encode, compress, hash, fsync, rename, fsync):

    voxel   voxels   snapshot   write     read     file
    2 mm    0.11 M   0.5/0.6    6/9       3/5      0.05 MB
    1 mm    0.86 M   1.2/1.4    22/30     12/13    0.31 MB
    0.5 mm  6.9 M    7/11       143/150   71/78    2.0 MB

During a background write the longest wait of a main loop was 3-11 ms (medians; zlib, hashlib
and the file writes release the interpreter lock, the rest is this machine's load). An hour's
coverage log at 30 fps (108,000 entries) adds 25-30 ms to a write and 0.8 MB given as an (n, 2)
array; given as a list of tuples, the writer thread first makes it one array, holding the lock
for about 20 ms an hour of log. Zip level 1: level 6 took 3.5 times as long at 0.5 mm for a
file 25 % smaller; no compression, 19 MB a file.
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import pathlib
import re
import threading
import time
import zipfile
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..config import from_mapping
from ..planner import Planner
from ..session import GuideSession, SessionConfig
from ..voxel_map import RoiConfig, VoxelMap
from .map_io import GRIDS

FORMAT_VERSION = 1
KEEP = 3
SUBFOLDER = "state"
_NAME = re.compile(r"^(\d{6,})\.npz$")
_HEADER = ("format_version", "document", "sha256")
# Markers of the JSON document for what JSON has no type for; dict keys may not start with "__".
_ARRAY, _BITS, _TUPLE, _ROWS = "__array__", "__bits__", "__tuple__", "__rows__"

Report = Callable[[pathlib.Path, str], None]
_SERIALS = itertools.count()


@dataclass
class SessionState:
    """What a restart needs: the map (its config and grids), the session, and the node's extras.

    ``extras`` holds the node's own state (coverage log, drop counters, ...): JSON values,
    tuples and numpy arrays, in dicts with string keys and lists.
    """

    roi: dict                                   # RoiConfig fields (dataclasses.asdict)
    grids: dict[str, np.ndarray]                # map_io.GRIDS
    session: dict                               # GuideSession.state()
    extras: dict[str, Any] = field(default_factory=dict)
    # Order of the snapshots in this process: a save never puts an older one over a newer one,
    # whichever thread gets to the disk first.
    serial: int = field(default_factory=lambda: next(_SERIALS), compare=False, repr=False)


class StateError(ValueError):
    """A state file that cannot be used: a wrong format, a damaged or missing part."""


class RoiMismatch(ValueError):
    """The saved map covers another region or voxel size than the configured one."""


def _copy(value):
    """Arrays copied, dicts copied all the way down, lists one level (their items must not change):
    the coverage log grows by 30 tuples a second, and copying it item by item would cost the loop."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, dict):
        return {key: _copy(item) for key, item in value.items()}
    if isinstance(value, list):
        return list(value)
    return value


def snapshot(session: GuideSession, extras: dict[str, Any] | None = None) -> SessionState:
    """A copy of the session, its map and ``extras`` that later changes do not reach (see _copy)."""
    voxel_map = session.map
    return SessionState(roi=dataclasses.asdict(voxel_map.config),
                        grids={name: getattr(voxel_map, name).copy() for name in GRIDS},
                        session=session.state(), extras=_copy(extras or {}))


def restore(state: SessionState, planner: Planner, config: SessionConfig = SessionConfig(),
            roi: RoiConfig | None = None, clock=time.monotonic) -> GuideSession:
    """The saved session on its saved map (``session.map``); planner and config are the caller's.

    ``roi`` is the configured region: a saved map of another region or voxel size is refused
    (RoiMismatch) rather than silently replacing it; None takes the saved one (an automatic
    region, decided by the first frames, is known only from the state).
    """
    saved = from_mapping(RoiConfig, state.roi, "roi")
    if roi is not None and from_mapping(RoiConfig, dataclasses.asdict(roi), "roi") != saved:
        raise RoiMismatch(f"the saved map's region of interest {saved} differs from the configured {roi}")
    voxel_map = VoxelMap(saved)
    for name in GRIDS:
        grid, expected = np.asarray(state.grids[name]), getattr(voxel_map, name)
        if grid.shape != expected.shape or grid.dtype != expected.dtype:
            raise StateError(f"saved {name} grid is {grid.dtype} {grid.shape}, "
                             f"the region gives {expected.dtype} {expected.shape}")
        setattr(voxel_map, name, grid.copy())
    return GuideSession.restore(state.session, voxel_map, planner, config, clock)


def _encode(value, arrays: dict[str, np.ndarray]):
    """``value`` as JSON with its arrays moved to ``arrays``."""
    if isinstance(value, np.ndarray):
        name = f"a{len(arrays)}"
        if value.dtype == bool:          # an eighth of the bytes to compress and to hash
            arrays[name] = np.packbits(value, axis=None)
            return {_BITS: name, "shape": list(value.shape)}
        arrays[name] = value
        return {_ARRAY: name}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        for key in value:
            if not isinstance(key, str) or key.startswith("__"):
                raise TypeError(f"state key {key!r}: keys must be strings not starting with '__'")
        return {key: _encode(item, arrays) for key, item in value.items()}
    if isinstance(value, tuple):
        return {_TUPLE: [_encode(item, arrays) for item in value]}
    if isinstance(value, list):
        # A list of number tuples (the coverage log) as one array: an hour at 30 fps takes 18 ms
        # that way, 87 ms as JSON, with the interpreter lock held either way.
        if value and all(type(item) is tuple for item in value):
            rows = np.array(value)
            if rows.ndim == 2 and rows.dtype.kind in "iuf":
                name = f"a{len(arrays)}"
                arrays[name] = rows
                return {_ROWS: name}
        return [_encode(item, arrays) for item in value]
    return value


def _decode(value, arrays: dict[str, np.ndarray]):
    if isinstance(value, list):
        return [_decode(item, arrays) for item in value]
    if not isinstance(value, dict):
        return value
    if _ARRAY in value:
        return arrays[value[_ARRAY]]
    if _BITS in value:
        shape = tuple(value["shape"])
        return np.unpackbits(arrays[value[_BITS]], count=int(np.prod(shape))).view(bool).reshape(shape)
    if _TUPLE in value:
        return tuple(_decode(item, arrays) for item in value[_TUPLE])
    if _ROWS in value:
        return [tuple(row) for row in arrays[value[_ROWS]].tolist()]
    return {key: _decode(item, arrays) for key, item in value.items()}


def _digest(entries: dict[str, np.ndarray]) -> bytes:
    sha = hashlib.sha256()
    for name in sorted(entries):
        array = np.ascontiguousarray(entries[name])
        sha.update(f"{name}\0{array.dtype.str}\0{array.shape}\0".encode())
        sha.update(array.reshape(-1).view(np.uint8))
    return sha.digest()


def _fsync_directory(folder: pathlib.Path) -> None:
    """Makes a rename or a new entry in ``folder`` survive a power cut, not just a crash."""
    descriptor = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def write_state(path, state: SessionState) -> None:
    """Write ``state`` to ``path`` atomically: a temporary file, fsync, rename, fsync of the folder."""
    path = pathlib.Path(path)
    arrays: dict[str, np.ndarray] = {}
    tree = _encode({"roi": state.roi, "grids": state.grids, "session": state.session, "extras": state.extras},
                   arrays)
    entries = {"format_version": np.array(FORMAT_VERSION, dtype=np.int64),
               "document": np.frombuffer(json.dumps(tree).encode(), dtype=np.uint8), **arrays}
    entries["sha256"] = np.frombuffer(_digest(entries), dtype=np.uint8)
    temporary = path.with_name(f".{path.name}.tmp")
    try:
        with open(temporary, "wb") as file:
            # Level 1: the grids' long runs compress about as well as at the default level 6, in less time.
            with zipfile.ZipFile(file, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
                for name, array in entries.items():
                    with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                        np.lib.format.write_array(member, array, allow_pickle=False)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)


def read_state(path) -> SessionState:
    """The state in ``path``; StateError (or the zip/numpy error) when it is not whole and unchanged."""
    with np.load(pathlib.Path(path), allow_pickle=False) as archive:
        entries = {name: archive[name] for name in archive.files}
    missing = [name for name in _HEADER if name not in entries]
    if missing:
        raise StateError(f"no {', '.join(missing)} entry")
    version = int(entries["format_version"])
    if version != FORMAT_VERSION:
        raise StateError(f"state format {version}, this version reads {FORMAT_VERSION}")
    stored = entries.pop("sha256").tobytes()
    if _digest(entries) != stored:
        raise StateError("checksum mismatch: the file changed after it was written")
    document = json.loads(entries.pop("document").tobytes().decode())
    tree = _decode(document, entries)
    if not isinstance(tree, dict) or set(tree) != {"roi", "grids", "session", "extras"}:
        raise StateError("the document is not a session state")
    if set(tree["grids"]) != set(GRIDS):
        raise StateError(f"grids {sorted(tree['grids'])}, a map has {list(GRIDS)}")
    return SessionState(**tree)


class SessionStore:
    """The state files of one session folder, ``<folder>/state/<seq:06d>.npz``; one writer a folder.

    Nothing on disk changes until the first save, so a store can also read an earlier session's
    folder. ``report(path, reason)`` hears of every file skipped as unusable and (on the writer
    thread) of every failed background save: there is no caller to raise those to.
    """

    def __init__(self, folder, keep: int = KEEP, report: Report | None = None):
        if keep < 1:
            raise ValueError(f"keep = {keep}: at least the newest state must be kept")
        self.directory = pathlib.Path(folder) / SUBFOLDER
        self.keep = keep
        self.report: Report = report or (lambda path, reason: None)
        self._next: int | None = None            # sequence number of the next save
        self._newest: int | None = None          # serial of the newest state written
        self._write_lock = threading.Lock()
        self._pending: SessionState | None = None
        self._busy = False
        self._wakeup = threading.Condition()
        self._worker: threading.Thread | None = None

    def _numbered(self) -> list[tuple[int, pathlib.Path]]:
        if not self.directory.is_dir():
            return []
        return sorted((int(m.group(1)), entry) for entry in self.directory.iterdir() if (m := _NAME.match(entry.name)))

    def files(self) -> list[pathlib.Path]:
        """State files, oldest first."""
        return [entry for _, entry in self._numbered()]

    def save(self, state: SessionState) -> pathlib.Path | None:
        """Write ``state`` as the newest file and drop all but the last ``keep``; returns its path,
        None when a newer snapshot is on disk already (it holds all of this one)."""
        with self._write_lock:
            if self._newest is not None and state.serial < self._newest:
                return None
            if not self.directory.is_dir():
                self.directory.mkdir(parents=True)
                _fsync_directory(self.directory.parent)
            if self._next is None:
                # After the newest file, damaged or not: a resumed session never overwrites one.
                self._next = max((number for number, _ in self._numbered()), default=0) + 1
            path = self.directory / f"{self._next:06d}.npz"
            self._next += 1
            write_state(path, state)
            self._newest = state.serial
            for old in self.files()[:-self.keep]:
                old.unlink()
            for leftover in self.directory.glob(".*.tmp"):      # a write a crash interrupted
                leftover.unlink()
            return path

    def save_async(self, state: SessionState) -> None:
        """Save ``state`` (a snapshot nobody changes any more) on the store's thread.

        A state still waiting when a newer one comes is replaced: the newer one holds all of it.
        """
        with self._wakeup:
            self._pending = state
            if self._worker is None:
                self._worker = threading.Thread(target=self._run, name="session-state-writer", daemon=True)
                self._worker.start()
            self._wakeup.notify_all()

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until the states given to save_async are written; False if ``timeout`` passed first."""
        with self._wakeup:
            return self._wakeup.wait_for(lambda: self._pending is None and not self._busy, timeout)

    def _run(self) -> None:
        while True:
            with self._wakeup:
                self._wakeup.wait_for(lambda: self._pending is not None)
                state, self._pending, self._busy = self._pending, None, True
            try:
                self.save(state)
            except Exception as error:   # the thread must live on and say why, whatever went wrong
                self.report(self.directory, f"save failed: {type(error).__name__}: {error}")
            finally:
                with self._wakeup:
                    self._busy = False
                    self._wakeup.notify_all()

    def load_latest(self) -> tuple[SessionState, pathlib.Path] | None:
        """The newest usable state and its file, reporting each newer one skipped; None if none is."""
        for path in reversed(self.files()):
            try:
                return read_state(path), path
            except Exception as error:   # damaged bytes fail anywhere in zipfile, zlib or numpy
                self.report(path, f"{type(error).__name__}: {error}")
        return None
