"""The 1D wave solver and B-mode line of thesis §3.3 against closed-form acoustics."""
import math

import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.sim2d.wave import (BModeLine, WaveConfig, classify, echo_times, envelope,
                                          propagate)

CONFIG = WaveConfig()
NODES = 700
SAMPLES = 1500


def echo_of(density, bulk=None, damping=False, wall=None):
    """Echo envelope and time axis of one medium, relative to a homogeneous reference run."""
    rows = np.vstack([density, np.full(NODES, CONFIG.density)])
    bulk_rows = None if bulk is None else np.vstack([bulk, np.full(NODES, CONFIG.bulk_modulus)])
    walls = None if wall is None else np.array([wall, NODES])
    pressure = propagate(rows, CONFIG, SAMPLES, wall=walls, bulk_modulus=bulk_rows, damping=damping)
    return (envelope(pressure[0] - pressure[1], CONFIG), envelope(pressure[1], CONFIG).max(),
            echo_times(CONFIG, SAMPLES))


def peak_time(env, times):
    """Envelope peak with a parabola through the three samples around it."""
    j = int(np.argmax(env))
    a, b, c = env[j - 1:j + 2]
    return times[j] + 0.5 * (a - c) / (a - 2 * b + c) * CONFIG.dt


def layered(node, ratio):
    density = np.full(NODES, CONFIG.density)
    density[node:] *= ratio
    return density


def impedance_ratio(z1, z2):
    return abs((z2 - z1) / (z2 + z1))


def test_speed_and_grid_follow_the_thesis():
    assert CONFIG.speed == pytest.approx(1540.0, rel=1e-4)
    assert math.sqrt(CONFIG.bulk_modulus / (1.1 * CONFIG.density)) == pytest.approx(1468.33, rel=1e-5)
    assert CONFIG.dx == pytest.approx(1540.0 / 20e6, rel=1e-4)


@pytest.mark.parametrize("damping", [False, True])
def test_an_interface_echoes_at_twice_its_depth_over_c(damping):
    node = 260
    depth = (node - 0.5) * CONFIG.dx           # ρ sits on nodes: the step lies between two
    env, _, times = echo_of(layered(node, 1.1), damping=damping)
    assert abs(peak_time(env, times) - 2.0 * depth / CONFIG.speed) <= CONFIG.dt


@pytest.mark.parametrize("ratio", [1.1, 1.5, 2.0])
def test_density_steps_reflect_with_the_impedance_ratio(ratio):
    env, transmitted, _ = echo_of(layered(260, ratio))
    z1 = math.sqrt(CONFIG.density * CONFIG.bulk_modulus)
    z2 = math.sqrt(ratio * CONFIG.density * CONFIG.bulk_modulus)
    assert env.max() / transmitted == pytest.approx(impedance_ratio(z1, z2), rel=0.10)


def test_a_bulk_modulus_step_reflects_too():
    bulk = np.full(NODES, CONFIG.bulk_modulus)
    bulk[260:] *= 0.5
    env, transmitted, _ = echo_of(np.full(NODES, CONFIG.density), bulk=bulk)
    assert env.max() / transmitted == pytest.approx(impedance_ratio(1.0, math.sqrt(0.5)), rel=0.10)


def test_damping_costs_exp_of_minus_beta_t_over_two():
    node = 260
    undamped, transmitted, times = echo_of(layered(node, 1.1))
    damped, transmitted_damped, _ = echo_of(layered(node, 1.1), damping=True)
    beta = CONFIG.damping_factor * CONFIG.speed ** 2
    travel = 2.0 * (node - 1) * CONFIG.dx / CONFIG.speed        # receiver to interface and back
    measured = (damped.max() / transmitted_damped) / (undamped.max() / transmitted)
    assert measured == pytest.approx(math.exp(-0.5 * beta * travel), rel=0.10)


def test_a_rigid_wall_returns_everything_once():
    env, transmitted, times = echo_of(np.full(NODES, CONFIG.density), wall=200)
    first = env.max() / transmitted
    assert first == pytest.approx(1.0, rel=0.05)
    late = times > 2.0 * (2.0 * 200 * CONFIG.dx / CONFIG.speed) - 3e-6
    assert env[late].max() / transmitted < 0.01                 # the transducer face does not re-echo


def line_with(echoes, length=0.04):
    depth = np.arange(0.0, length, CONFIG.dx / 2.0)
    amplitude = np.zeros_like(depth)
    for where, height in echoes:
        amplitude += height * np.exp(-0.5 * ((depth - where) / 4e-4) ** 2)
    return BModeLine(depth, amplitude)


def test_classification_pairs_target_echoes_and_stops_at_the_obstacle():
    line = line_with([(0.010, 0.024), (0.025, 0.024)])
    states, obstacle = classify(line, CONFIG)
    inside = (line.depth >= 0.0101) & (line.depth <= 0.0249)
    assert np.all(states[0][inside] == voxel_state.INCLUSION)
    assert np.all(states[0][line.depth < 0.008] == voxel_state.BACKGROUND)
    assert np.all(states[0][line.depth > 0.027] == voxel_state.BACKGROUND)
    assert obstacle[0] == np.inf
    states, obstacle = classify(line_with([(0.005, 1.0), (0.012, 0.024)]), CONFIG)
    assert obstacle[0] == pytest.approx(0.005, abs=CONFIG.dx)
    assert not np.any(states[0] == voxel_state.INCLUSION)        # what lies behind is not read


def test_media_faster_than_the_grid_are_refused():
    with pytest.raises(ValueError, match="Courant"):
        propagate(layered(260, 0.6), CONFIG, 10)


def test_config_is_validated():
    with pytest.raises(ValueError, match="sampling_rate"):
        WaveConfig(sampling_rate=2e6).validate()
    with pytest.raises(ValueError, match="damping_factor"):
        WaveConfig(damping_factor=-1.0).validate()
