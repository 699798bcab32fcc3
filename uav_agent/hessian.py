"""The exact Hessian of the local solve's objective (eq. 12), assembled from per-point pieces.

The SQP of :mod:`uav_agent.mpc` needs the 4 x 4 Hessian of J with respect to the Hc = 2 input
pairs, three times per tick.  CasADi's automatic one differentiates the whole expression graph
twice, 10x the cost of J itself (99 000 instructions of its virtual machine), two thirds of it
for the exploration term's 210 cells.  But every term of J is a sum of pieces that each see one
predicted point P_t = (x_t, y_t) (or the speed and turn rate, which are linear in the inputs), so

    d2J/dz2 = sum_t J_t^T A_t J_t + sum_t g_t . d2P_t/dz2 + (speed and turn-rate terms),

with J_t = dP_t/dz (2 x 4), g_t = dJ/dP_t and A_t = d2J/dP_t2 (2 x 2).  Here g_t and A_t are
written out by hand for each term (a cell's coverage, eq. 5's penalty and E's barrier per
neighbour, phi_mt's distance, Phi_mf's distance to the ball, G's plan tracking), and only the small rollout is
left to automatic differentiation.  Same branches as the objective: a cell counts at its nearest
lag and only while its predicted level beats the map (the fmin and fmax of the graph), eq. 5
only within d_safe, the barrier only inside e_barrier_m, Phi_mf only outside the ball.  The result
equals CasADi's Hessian to round-off (``test/test_kernel.py``) at a third of the instructions.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from fleet_core.params import MissionParams


def _norm_blocks(dx, dy, q, d1, d2):
    """Gradient and Hessian in P of phi(d), d = sqrt(q), q = |P - c|^2 (+ a constant), from
    phi'(d) = d1 and phi''(d) = d2: grad = d1 / d delta, Hess = (d2 - d1 / d) / q delta delta^T
    + d1 / d I.  Returns (gx, gy, hxx, hxy, hyy), elementwise over arrays of points."""
    d = ca.sqrt(q)
    c1 = d1 / d
    c2 = (d2 - c1) / q
    return [c1 * dx, c1 * dy, c2 * dx * dx + c1, c2 * dx * dy, c2 * dy * dy + c1]


def _pick(rows: int, cols, hp: int) -> ca.DM:
    """The 0/1 matrix (rows x hp) whose row i picks step cols[i]."""
    return ca.DM(ca.Sparsity.triplet(rows, hp, list(range(rows)), [int(c) for c in cols]), 1.0)


def cell_blocks(slot: dict, PX, PY, p: MissionParams, w, cell_slots: int) -> list:
    """Eq. 7's part of g_t (x, y) and A_t (xx, xy, yy): five (Hp, 1) columns, summed over the
    cells of each step (``slot``'s cells, balance; ``PX``, ``PY``: the path's (Hp, 1) columns).
    Each cell counts at its nearest lag, while f_expl there beats the map's level.  Written on
    whole vectors, for SX or MX alike."""
    hp = p.hp_steps
    c_expl = ca.vertsplit(slot["balance"])[0]
    n_cells = cell_slots * hp
    cells = ca.reshape(slot["cells"], n_cells, 3)
    cx, cy, level = cells[:, 0], cells[:, 1], cells[:, 2]
    step = np.arange(n_cells) // cell_slots
    lags = [np.clip(step + lag, 0, hp - 1) for lag in (-1, 0, 1)]
    # the path at each cell's lag, read in one node (PX[at] is what the 0/1 pick's product gives)
    dxs = [PX[at.tolist()] - cx for at in lags]
    dys = [PY[at.tolist()] - cy for at in lags]
    qs = [dx * dx + dy * dy + 1e-9 for dx, dy in zip(dxs, dys)]
    first = qs[0] <= qs[1]                        # the branch fmin(q_-1, q_0) takes
    q01 = ca.fmin(qs[0], qs[1])                   # the value that branch takes
    last = q01 <= qs[2]                           # ... and fmin(that, q_+1)
    sel = [first * last, (1 - first) * last, 1 - last]
    dx = sel[0] * dxs[0] + sel[1] * dxs[1] + sel[2] * dxs[2]
    dy = sel[0] * dys[0] + sel[1] * dys[1] + sel[2] * dys[2]
    q = ca.fmin(q01, qs[2])
    d = ca.sqrt(q)
    a = math.pi / p.r_max
    cos_ad = ca.cos(a * ca.fmin(d, p.r_max))
    active = (-w.expl * c_expl) * (0.5 * (1.0 + cos_ad) > level)      # f > level implies d < r_max
    parts = _norm_blocks(dx, dy, q, -0.5 * a * ca.sin(a * d), -0.5 * a * a * cos_ad)
    picks = [_pick(n_cells, at, hp) for at in lags]
    out = []
    for k in range(5):
        part = active * parts[k]
        total = None
        for e, s_l in zip(picks, sel):
            term = ca.mtimes(e.T, s_l * part)
            total = term if total is None else total + term
        out.append(total)
    return out


def lagrangian_hessian(z, slot: dict, rollout_out, p: MissionParams, w, max_neighbours: int, cells):
    """The 4 x 4 Hessian of J (uav_agent.mpc._local_graph) in the inputs ``z``.

    ``slot``: the parameter slots (uav_agent.mpc.param_layout) as SX; ``rollout_out``: the
    symbolic (px, py, v, psi, omega) lists of the rollout from z; ``w``: costs.Weights;
    ``cells``: the cells' five columns, :func:`cell_blocks` (the caller computes them on MX).
    Built from vectors (one CasADi call per operation on all neighbours at once).
    """
    hp = p.hp_steps
    px, py, v, _, om = rollout_out
    PX, PY = ca.vertcat(*px), ca.vertcat(*py)
    _, c_mt, c_mf = ca.vertsplit(slot["balance"])
    mask = slot["mask"]
    # g_t (x, y) and A_t (xx, xy, yy) per step
    acc = list(cells)

    # eq. 5 (and E's barrier at the reciprocal position, costs.effective_path): neighbours x steps
    oth = ca.reshape(slot["others"], max_neighbours, 2 * hp)
    ox, oy = oth[:, :hp], oth[:, hp:]
    rows = ca.repmat(PX.T, max_neighbours, 1), ca.repmat(PY.T, max_neighbours, 1)
    k_c = w.coll * ca.repmat(mask.T, max_neighbours, 1)
    alpha = 6.0 / (p.d_safe - p.d_danger)
    beta = 0.5 * (p.d_danger + p.d_safe)
    dx, dy = rows[0] - ox, rows[1] - oy
    q = dx * dx + dy * dy
    dist = ca.sqrt(q)
    th = ca.tanh((dist - beta) * alpha)
    inside = k_c * (dist <= p.d_safe)
    blocks = [inside * b for b in _norm_blocks(dx, dy, q, -0.5 * alpha * (1.0 - th * th),
                                                alpha * alpha * th * (1.0 - th * th))]
    if p.barrier_weight > 0.0:
        r = p.reciprocity
        ex, ey = rows
        if r > 0.0:
            nom = ca.reshape(slot["nominal"], hp, 2)
            ex = (1.0 + r) * rows[0] - r * ca.repmat(nom[:, 0].T, max_neighbours, 1)
            ey = (1.0 + r) * rows[1] - r * ca.repmat(nom[:, 1].T, max_neighbours, 1)
        bx, by = ex - ox, ey - oy
        qb = bx * bx + by * by
        db = ca.sqrt(qb)
        near = k_c * (db < p.e_barrier_m)
        s = 1.0 + r                               # d(reciprocal point) / dP
        scale = [s, s, s * s, s * s, s * s]
        barrier = _norm_blocks(bx, by, qb, -2.0 * p.barrier_weight * (p.e_barrier_m - db), 2.0 * p.barrier_weight)
        blocks = [b + (near * sc) * e for b, sc, e in zip(blocks, scale, barrier)]
    for k in range(5):
        acc[k] = acc[k] + ca.sum1(blocks[k]).T

    # eq. 9: phi_mt along the reference, Phi_mf at the terminal step (term is one-hot)
    ref = ca.reshape(slot["ref"], hp, 2)
    term = slot["term"]
    dx, dy = PX - ref[:, 0], PY - ref[:, 1]
    k_t = (w.mt * c_mt) * mask / ca.DM(np.arange(1, hp + 1))
    mt = _norm_blocks(dx, dy, dx * dx + dy * dy + 1e-6, 1.0, 0.0)
    fx, fy = ca.dot(PX, term) - slot["exit"][0], ca.dot(PY, term) - slot["exit"][1]
    qf = fx * fx + fy * fy + 1e-6
    outside = (w.mf * c_mf) * (ca.sqrt(qf) - slot["ball"] > 0.0)
    mf = _norm_blocks(fx, fy, qf, 1.0, 0.0)
    for k in range(5):
        acc[k] = acc[k] + k_t * mt[k] + term * (outside * mf[k])

    # G: the plan-tracking term, squared distances: gradient 2 k delta, Hessian 2 k I
    trk = ca.reshape(slot["track"], hp, 2)
    k_tr = 2.0 * slot["track_w"] * mask
    acc[0] = acc[0] + k_tr * (PX - trk[:, 0])
    acc[1] = acc[1] + k_tr * (PY - trk[:, 1])
    acc[2] = acc[2] + k_tr
    acc[4] = acc[4] + k_tr

    # assembly: sum_t J_t^T A_t J_t, then sum_t g_t . d2P_t/dz2 through the rollout's own AD
    jx, jy = ca.jacobian(PX, z), ca.jacobian(PY, z)
    gx, gy, hxx, hxy, hyy = acc
    cross = ca.mtimes([jx.T, ca.diag(hxy), jy])
    H = ca.mtimes([jx.T, ca.diag(hxx), jx]) + cross + cross.T + ca.mtimes([jy.T, ca.diag(hyy), jy])
    gsym = ca.SX.sym("g", 2 * hp)
    second = ca.hessian(ca.dot(gsym[:hp], PX) + ca.dot(gsym[hp:], PY), z)[0]
    H = H + ca.substitute(second, gsym, ca.vertcat(gx, gy))
    # eq. 8: v and omega are linear in the inputs
    jv, jo = ca.jacobian(ca.vertcat(*v), z), ca.jacobian(ca.vertcat(*om), z)
    H = H + ca.mtimes([jv.T, ca.diag(2.0 * w.mv * mask), jv]) + ca.mtimes([jo.T, ca.diag(2.0 * w.momega * mask), jo])
    return ca.densify(H)
