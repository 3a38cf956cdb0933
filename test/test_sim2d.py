"""The 2D studies of thesis Chapter 3: tracer, greedy search, and both worlds end to end.

The straight-beam world runs at the documented 0.1 mm pixels; the ultrasound world's end-to-end
run uses 0.2 mm pixels to stay within the test budget (its default is also 0.1 mm)."""
import math
import re

import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.sim2d import cli
from freehand_us_guide.sim2d.greedy import GreedyConfig, GreedySearch
from freehand_us_guide.sim2d.raytrace import distances, trace
from freehand_us_guide.sim2d.worlds import Grid, StraightBeamScanner, straight_world, ultrasound_world

MIN_ANGLE, MAX_ANGLE = math.radians(30.0), math.radians(150.0)


def blind_spot(world) -> np.ndarray:
    """Pixels that no beam from the top edge with θ in [30°, 150°] reaches, from the continuous
    geometry: per pixel centre, the interval of admissible angles (tip on the top edge, θ limits)
    minus the interval of angles under which the obstacle rectangle lies between tip and pixel.
    An obstacle pixel counts as reached when a point just outside one of its exposed faces is."""
    grid, rect = world.grid, world.obstacle
    x, z = grid.centers()
    (x0, x1), (z0, z1) = rect.x_range, rect.z_range
    half_width = grid.width / 2.0

    def reachable(px, pz):
        lowest = np.maximum(np.arctan2(pz, px + half_width), MIN_ANGLE)    # tip at the right end
        highest = np.minimum(np.arctan2(pz, px - half_width), MAX_ANGLE)   # tip at the left end
        top = np.minimum(z1, pz)                                           # obstacle part above p
        corners_x = np.stack([np.full_like(px, x0), np.full_like(px, x1)] * 2)
        corners_z = np.stack([np.full_like(px, z0)] * 2 + [top] * 2)
        angles = np.arctan2(pz - corners_z, px - corners_x)
        shaded = pz > z0
        free = ~shaded | (lowest < angles.min(axis=0)) | (highest > angles.max(axis=0))
        return (lowest <= highest) & free

    inside = rect.contains(x, z)
    step, nudge = grid.pixel_size, 0.5 * grid.pixel_size + 1e-3 * grid.pixel_size
    faces = ((~rect.contains(x, z - step) & reachable(x, z - nudge))
             | (~rect.contains(x - step, z) & reachable(x - nudge, z))
             | (~rect.contains(x + step, z) & reachable(x + nudge, z)))
    return ~np.where(inside, faces, reachable(x, z))


def overlap(unknown: np.ndarray, blind: np.ndarray) -> tuple[float, float]:
    both = np.count_nonzero(unknown & blind)
    return both / np.count_nonzero(unknown), both / np.count_nonzero(blind)


def test_traces_are_eight_connected_and_hug_the_beam():
    grid = Grid(pixel_size=1e-3)
    x = np.array([0.0005, -0.0105, 0.0125, 0.0005])
    theta = np.radians([90.0, 35.0, 140.0, 60.0])
    flat = trace(grid, x, theta)
    assert flat[0, :grid.cells].tolist() == [r * grid.cells + 20 for r in range(grid.cells)]
    for ray in range(len(x)):
        valid = flat[ray] < grid.size
        assert valid.sum() >= 10 and np.all(valid[:valid.sum()])          # a prefix, then the sentinel
        rows, cols = np.divmod(flat[ray][valid], grid.cells)
        assert np.all(np.maximum(np.abs(np.diff(rows)), np.abs(np.diff(cols))) == 1)
        px = grid.x_min + (cols + 0.5) * grid.pixel_size
        pz = (rows + 0.5) * grid.pixel_size
        normal = np.array([-math.sin(theta[ray]), math.cos(theta[ray])])
        offset = (px - x[ray]) * normal[0] + pz * normal[1]                 # distance from the beam
        assert np.max(np.abs(offset)) <= 0.5 * grid.pixel_size + 1e-12
        s = distances(grid, x[ray:ray + 1], theta[ray:ray + 1], flat[ray:ray + 1])[0][valid]
        assert np.all(np.diff(s) > 0.0)


