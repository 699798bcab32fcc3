"""Vehicle model of the paper, eq. 1-4: a planar unicycle with acceleration inputs.

State ``X = (x, y, v, psi, omega)`` (m, m, m/s, rad, rad/s), ENU ``map`` frame, psi measured
from +x counter-clockwise.  Input ``U = (u_v, u_omega)`` (m/s^2, rad/s^2).  Note the paper
writes U as (u_omega, u_v); here the speed input always comes first.

Arrays are batched: states ``(..., 5)``, inputs ``(..., 2)``.
"""
from __future__ import annotations

import math

import numpy as np

from .params import MissionParams

X, Y, V, PSI, OMEGA = range(5)
U_V, U_OMEGA = range(2)

# Gauss-Legendre nodes on [0, 1]; 8 nodes integrate v cos(psi) over one step (psi quadratic,
# |delta psi| < 1 rad) to round-off, which is what "exact" means for the simulator.
_GL8_X, _GL8_W = np.polynomial.legendre.leggauss(8)
_GL8_X = 0.5 * (_GL8_X + 1.0)
_GL8_W = 0.5 * _GL8_W


def clip_inputs(u: np.ndarray, p: MissionParams) -> np.ndarray:
    """Saturate inputs to the boxes of eq. 3."""
    lim = np.array([p.dv_max, p.domega_max])
    return np.clip(u, -lim, lim)


def _time_to_bound(rate0: np.ndarray, accel: np.ndarray, lo: float, hi: float, dt: float) -> np.ndarray:
    """Time within [0, dt] after which ``rate0 + accel t`` leaves [lo, hi] (dt if never).

    Divides only where the acceleration is non-zero (no 0/0 to silence and mend afterwards: the
    simulator steps every tick, and those guards cost more than the step's arithmetic), in
    place (``where=``: the same quotients as dividing the selected elements)."""
    rate0, accel = np.asarray(rate0, dtype=float), np.asarray(accel, dtype=float)
    t = np.full(np.broadcast_shapes(rate0.shape, accel.shape), dt)
    np.divide(hi - rate0, accel, out=t, where=accel > 0)
    np.divide(lo - rate0, accel, out=t, where=accel < 0)
    return np.clip(t, 0.0, dt)


def _advance(x, y, v, psi, omega, av, aw, h):
    """Advance through a segment of length h with constant accelerations (no saturation)."""
    tau = h[..., None] * _GL8_X
    vt = v[..., None] + av[..., None] * tau
    pt = psi[..., None] + omega[..., None] * tau + 0.5 * aw[..., None] * tau**2
    # np.add.reduce is what np.sum calls, without its wrappers
    x = x + h * np.add.reduce(_GL8_W * vt * np.cos(pt), axis=-1)
    y = y + h * np.add.reduce(_GL8_W * vt * np.sin(pt), axis=-1)
    return (x, y, v + av * h, psi + omega * h + 0.5 * aw * h * h, omega + aw * h)


