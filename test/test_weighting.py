import math

import pytest

from fleet_core.homing import time_bounds
from uav_agent.weighting import algorithm1, balance

pytestmark = pytest.mark.unit


def test_time_bounds(params):
    t_danger, t_safe = params.time_bounds(35.0)
    assert t_danger == pytest.approx(50.0)
    assert t_safe == pytest.approx(1.1 * 50 + 15)
    # the allocator's form: arrays of distances, the same numbers
    import numpy as np
    td, ts = time_bounds(np.array([35.0, 7.0]), 0.7, 1.1, 15.0)
    np.testing.assert_allclose(td, [50.0, 10.0])
    np.testing.assert_allclose(ts, [70.0, 26.0])


@pytest.mark.parametrize("remaining, c_expl, c_m", [
    (300.0, 1.0, 0.2),                                  # T > T_safe = 70
    (70.0, 0.0 + 20 / 20, (0.2 * 20 + 0) / 20),         # T = T_safe: still the ramp's end value
    (60.0, 10 / 20, (0.2 * 10 + 10) / 20),              # half way through the ramp
    (50.0, 0.0, 1.0),                                   # T = T_danger
    (10.0, 0.0, 1.0),
])
def test_algorithm1_reading_notes_item5(params, remaining, c_expl, c_m):
    b = algorithm1(35.0, remaining, params)
    assert b.c_expl == pytest.approx(c_expl)
    assert b.c_mf == pytest.approx(c_m)
    assert b.c_mt == b.c_mf


def test_algorithm1_is_continuous_at_both_ends(params):
    for t in (50.0, 70.0):
        lo, hi = algorithm1(35.0, t - 1e-9, params), algorithm1(35.0, t + 1e-9, params)
        assert lo.c_expl == pytest.approx(hi.c_expl, abs=1e-6)
        assert lo.c_mf == pytest.approx(hi.c_mf, abs=1e-6)


def test_configurations(params):
    a, b_, c = (params.replace(config=x) for x in "ABC")
    assert [q.weighting for q in (a, b_, c, params.replace(config="E"))] == ["none", "constant", "algorithm1",
                                                                              "algorithm1"]
    assert balance(35.0, 300.0, a) == balance(0.0, 1.0, a)
    assert balance(35.0, 300.0, a).c_expl == 0.0
    b = balance(35.0, 300.0, b_)
    assert (b.c_expl, b.c_mt, b.c_mf) == (1.0, 1.0, 1.0)
    assert balance(35.0, 300.0, c) == algorithm1(35.0, 300.0, c)
    with pytest.raises(ValueError):
        balance(float("nan"), 1.0, c)


def test_turn_time_is_bang_bang_on_the_turn_rate(params):
    from uav_agent.weighting import turn_time
    # omega ramps at 0.1 rad/s^2: 1 rad needs 2 sqrt(1 / 0.1) s, below omega_max's 0.5 rad/s
    assert turn_time(1.0, params) == pytest.approx(2.0 * 10.0 ** 0.5)
    assert turn_time(-1.0, params) == turn_time(1.0, params)
    # a half turn reaches omega_max: pi / 0.5 + 0.5 / 0.1 s
    assert turn_time(math.pi, params) == pytest.approx(2 * math.pi + 5.0)
    assert turn_time(0.0, params) == 0.0


def test_e_counts_the_turn_towards_the_exit_and_the_paper_does_not():
    from fleet_core.params import MissionParams
    from uav_agent.weighting import homing_distance, turn_time
    e = MissionParams(config="E")
    # facing away: the whole half turn at v_opt, 0.7 x 11.28 m
    assert homing_distance(20.0, math.pi, e) == pytest.approx(20.0 + 0.7 * (2 * math.pi + 5.0))
    # a quarter turn: its time less the progress at the mean error, 1 - cos(pi / 4)
    q = math.pi / 2
    assert homing_distance(20.0, q, e) == pytest.approx(20.0 + 0.7 * turn_time(q, e) * (1 - math.cos(q / 2)))
    assert homing_distance(20.0, 0.0, e) == 20.0
    for config in "ABCDL":
        assert homing_distance(20.0, math.pi, MissionParams(config=config)) == 20.0
    # so an E vehicle facing away from an exit 20 m off starts homing earlier: C_expl < 1 at T = 50 s
    assert algorithm1(homing_distance(20.0, math.pi, e), 50.0, e).c_expl < 1.0
    assert algorithm1(20.0, 50.0, e).c_expl == 1.0