def test_config_is_validated():
    with pytest.raises(ValueError, match="min_angle"):
        GreedyConfig(min_angle=0.0).validate()
    with pytest.raises(ValueError, match="beam_width"):
        GreedyConfig(beam_width=5e-5).validate()
    assert GreedyConfig().beam_lines == 7 and GreedyConfig(beam_width=1e-4).beam_lines == 1
    with pytest.raises(ValueError, match="pixel_size"):
        Grid(pixel_size=3e-4).validate()


def test_incremental_scores_match_a_full_rescoring():
    world = straight_world(4e-4)
    config = GreedyConfig(position_step=4e-4, initial_step=4e-4, beam_width=1.2e-3)    # 3 rays a beam
    search = GreedySearch(world.grid, config)
    result = search.run(StraightBeamScanner(world))
    assert config.beam_lines == 3
    assert result.stop_reason == "no pose reveals 10 new pixels"
    terms = search.pixel_terms(result.state)
    _, ray_new = search.ray_scores(terms)
    bound = search.beam_sums(ray_new)
    # The beam sums bound the exact counts from above; no beam reveals min_gain pixels any more.
    candidates = np.flatnonzero(bound >= config.min_gain)
    assert all(search.revealed(terms, int(pose)) < config.min_gain for pose in candidates)
    sample = np.random.default_rng(0).choice(len(bound), 200, replace=False)
    assert all(search.revealed(terms, int(pose)) <= bound[pose] for pose in sample)
    assert min(result.gains) >= config.min_gain
    assert np.array_equal(result.state_after(0), np.zeros_like(result.state))


def test_straight_world_ends_on_the_blind_spot():
    world = straight_world()                                                # 0.1 mm pixels
    truth = world.truth()
    blind = blind_spot(world)
    search = GreedySearch(world.grid)
    scanner = StraightBeamScanner(world)
    result = search.run(scanner)
    unknown = result.state == voxel_state.UNKNOWN
    known = ~unknown
    assert np.array_equal(result.state[known], truth[known])               # the beam reports the truth
    assert result.stop_reason == "no pose reveals 10 new pixels"
    assert result.known_fraction < 0.96                                     # the blind spot is > 4 %
    unknown_blind, blind_unknown = overlap(unknown, blind)
    assert blind_unknown >= 0.99                  # nothing the geometry hides was seen
    assert unknown_blind >= 0.99                  # and what stays unknown is what it hides
    # Pursued to the last pixel, nothing the beams can reach stays unknown.
    result = search.run(scanner, resume=result, min_gain=1)
    unknown_blind, blind_unknown = overlap(result.state == voxel_state.UNKNOWN, blind)
    assert unknown_blind >= 0.999 and blind_unknown >= 0.99


def test_ultrasound_world_finds_the_target_and_prints_the_map(tmp_path, capsys):
    assert cli.main(["--world", "ultrasound", "--out", str(tmp_path), "--pixel-size", "2e-4"]) == 0
    printed = capsys.readouterr().out
    state = np.load(tmp_path / "map.npy")
    fraction = float(re.search(r"known fraction ([0-9.]+)", printed).group(1))
    unknown = int(re.search(r"(\d+) pixels left unknown", printed).group(1))
    steps = int(re.search(r"(\d+) steps", printed).group(1))
    assert fraction == pytest.approx(np.mean(state != voxel_state.UNKNOWN), abs=5e-5)
    assert unknown == np.count_nonzero(state == voxel_state.UNKNOWN)
    assert steps > 0
    truth = ultrasound_world(2e-4).truth()
    target, found = truth == voxel_state.INCLUSION, state == voxel_state.INCLUSION
    assert np.count_nonzero(target & found) / np.count_nonzero(target) >= 0.95
    assert np.count_nonzero(target & found) / np.count_nonzero(found) >= 0.85
    assert np.any(state == voxel_state.OBSTACLE)
    for name in ("a_initial", "b_initial_scan", "e_final", "f_world", "g_envelope", "panels"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
