import pytest

from fleet_core.params import MissionParams, parse_overrides, spec

pytestmark = pytest.mark.unit


def test_defaults_are_table_2(params):
    p = params
    assert (p.v_min, p.v_opt, p.v_max) == (0.3, 0.7, 1.0)
    assert (p.dv_max, p.domega_max, p.omega_max) == (0.1, 0.1, 0.5)
    assert (p.d_danger, p.d_safe, p.w_coll) == (4.0, 8.0, 5.0)
    assert (p.w_mf, p.w_mt, p.w_expl, p.w_u, p.w_mv, p.w_momega, p.w_d) == (1, 2, 2, 0.5, 0.3, 0.2, 2)
    assert (p.f_safe, p.c_min, p.t_margin_s, p.r_max, p.d_grid) == (1.1, 0.2, 15.0, 5.0, 2.5)
    assert (p.hc_steps, p.hp_steps, p.dt_s) == (2, 21, 1.0)
    assert (p.field_size_m, p.duration_s, p.n_vehicles) == (78.0, 300.0, 4)
    assert p.n_ticks == 300 and p.exits_count == 4


@pytest.mark.parametrize("kw, words", [
    (dict(n_vehicles=0), "n_vehicles=0: allowed range is [1, 256]"),
    (dict(duration_s=-5.0), "duration_s=-5.0"),
    (dict(config="Z"), "allowed values are A, B, C"),
    (dict(v_min=0.8), "need v_min < v_opt <= v_max"),
    (dict(d_danger=9.0), "need d_danger < d_safe"),
    (dict(n_exits=2), "cannot shelter 4 vehicles"),
    (dict(dt_s=float("nan")), "must be finite"),
])
def test_bad_values_name_the_value(kw, words):
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        MissionParams(**kw)


def test_parse_overrides_types_and_errors():
    assert parse_overrides(["v_opt=0.8", "n_vehicles=6", "config=B", "mpc_refine=false"]) == \
        {"v_opt": 0.8, "n_vehicles": 6, "config": "B", "mpc_refine": False}
    with pytest.raises(ValueError, match="unknown parameter 'speed'"):
        parse_overrides(["speed=3"])
    # a near miss names the parameter meant, in a line of its own length, not the 70-odd names
    with pytest.raises(ValueError) as e:
        parse_overrides(["wcoll=1"])
    assert str(e.value) == "unknown parameter 'wcoll' (did you mean 'w_coll'?)"
    with pytest.raises(ValueError, match=r"no known name is close; run_fleet.py --list-params prints all \d+\)$"):
        parse_overrides(["zzzq=1"])
    with pytest.raises(ValueError, match="expected a number"):
        parse_overrides(["v_opt=fast"])
    with pytest.raises(ValueError, match="expected name=value"):
        parse_overrides(["v_opt"])
    with pytest.raises(ValueError, match="allowed range"):
        parse_overrides(["hp_steps=1000"])


def test_int_accepted_for_float():
    assert spec("duration_s").check(100) == 100.0


def test_capacities_per_exit_and_rounds():
    p = MissionParams(n_vehicles=6, n_exits=3, exit_capacity=2, config="D")
    assert p.capacities == [2, 2, 2] and p.total_capacity == 6
    assert MissionParams(n_vehicles=5, n_exits=3, exit_capacities="3,1,1").capacities == [3, 1, 1]
    with pytest.raises(ValueError, match="total 5\\) cannot shelter 6 vehicles"):
        MissionParams(n_vehicles=6, n_exits=3, exit_capacities="2,1,2")
    with pytest.raises(ValueError, match="expected 3 whole numbers"):
        MissionParams(n_vehicles=2, n_exits=3, exit_capacities="1,1")
    with pytest.raises(ValueError, match="whole numbers separated by commas"):
        MissionParams(n_vehicles=2, n_exits=3, exit_capacities="a,b,c")
    # rounds: tick 0 always; in D every period, never at the final tick
    assert [t for t in range(300) if p.is_round(t)] == list(range(0, 300, 10))
    assert p.round_of(0) == 0 and p.round_of(19) == 10 and p.round_of(300) == 290
    c = MissionParams(config="C")
    assert c.round_ticks == 0 and [t for t in range(300) if c.is_round(t)] == [0] and c.round_of(250) == 0
    assert MissionParams(config="D", scenario="crossing").round_ticks == 0     # fixed exits


@pytest.mark.unit
def test_the_paper_preset_reads_every_silent_place_literally(cli):
    import math

    import numpy as np

    from fleet_core.params import PRESETS, MissionParams, preset
    from fleet_launch import run_fleet
    from fleet_sim.scenario import make_scenario
    from uav_agent.costs import Weights, reference_speed
    ours, paper = MissionParams(), MissionParams(**preset("paper"))
    w0, w1 = Weights.from_params(ours), Weights.from_params(paper)
    assert w1.coll == pytest.approx(w0.coll / 3)                                  # Hp (n_v - 1) terms
    assert w1.mf == pytest.approx(paper.w_mf / math.hypot(78.0, 78.0))            # the field diagonal
    assert w0.mf == pytest.approx(ours.w_mf / (ours.v_max * ours.hp_steps * ours.dt_s))
    assert reference_speed(10.0, 100.0, paper) == paper.v_opt and reference_speed(10.0, 100.0, ours) == 0.3
    assert paper.exit_ball_radius_m == 4.2 and PRESETS["paper"]["scenario_draw"] == "uniform"
    closest = []
    for seed in range(1, 41):
        sc = make_scenario(MissionParams(**preset("paper"), seed=seed))
        d = np.hypot(*(sc.states[:, None, :2] - sc.states[None, :, :2]).transpose(2, 0, 1))
        closest.append(d[np.triu_indices(4, 1)].min())
        assert (sc.exits >= 0).all() and (sc.exits <= 78.0).all()
    assert min(closest) >= paper.d_danger and min(closest) < paper.d_safe        # only d_danger apart
    with pytest.raises(ValueError, match="--preset 'nope': known presets: paper"):
        preset("nope")
    code, _, err = cli(run_fleet.main, ["--preset", "nope"])
    assert code == 2 and err.strip() == "run_fleet.py: error: --preset 'nope': known presets: paper"