def step(state: np.ndarray, u: np.ndarray, p: MissionParams, dt: float | None = None) -> np.ndarray:
    """Integrate eq. 2 over one step with the inputs held, under the bounds of eq. 3.

    Inputs are saturated first.  When v or omega reaches its bound inside the step, the
    corresponding acceleration is set to 0 from that instant on (the state is kept in
    bounds, eq. 3), so the step is split into at most three segments of constant
    acceleration; each is integrated with 8-point Gauss-Legendre quadrature, exact to
    round-off for these smooth integrands.  A state already outside its bounds (for
    example a start drawn by hand) is first projected into them.
    """
    dt = p.dt_s if dt is None else dt
    s = np.array(state, dtype=float)
    uu = clip_inputs(np.asarray(u, dtype=float), p)
    x, y, v, psi, om = (s[..., i] for i in range(5))
    v = np.clip(v, p.v_min, p.v_max)
    om = np.clip(om, -p.omega_max, p.omega_max)
    av, aw = uu[..., U_V], uu[..., U_OMEGA]
    tv = _time_to_bound(v, av, p.v_min, p.v_max, dt)
    tw = _time_to_bound(om, aw, -p.omega_max, p.omega_max, dt)
    t1, t2 = np.minimum(tv, tw), np.maximum(tv, tw)
    for start, end in ((0.0, t1), (t1, t2), (t2, dt)):
        if np.all(end == start):
            # an empty segment for every vehicle (no rate reaches its bound: the usual step)
            # adds only signed zeros, which change no state
            continue
        h = np.asarray(end - start, dtype=float) * np.ones_like(x)
        mid = start + 0.5 * (end - start)
        a_v = np.where(mid < tv, av, 0.0)
        a_w = np.where(mid < tw, aw, 0.0)
        x, y, v, psi, om = _advance(x, y, v, psi, om, a_v, a_w, h)
    v = np.clip(v, p.v_min, p.v_max)
    om = np.clip(om, -p.omega_max, p.omega_max)
    return np.stack([x, y, v, wrap_angle(psi), om], axis=-1)


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` (rad) about +z: the heading psi as ROS
    orientations carry it (REP-103, ENU: 0 = east, counter-clockwise)."""
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


# Three Gauss-Legendre nodes per step are enough for the MPC's prediction (error ~1e-7 m per
# step at the Table 2 limits) and keep the symbolic graph small.
GL3_X, GL3_W = np.polynomial.legendre.leggauss(3)
GL3_X = 0.5 * (GL3_X + 1.0)
GL3_W = 0.5 * GL3_W


def rollout(state: np.ndarray, u_seq, hp: int, dt: float, cos=np.cos, sin=np.sin):
    """Predict positions, speeds, headings and turn rates over ``hp`` steps (the MPC model).

    ``state`` is one state (5,), ``u_seq`` has shape (..., hc, 2); inputs after ``hc`` steps
    are 0 (paper §2.3).  No saturation: the MPC keeps v and omega in bounds through linear
    constraints on the inputs, so the prediction matches :func:`step` whenever the inputs
    are feasible.  Each step integrates v cos(psi), v sin(psi) with 3-point Gauss-Legendre
    quadrature.  With ``cos``/``sin`` from CasADi and ``u_seq`` a list of hc (u_v, u_omega)
    pairs it builds the same prediction symbolically, step by step in the same operations.

    Returns ``px, py, v, psi, omega``, each (..., hp) for steps 1 .. hp (lists of hp symbols
    in the symbolic case).
    """
    symbolic = isinstance(u_seq, list)
    hc = len(u_seq) if symbolic else u_seq.shape[-2]
    x, y, v, psi, om = state[0], state[1], state[2], state[3], state[4]
    out = ([], [], [], [], [])

    def advance(x, y, v, psi, om, av, aw):
        dx = dy = 0.0
        for node, w in zip(GL3_X, GL3_W):
            tau = node * dt
            vt = v + av * tau
            pt = psi + om * tau + 0.5 * aw * tau * tau
            dx = dx + w * vt * cos(pt)
            dy = dy + w * vt * sin(pt)
        return x + dt * dx, y + dt * dy, v + av * dt, psi + om * dt + 0.5 * aw * dt * dt, om + aw * dt

    n_loop = min(hc, hp)
    for k in range(n_loop):
        av, aw = (u_seq[k][0], u_seq[k][1]) if symbolic else (u_seq[..., k, 0], u_seq[..., k, 1])
        x, y, v, psi, om = advance(x, y, v, psi, om, av, aw)
        for seq, val in zip(out, (x, y, v, psi, om)):
            seq.append(val)
    rest = hp - n_loop
    # zero input from here on: v and omega hold and psi grows linearly, so by the angle-addition
    # formula sum_j w_j cos(psi_k + w tau_j) = cos(psi_k) a - sin(psi_k) b with a and b the same
    # at every step: 2 trig calls per step instead of 6 (the same sums, to round-off)
    if symbolic:
        if rest > 0:
            a, b = _tail_sums(om, dt, cos, sin)
            sx = sy = 0.0
            for k in range(rest):
                psi_k = psi + om * (k * dt)                     # heading at the step's start
                cp, sp = cos(psi_k), sin(psi_k)
                sx = sx + dt * v * (cp * a - sp * b)
                sy = sy + dt * v * (sp * a + cp * b)
                for seq, val in zip(out, (x + sx, y + sy, v, psi_k + om * dt, om)):
                    seq.append(val)
        return out
    shape = np.broadcast_shapes(np.shape(u_seq)[:-2], ())
    cols = [np.stack([np.broadcast_to(a, shape) for a in seq], axis=-1) if seq else np.zeros(shape + (0,))
            for seq in out]
    if rest > 0:
        # the same tail vectorised over the remaining steps instead of a Python loop
        x0, y0, v0, p0, w0 = (np.broadcast_to(a, shape)[..., None] for a in (x, y, v, psi, om))
        k = np.arange(rest)
        psi_k = p0 + w0 * (k * dt)                                # heading at each step's start
        a, b = _tail_sums(w0, dt, np.cos, np.sin)
        cp, sp = np.cos(psi_k), np.sin(psi_k)
        dx = cp * a - sp * b
        dy = sp * a + cp * b
        xs = x0 + np.cumsum(dt * v0 * dx, axis=-1)
        ys = y0 + np.cumsum(dt * v0 * dy, axis=-1)
        tail = (xs, ys, np.broadcast_to(v0, xs.shape), psi_k + w0 * dt, np.broadcast_to(w0, xs.shape))
        cols = [np.concatenate([c, t], axis=-1) for c, t in zip(cols, tail)]
    return tuple(cols)


def _tail_sums(om, dt: float, cos, sin):
    """The two sums the zero-input tail of :func:`rollout` turns each step's heading by:
    sum_j w_j cos(om tau_j) and sum_j w_j sin(om tau_j) over the Gauss-Legendre nodes tau_j of
    one step."""
    return (sum(w * cos(om * (node * dt)) for node, w in zip(GL3_X, GL3_W)),
            sum(w * sin(om * (node * dt)) for node, w in zip(GL3_X, GL3_W)))


def feasible_interval(rate: np.ndarray, lo: float, hi: float, limit: float, dt: float):
    """Input interval keeping ``rate + u dt`` in [lo, hi] with |u| <= limit (eq. 3): where the MPC's
    lattice and the lawnmower pilot may choose an input (per element of ``rate``)."""
    a = np.maximum(-limit, (lo - rate) / dt)
    b = np.minimum(limit, (hi - rate) / dt)
    return np.minimum(a, b), b
