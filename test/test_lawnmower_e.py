"""Configuration L (the lawnmower peer) and configuration E's speed reference."""
import math

import numpy as np
import pytest

from fleet_core.dynamics import step
from fleet_core.grid import ExplorationGrid
from fleet_core.params import MissionParams
from fleet_sim.scenario import make_scenario
from uav_agent.costs import speed_reference
from uav_agent.lawnmower import PurePursuit, assign_patterns, boustrophedon, strip_lanes


@pytest.mark.unit
def test_lanes_spread_evenly_across_each_strip(params):
    # 78 m / 4 strips = 19.5 m, round(19.5 / 5) = 4 lanes 4.875 m apart, the first half a spacing in
    lanes = strip_lanes(1, 4, params)
    np.testing.assert_allclose(lanes, 19.5 + np.array([0.5, 1.5, 2.5, 3.5]) * 4.875)
    assert strip_lanes(0, 1, params).size == round(78 / 5)


@pytest.mark.unit
def test_boustrophedon_alternates_and_stays_half_a_footprint_inside(params):
    wp = boustrophedon(np.array([10.0, 15.0, 20.0]), True, params)
    lo, hi = 2.5, 78.0 - 2.5
    assert wp.tolist() == [[10, lo], [10, hi], [15, hi], [15, lo], [20, lo], [20, hi]]
    assert boustrophedon(np.array([10.0]), False, params).tolist() == [[10, hi], [10, lo]]


@pytest.mark.unit
def test_strips_go_to_the_nearest_vehicles():
    p = MissionParams(n_vehicles=2)
    # vehicle 0 starts at the east edge, vehicle 1 at the west one: strip 1 (x > 39) is vehicle 0's
    pats = assign_patterns(np.array([[77.0, 40.0], [1.0, 40.0]]), p)
    assert pats[0][:, 0].min() > 39.0 and pats[1][:, 0].max() < 39.0
    # each enters at its strip's corner nearest its start: the outer lanes, here at the south end
    pats = assign_patterns(np.array([[77.0, 1.0], [1.0, 1.0]]), p)
    assert pats[0][0].tolist() == [pytest.approx(39.0 + 39.0 * 7.5 / 8), 2.5]
    assert pats[1][0].tolist() == [pytest.approx(39.0 * 0.5 / 8), 2.5]


@pytest.mark.unit
def test_the_pattern_flies_within_the_limits_and_covers_the_field():
    p = MissionParams(config="L", seed=1)
    x = np.array(make_scenario(p).states, float)
    pilots = [PurePursuit(w, p) for w in assign_patterns(x, p)]
    grid = ExplorationGrid(p.field_size_m, p.d_grid, p.r_max)
    grid.observe(x[:, :2])
    for _ in range(300):
        for i, pilot in enumerate(pilots):
            u = pilot.command(x[i])
            assert abs(u[0]) <= p.dv_max + 1e-12 and abs(u[1]) <= p.domega_max + 1e-12
            x[i] = step(x[i], u, p)
            assert p.v_min - 1e-9 <= x[i, 2] <= p.v_max + 1e-9 and abs(x[i, 4]) <= p.omega_max + 1e-9
        grid.observe(x[:, :2])
    # four strips, five-metre lanes, no exit leg: 71.9 % measured; the paper's best is 59.1 %
    assert grid.coverage_pct() > 68.0
    assert all(pl.seg >= 4 for pl in pilots)           # every vehicle is well into its pattern


@pytest.mark.unit
def test_the_prediction_is_what_the_pilot_then_flies():
    p = MissionParams(config="L")
    pilot = PurePursuit(boustrophedon(np.array([10.0, 15.0]), True, p), p)
    x = np.array([30.0, 30.0, 0.7, math.pi, 0.0])
    u0, states = pilot.predict(x)
    assert states.shape == (p.hp_steps + 1, 5) and np.array_equal(states[0], x)
    flown = [x]
    for _ in range(p.hp_steps):
        flown.append(step(flown[-1], pilot.command(flown[-1]), p))
    np.testing.assert_allclose(np.array(flown), states, atol=1e-12)


@pytest.mark.unit
def test_configuration_e_cruises_while_exploring_and_slows_for_home():
    p = MissionParams(config="E", e_cruise_speed=1.0)
    assert speed_reference(1.0, p) == pytest.approx(1.0)
    assert speed_reference(0.25, p) == pytest.approx(0.7 + 0.3 * 0.25)
    assert speed_reference(0.0, p) == pytest.approx(0.7)
    for config in "ABCDL":
        assert speed_reference(1.0, MissionParams(config=config)) == 0.7
    assert p.reallocates and MissionParams(config="D").reallocates and not MissionParams(config="L").reallocates


@pytest.mark.ros
def test_a_lawnmower_mission_flies_its_strips_then_goes_home(ros_domain):
    from fleet_launch.inprocess import run_inprocess
    seen = {}

    def grab(sim, alloc, agents):
        seen["pattern_ticks"] = [a.core.pattern_ticks for a in agents]
        seen["homing"] = [a.core.homing for a in agents]

    p = MissionParams(config="L", duration_s=120.0, seed=2)
    s = run_inprocess(p, domain_id=ros_domain, inspect=grab)
    assert s["ticks"] == 120 and not s["interrupted"]
    # every vehicle flew its strip for a while, then went home with the MPC
    assert all(0 < k < 120 for k in seen["pattern_ticks"]) and all(seen["homing"])
    assert max(s["d_exit_m"]) < 1.5


@pytest.mark.unit
def test_e_homes_at_the_speed_that_arrives_at_the_end():
    from uav_agent.costs import Problem, home_speed
    from uav_agent.weighting import Balance
    p = MissionParams(config="E")
    # blended from the cruise speed to the given homing speed instead of v_opt
    assert speed_reference(0.0, p, 0.4) == pytest.approx(0.4)
    assert speed_reference(0.5, p, 0.4) == pytest.approx(0.4 + 0.6 * 0.5)
    state = np.array([10.0, 10.0, 0.7, 0.0, 0.0])
    prob = Problem(state, np.array([22.0, 10.0]), np.zeros((0, 21, 2)), np.zeros((32, 32)), 30.0,
                   Balance(0.0, 1.0, 1.0))
    assert home_speed(prob, p) == pytest.approx(12.0 / 30.0)            # d / T
    near = Problem(state, np.array([10.5, 10.0]), np.zeros((0, 21, 2)), np.zeros((32, 32)), 30.0,
                   Balance(0.0, 1.0, 1.0))
    assert home_speed(near, p) == pytest.approx(p.v_min)               # at the exit: loiter slowly
    assert home_speed(prob, MissionParams(config="E", e_timed_homing=False)) is None
    assert home_speed(prob, MissionParams(config="D")) is None
