import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fleet_core.slots import group_aims, slot_radius
from uav_agent.cost_to_go import DoubleIntegratorRows
from uav_agent.costs import ball_distance

pytestmark = pytest.mark.unit


def test_double_integrator_rows_match_a_dense_search(params):
    di = DoubleIntegratorRows(params, kd=1.0 / (21 * 40.0**2))
    state = np.array([10.0, 10.0, 0.7, 0.3, 0.0])
    exits = np.array([[30.0, 10.0], [10.0, 30.0], [-10.0, 10.0]])
    rows = di.row(state, exits)
    assert rows[0] < rows[1] < rows[2]                 # ahead, beside, behind
    lv = np.linspace(-di.a_max, di.a_max, 7)
    vx, vy = 0.7 * math.cos(0.3), 0.7 * math.sin(0.3)
    for j, (cx, cy) in enumerate(exits):
        best = math.inf
        for a in itertools.product(lv, repeat=4):
            a = np.array(a)
            px = 10.0 + vx * di.tdt + di.M @ a[:2] - cx
            py = 10.0 + vy * di.tdt + di.M @ a[2:] - cy
            best = min(best, di.w_d * np.sum(px**2 + py**2) + di.w_u * np.sum(a**2))
        assert rows[j] <= best + 1e-12
        assert rows[j] == pytest.approx(best, rel=0.03)           # the 7-level grid is the coarser


def test_double_integrator_positions_by_hand(params):
    di = DoubleIntegratorRows(params, kd=1.0)
    # an acceleration a held in step 0 only moves the vehicle a/2 after one step, 3a/2 after two
    np.testing.assert_allclose(di.M[:3, 0], [0.0, 0.5, 1.5])
    np.testing.assert_allclose(di.M[:3, 1], [0.0, 0.0, 0.5])


def test_loiter_points_of_a_group():
    assert slot_radius(1, 5.8) == 0.0
    assert slot_radius(2, 5.8) == pytest.approx(2.9)
    assert slot_radius(3, 5.8) == pytest.approx(5.8 / math.sqrt(3))
    # a pair arriving from the east splits north and south of the exit, each to its nearer side
    aims = group_aims(np.array([10.0, 10.0]), np.array([[30.0, 9.0], [30.0, 11.0]]), 5.8)
    np.testing.assert_allclose(aims, [[10.0, 7.1], [10.0, 12.9]], atol=1e-12)
    assert np.hypot(*(aims[0] - aims[1])) == pytest.approx(5.8)


def test_ball_distance():
    assert ball_distance(3.0, 4.0, 1.0) == pytest.approx(4.0, abs=1e-6)
    assert ball_distance(0.3, 0.0, 1.0) == 0.0


def test_shelter_target_alone_exploring_homing_and_fixed():
    from fleet_core.params import MissionParams
    from uav_agent.core import AgentCore
    p = MissionParams(n_vehicles=2, n_exits=1, exit_capacity=2, config="D")
    core = AgentCore(p, vehicle=1)
    ex = np.array([20.0, 20.0])
    target, shared, loiter = core.shelter_target(0, 0, ex, [1], [np.array([30.0, 20.0])])
    assert target.tolist() == [20.0, 20.0] and not shared and not loiter
    # 10 m out with 300 s left: still exploring, aim at the exit
    pos = [np.array([30.0, 19.0]), np.array([30.0, 21.0])]
    target, shared, loiter = core.shelter_target(0, 0, ex, [0, 1], pos)
    assert target.tolist() == [20.0, 20.0] and shared and not loiter
    # 260 s in: 40 s left, less the 20 s settle, is under T_safe (1.1 * 10/0.7 + 15 = 30.7 s)
    target, shared, loiter = core.shelter_target(260, 0, ex, [0, 1], pos)
    assert shared and loiter
    np.testing.assert_allclose(target, [20.0, 20.0 + slot_radius(2, p.slot_spacing_m)], atol=1e-12)
    # fixed from then on, wherever the group flies, while it stays the same group
    again, _, _ = core.shelter_target(270, 0, ex, [0, 1], [np.array([10.0, 30.0]), np.array([12.0, 5.0])])
    assert again.tolist() == target.tolist()
    # unknown partner position: no point yet
    fresh = AgentCore(p, vehicle=1)
    assert fresh.shelter_target(260, 0, ex, [0, 1], [None, pos[1]])[2] is False


def test_an_agent_imports_scipy_optimize_at_start_up_exactly_when_its_mission_calls_it():
    """``scipy.optimize`` costs an agent process about 0.2 s of CPU to import beyond what numba
    loads anyway: C with one vehicle an exit never calls it, D (reallocation rows) and C with
    shared exits (loiter points) do, and they import it when the core is built, not at its first
    call in the loop."""
    code = """
import sys
from fleet_core.params import MissionParams
from uav_agent.core import AgentCore
for values in ({'config': 'C'}, {'config': 'C', 'exit_capacity': 2}, {'config': 'D'}):
    AgentCore(MissionParams(**values), 0)
    print('scipy.optimize' in sys.modules)
    sys.modules.pop('scipy.optimize', None)
"""
    done = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "True", "True"]
