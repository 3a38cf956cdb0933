"""The pure helpers of bench soak / bench scale (the benchmarks themselves are not tests)."""
import math
import os

import numpy as np
import pytest

from freehand_us_guide.bench import soak
from freehand_us_guide.probe import Mount


def test_camera_pose_matches_the_mount_formula_of_check_bad_inputs():
    # check_bad_inputs.camera_transform: upright probe at p ⇒ camera at p − Rz(90°)·offset, yaw +90°.
    probe = soak.Loop(tilt=0.0, yaw=0.0, amplitude=(0.0, 0.0)).pose(0.0)
    camera = soak.camera_pose(probe, Mount().matrix())
    offset = np.array([-0.0398, -0.0175, -0.1065])
    rz90 = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(camera[:3, 3], probe[:3, 3] - rz90 @ offset, atol=1e-12)
    np.testing.assert_allclose(camera[:3, :3], rz90, atol=1e-12)
    np.testing.assert_allclose(camera @ Mount().matrix(), probe, atol=1e-12)


def test_loop_stays_on_the_skin_over_the_workspace_and_is_periodic():
    loop = soak.Loop()
    poses = np.array([loop.pose(t) for t in np.linspace(0.0, loop.period, 721)])
    assert np.all(np.abs(poses[:, 0, 3]) <= loop.amplitude[0] + 1e-12)
    assert np.all(np.abs(poses[:, 1, 3]) <= loop.amplitude[1] + 1e-12)
    np.testing.assert_allclose(poses[:, 2, 3], loop.surface_z - loop.press)
    np.testing.assert_allclose(poses[0], poses[-1], atol=1e-12)
    step = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / (loop.period / 720)
    assert step.max() <= loop.max_speed() * 1.001
    assert loop.max_speed() < 0.009          # slower than the simulated operator's 8 mm/s and more


def test_frame_index_is_the_nearest_rendered_frame_and_wraps():
    assert soak.frame_index(0.0, 120.0, 120) == 0
    assert soak.frame_index(1.4, 120.0, 120) == 1
    assert soak.frame_index(1.6, 120.0, 120) == 2
    assert soak.frame_index(119.8, 120.0, 120) == 0
    assert soak.frame_index(365.0, 120.0, 60) == soak.frame_index(5.0, 120.0, 60)


def test_rss_summary_starts_after_warmup_and_fits_a_slope():
    samples = [(t, 300.0 + (50.0 if t < 60 else 0.0) + 0.01 * t) for t in range(0, 600, 5)]
    summary = soak.rss_summary(samples, warmup=60.0)
    assert summary["start"] == pytest.approx(300.6)
    assert summary["end"] == pytest.approx(305.95)
    assert summary["growth"] == pytest.approx(5.35)
    assert summary["slope_per_h"] == pytest.approx(36.0)
    assert summary["max"] == pytest.approx(350.55)
    # medians of 60…115 s and 540…595 s
    assert summary["median_growth"] == pytest.approx(0.01 * (567.5 - 87.5))
    assert soak.rss_summary([(1.0, 10.0)], warmup=60.0)["growth"] == 0.0   # shorter than the warm-up
    assert soak.rss_summary([(1.0, 10.0)], warmup=60.0)["slope_per_h"] is None


def test_goals_met_names_only_the_figures_present():
    met = soak.goals_met({"soak_rss_growth_mb": 12.0, "soak_queue_full": 3, "register_fps_0p5mm": 800.0})
    assert met == {"soak_rss_growth_mb": True, "soak_queue_full": False, "register_fps_0p5mm": True}
    assert soak.goals_met({"soak_latency_p99_ms": 50.0}) == {"soak_latency_p99_ms": True}


def test_proc_figures_of_this_process():
    status = soak.proc_status(os.getpid())
    assert status["VmRSS"] > 0 and status["Threads"] >= 1
    assert soak.cpu_seconds(os.getpid()) > 0.0
    assert soak.run_queue_wait(os.getpid()) >= 0.0


def test_tag_names_the_voxel_length():
    assert soak._tag(0.0005) == "0p5mm"
    assert soak._tag(0.001) == "1mm"
    assert not math.isnan(soak.Loop().max_speed())
