"""Vehicle model of the paper, eq. 1-4: a planar unicycle with acceleration inputs.

State ``X = (x, y, v, psi, omega)`` (m, m, m/s, rad, rad/s), ENU ``map`` frame, psi measured
from +x counter-clockwise.  Input ``U = (u_v, u_omega)`` (m/s^2, rad/s^2).  Note the paper
writes U as (u_omega, u_v); here the speed input always comes first.

Arrays are batched: states ``(..., 5)``, inputs ``(..., 2)``.
"""
from __future__ import annotations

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
    """Time within [0, dt] after which ``rate0 + accel t`` leaves [lo, hi] (dt if never)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(accel > 0, (hi - rate0) / accel, np.where(accel < 0, (lo - rate0) / accel, dt))
    return np.clip(np.nan_to_num(t, nan=dt, posinf=dt), 0.0, dt)


def _advance(x, y, v, psi, omega, av, aw, h):
    """Advance through a segment of length h with constant accelerations (no saturation)."""
    tau = h[..., None] * _GL8_X
    vt = v[..., None] + av[..., None] * tau
    pt = psi[..., None] + omega[..., None] * tau + 0.5 * aw[..., None] * tau**2
    x = x + h * np.sum(_GL8_W * vt * np.cos(pt), axis=-1)
    y = y + h * np.sum(_GL8_W * vt * np.sin(pt), axis=-1)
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
        h = np.asarray(end - start, dtype=float) * np.ones_like(x)
        mid = np.asarray(start + 0.5 * (end - start)) * np.ones_like(x)
        a_v = np.where(mid < tv, av, 0.0)
        a_w = np.where(mid < tw, aw, 0.0)
        x, y, v, psi, om = _advance(x, y, v, psi, om, a_v, a_w, h)
    v = np.clip(v, p.v_min, p.v_max)
    om = np.clip(om, -p.omega_max, p.omega_max)
    return np.stack([x, y, v, wrap_angle(psi), om], axis=-1)


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


# Three Gauss-Legendre nodes per step are enough for the MPC's prediction (error ~1e-7 m per
# step at the Table 2 limits) and keep the symbolic graph small.
GL3_X, GL3_W = np.polynomial.legendre.leggauss(3)
GL3_X = 0.5 * (GL3_X + 1.0)
GL3_W = 0.5 * GL3_W


def rollout(state: np.ndarray, u_seq: np.ndarray, hp: int, dt: float, cos=np.cos, sin=np.sin):
    """Predict positions, speeds and turn rates over ``hp`` steps (the MPC model).

    ``state`` is one state (5,), ``u_seq`` has shape (..., hc, 2); inputs after ``hc`` steps
    are 0 (paper §2.3).  No saturation: the MPC keeps v and omega in bounds through linear
    constraints on the inputs, so the prediction matches :func:`step` whenever the inputs
    are feasible.  Works on numpy arrays and, with ``cos``/``sin`` from CasADi, on
    symbolic ones (``u_seq`` then a list of hc (u_v, u_omega) pairs).

    Returns arrays ``px, py, v, psi, omega`` each of shape (..., hp) for steps 1 .. hp
    (lists of hp symbols in the symbolic case).
    """
    x, y, v, psi, om = state[0], state[1], state[2], state[3], state[4]
    hc = len(u_seq) if isinstance(u_seq, list) else u_seq.shape[-2]
    pxs, pys, vs, psis, oms = [], [], [], [], []
    for k in range(hp):
        if k < hc:
            av, aw = (u_seq[k][0], u_seq[k][1]) if isinstance(u_seq, list) else (
                u_seq[..., k, 0], u_seq[..., k, 1])
        else:
            av = aw = 0.0
        dx = dy = 0.0
        for node, w in zip(GL3_X, GL3_W):
            tau = node * dt
            vt = v + av * tau
            pt = psi + om * tau + 0.5 * aw * tau * tau
            dx = dx + w * vt * cos(pt)
            dy = dy + w * vt * sin(pt)
        x = x + dt * dx
        y = y + dt * dy
        psi = psi + om * dt + 0.5 * aw * dt * dt
        v = v + av * dt
        om = om + aw * dt
        pxs.append(x)
        pys.append(y)
        vs.append(v)
        psis.append(psi)
        oms.append(om)
    if isinstance(u_seq, list):
        return pxs, pys, vs, psis, oms
    shape = np.broadcast_shapes(*(np.shape(a) for a in pxs))
    stack = lambda seq: np.stack([np.broadcast_to(a, shape) for a in seq], axis=-1)
    return stack(pxs), stack(pys), stack(vs), stack(psis), stack(oms)
