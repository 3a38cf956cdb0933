"""Scanning-speed feedback: holes between consecutive image planes are reported while they happen."""
import numpy as np
import pytest

from freehand_us_guide.geometry import ImageGeometry, make_pose, rot_x, upright_probe_pose
from freehand_us_guide.scan_speed import ScanSpeedMonitor, SpeedConfig

GEOMETRY = ImageGeometry()     # 459 × 394 pixels of 0.15 mm: 68.7 mm deep
VOXEL = 0.001
RATE = 20.0                    # Hz, the simulator's image stream


def sweep(monitor, speed, frames=10, start=0.0):
    for i in range(frames):
        t = start + i / RATE
        monitor.update(upright_probe_pose(speed * t, 0.0, -0.10, 0.0), t)
    return start + (frames - 1) / RATE


def test_sliding_at_the_operators_speed_is_fine_and_three_times_faster_is_not():
    monitor = ScanSpeedMonitor(GEOMETRY, VOXEL)
    t = sweep(monitor, 0.008)                       # 0.4 mm between frames
    assert monitor.warning(t) == ""
    t = sweep(monitor, 0.03, start=t + 0.1)         # 1.5 mm between frames
    assert monitor.warning(t).startswith("moving too fast: image planes 1.5 mm apart, at most 1.0 mm")
    assert "at most 20 mm/s" in monitor.warning(t)
    assert monitor.warning(t + 0.9) != "" and monitor.warning(t + 1.1) == ""     # held for 1 s


def test_tilting_faster_than_the_frame_rate_allows_is_told_apart():
    monitor = ScanSpeedMonitor(GEOMETRY, VOXEL)
    rate = 0.35                                     # rad/s, the simulated operator's fan
    for i in range(10):
        t = i / RATE
        monitor.update(upright_probe_pose(0.0, 0.0, -0.10, 0.0) @ make_pose(rot_x(rate * t), np.zeros(3)), t)
    deep = 1e3 * GEOMETRY.depth * rate / RATE      # ≈ 1.2 mm at the deepest row
    assert monitor.warning(t).startswith(f"tilting too fast: the deep end of the image moves {deep:.1f} mm")
    slow = ScanSpeedMonitor(GEOMETRY, 0.002)        # at 2 mm voxels the same fan leaves no hole
    for i in range(10):
        t = i / RATE
        slow.update(upright_probe_pose(0.0, 0.0, -0.10, 0.0) @ make_pose(rot_x(rate * t), np.zeros(3)), t)
    assert slow.warning(t) == ""


def test_a_pause_or_a_jump_after_a_gap_is_not_a_fast_sweep():
    monitor = ScanSpeedMonitor(GEOMETRY, VOXEL, SpeedConfig(max_interval=0.5))
    monitor.update(upright_probe_pose(0.0, 0.0, -0.10, 0.0), 0.0)
    monitor.update(upright_probe_pose(0.05, 0.0, -0.10, 0.0), 2.0)     # lifted and put down elsewhere
    assert monitor.warning(2.0) == ""
    with pytest.raises(ValueError, match="speed/hold"):
        SpeedConfig(hold=-1.0).validate()
