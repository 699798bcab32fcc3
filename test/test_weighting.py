import pytest

from uav_agent.weighting import algorithm1, balance, time_bounds


def test_time_bounds(params):
    t_danger, t_safe = time_bounds(35.0, params)
    assert t_danger == pytest.approx(50.0)
    assert t_safe == pytest.approx(1.1 * 50 + 15)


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
    assert balance("A", 35.0, 300.0, params) == balance("A", 0.0, 1.0, params)
    assert balance("A", 35.0, 300.0, params).c_expl == 0.0
    b = balance("B", 35.0, 300.0, params)
    assert (b.c_expl, b.c_mt, b.c_mf) == (1.0, 1.0, 1.0)
    assert balance("C", 35.0, 300.0, params) == algorithm1(35.0, 300.0, params)
    with pytest.raises(ValueError):
        balance("C", float("nan"), 1.0, params)
