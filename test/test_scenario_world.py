import numpy as np
import pytest

from fleet_core.metrics import exit_distances, min_separation, pair_distances
from fleet_core.params import MissionParams
from fleet_sim.scenario import make_scenario, min_exit_separation
from fleet_sim.world import FleetWorld

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("seed", range(20))
def test_random_scenarios_respect_the_protocol(seed):
    p = MissionParams(seed=seed)
    sc = make_scenario(p)
    assert sc.states.shape == (4, 5) and sc.exits.shape == (4, 2)
    assert np.all((sc.states[:, :2] >= p.r_max) & (sc.states[:, :2] <= p.field_size_m - p.r_max))
    assert pair_distances(sc.states[:, :2]).min() >= p.d_safe
    assert pair_distances(sc.exits).min() >= min_exit_separation(p)
    np.testing.assert_array_equal(make_scenario(p).states, sc.states)


def test_seeds_differ_and_impossible_fields_are_refused():
    a, b = make_scenario(MissionParams(seed=1)), make_scenario(MissionParams(seed=2))
    assert not np.allclose(a.states, b.states)
    with pytest.raises(ValueError, match="cannot place"):
        make_scenario(MissionParams(n_vehicles=40, field_size_m=20.0))


def test_crossing_scenario_swaps_sides():
    sc = make_scenario(MissionParams(scenario="crossing"))
    np.testing.assert_allclose(sc.exits, 78.0 - sc.states[:, :2])      # antipodes through the centre
    heading = np.column_stack([np.cos(sc.states[:, 3]), np.sin(sc.states[:, 3])])
    to_exit = sc.exits - sc.states[:, :2]
    np.testing.assert_allclose(np.sum(heading * to_exit, axis=1), np.linalg.norm(to_exit, axis=1))


def test_metrics():
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [10.0, 0.0]])
    assert min_separation(pos) == pytest.approx(5.0)
    d = exit_distances(pos, np.array([[0.0, 1.0], [10.0, 0.0]]), np.array([0, 1, -1]))
    assert d[0] == pytest.approx(1.0) and d[1] == pytest.approx(np.hypot(7, 4)) and np.isnan(d[2])


def test_world_records_every_tick_and_handles_a_lost_vehicle():
    p = MissionParams(duration_s=3.0, n_vehicles=2)
    w = FleetWorld(p, make_scenario(p))
    w.exit_of[:] = [1, 0]
    w.advance({0: np.array([0.1, 0.0]), 1: np.zeros(2)})
    w.mark_lost(1)
    w.advance({0: np.zeros(2)})
    w.advance({0: np.zeros(2)})
    assert w.finished
    ticks = [r[0] for r in w.rows]
    assert ticks == [0, 0, 1, 1, 2, 3]            # vehicle 1 recorded through tick 1 only
    assert w.rows[0][8] == 0.1 and w.rows[-1][8] == 0.0
    m = w.metrics()
    assert m["lost_vehicles"] == [{"vehicle": 1, "tick": 1}]
    assert m["d_exit_m"][1] is None and m["survivors"] == [0]
