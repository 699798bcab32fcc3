import math

import numpy as np
import pytest

from fleet_core.dynamics import clip_inputs, rollout, step

pytestmark = pytest.mark.unit


def test_straight_line_constant_speed(params):
    s = step(np.array([1.0, 2.0, 0.5, 0.0, 0.0]), np.zeros(2), params)
    np.testing.assert_allclose(s, [1.5, 2.0, 0.5, 0.0, 0.0], atol=1e-12)


def test_constant_turn_is_an_exact_arc(params):
    v, om, psi = 0.7, 0.4, 0.3
    s = step(np.array([0.0, 0.0, v, psi, om]), np.zeros(2), params)
    r = v / om
    x = r * (math.sin(psi + om) - math.sin(psi))
    y = -r * (math.cos(psi + om) - math.cos(psi))
    np.testing.assert_allclose(s, [x, y, v, psi + om, om], atol=1e-12)


def test_acceleration_from_rest_heading_north(params):
    # v(t) = 0.3 + 0.1 t along +y: displacement 0.3 + 0.05 = 0.35 m
    s = step(np.array([0.0, 0.0, 0.3, math.pi / 2, 0.0]), np.array([0.1, 0.0]), params)
    np.testing.assert_allclose(s, [0.0, 0.35, 0.4, math.pi / 2, 0.0], atol=1e-12)


def test_speed_saturates_inside_the_step(params):
    # v = 0.95 + 0.1 t reaches v_max = 1.0 at t = 0.5 s, then stays: 0.4875 + 0.5 = 0.9875 m
    s = step(np.array([0.0, 0.0, 0.95, 0.0, 0.0]), np.array([0.1, 0.0]), params)
    assert s[2] == pytest.approx(1.0)
    assert s[0] == pytest.approx(0.95 * 0.5 + 0.5 * 0.1 * 0.25 + 1.0 * 0.5, abs=1e-12)


def test_turn_rate_saturates_and_inputs_are_clipped(params):
    s = step(np.array([0.0, 0.0, 0.5, 0.0, 0.45]), np.array([5.0, 5.0]), params)
    assert s[4] == pytest.approx(0.5)              # omega_max
    assert s[2] == pytest.approx(0.6)              # u_v clipped to 0.1
    np.testing.assert_allclose(clip_inputs(np.array([[1.0, -1.0]]), params), [[0.1, -0.1]])
    # psi: 0.45 t + 0.05 t^2 up to t = 0.5 (0.2375), then 0.5 rad/s
    assert s[3] == pytest.approx(0.2375 + 0.25, abs=1e-12)


def test_batched_step_matches_single(params):
    states = np.array([[0, 0, 0.5, 0.1, 0.0], [10, 5, 0.9, -2.0, 0.3]])
    u = np.array([[0.05, -0.1], [0.1, 0.1]])
    batched = step(states, u, params)
    for k in range(2):
        np.testing.assert_allclose(batched[k], step(states[k], u[k], params), atol=1e-14)


def test_rollout_matches_simulator_for_feasible_inputs(params):
    state = np.array([20.0, 30.0, 0.6, 1.0, -0.1])
    u = np.array([[0.08, 0.1], [-0.05, 0.1]])
    px, py, v, psi, om = rollout(state, u[None], params.hp_steps, params.dt_s)
    s = state.copy()
    for k in range(params.hp_steps):
        s = step(s, u[k] if k < 2 else np.zeros(2), params)
        assert px[0, k] == pytest.approx(s[0], abs=1e-6)
        assert py[0, k] == pytest.approx(s[1], abs=1e-6)
        assert v[0, k] == pytest.approx(s[2], abs=1e-12)
        assert om[0, k] == pytest.approx(s[4], abs=1e-12)


def test_symbolic_rollout_is_the_numeric_one(params):
    """The CasADi rollout (the local solve's model, uav_agent.mpc) against the numpy one it
    mirrors operation by operation, the zero-input tail by angle addition included: equal to
    round-off over the whole horizon, for turning, straight and decelerating inputs."""
    import casadi as ca
    hp, hc = params.hp_steps, 2
    z, st = ca.SX.sym("z", 2 * hc), ca.SX.sym("s", 5)
    sym = rollout([st[j] for j in range(5)], [(z[2 * k], z[2 * k + 1]) for k in range(hc)], hp,
                  params.dt_s, ca.cos, ca.sin)
    f = ca.Function("roll", [z, st], [ca.horzcat(*c) for c in sym])
    for state, u in ((np.array([20.0, 30.0, 0.6, 1.0, -0.1]), np.array([[0.08, 0.1], [-0.05, 0.1]])),
                     (np.array([5.0, 7.0, 0.9, -2.5, 0.0]), np.zeros((2, 2))),
                     (np.array([40.0, 12.0, 1.0, 3.0, 0.45]), np.array([[-0.1, 0.05], [-0.1, -0.2]]))):
        want = rollout(state, u[None], hp, params.dt_s)
        got = f(u.ravel(), state)
        assert len(sym[0]) == hp
        for w, g in zip(want, got):
            np.testing.assert_allclose(np.asarray(g).ravel(), w[0], rtol=0, atol=1e-12)
