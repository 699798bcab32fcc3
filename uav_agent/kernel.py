"""The compiled scoring kernel: :func:`uav_agent.costs.evaluate` as one numba function.

Scoring the coarse lattice (225 input sequences of Table 2's Hc = 2, each rolled out over Hp =
21 steps and charged eq. 5, 7, 8 and 9) was half of a solve in numpy, and most of that half
was not arithmetic but the cost of building ~40 temporary arrays per call.  Here each
candidate is rolled out and charged in one pass of plain loops, compiled by numba to machine
code (no C compiler needed: numba brings LLVM), with no temporaries beyond the outputs.

The numpy evaluator stays the reference oracle.  This kernel follows it operation by
operation (the same Gauss-Legendre quadrature, the same angle-addition form of the zero-input
tail, the same order of every sum), so the two agree to round-off; the tests hold them to
1e-9 on recorded problems, and ``FLEET_KERNEL=numpy`` (``fleet_cli.ros_env.kernel_choice``)
switches a node back to the oracle.

Compiled functions are cached on disk (numba's ``cache=True``: next to this file, or in the
user's cache directory when that is read-only), so only the first process on a machine pays
the compilation (a few seconds); :class:`uav_agent.mpc.MpcPlanner` warms it up at start-up.
"""
from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from fleet_core.dynamics import GL3_W, GL3_X
from fleet_core.grid import footprint_reach
from fleet_core.params import MissionParams

from .costs import Problem, TickTerms, Weights, cell_margin, footprint_offsets, speed_reference, terminal_step

_GX = np.ascontiguousarray(GL3_X, dtype=np.float64)
_GW = np.ascontiguousarray(GL3_W, dtype=np.float64)


@njit(cache=True, nogil=True)
def _rollout(state, u, hp, dt, gx, gw, px, py, vv, ps, om):
    """fleet_core.dynamics.rollout for every candidate, into the (C, Hp) outputs.

    The steps a candidate shares with the one before it (the same inputs from step 0 on) lead to
    the same states, so they are copied instead of integrated again: the lattice lists a step's
    levels innermost (mpc.candidate_inputs), so with Table 2's Hc = 2, 14 of every 15 candidates
    share their first step (scoring 226 candidates on the quick start's recorded problems 196 ->
    190 us, the same bits)."""
    ncand, hc = u.shape[0], u.shape[1]
    n_loop = min(hc, hp)
    for c in range(ncand):
        x, y, v, psi, w = state[0], state[1], state[2], state[3], state[4]
        first = 0
        if c > 0:
            while first < n_loop and u[c, first, 0] == u[c - 1, first, 0] and u[c, first, 1] == u[c - 1, first, 1]:
                first += 1
            for k in range(first):
                px[c, k], py[c, k], vv[c, k], ps[c, k], om[c, k] = \
                    px[c - 1, k], py[c - 1, k], vv[c - 1, k], ps[c - 1, k], om[c - 1, k]
            if first > 0:
                x, y, v, psi, w = px[c, first - 1], py[c, first - 1], vv[c, first - 1], ps[c, first - 1], om[c, first - 1]
        for k in range(first, n_loop):
            av, aw = u[c, k, 0], u[c, k, 1]
            dx = 0.0
            dy = 0.0
            for j in range(3):
                tau = gx[j] * dt
                vt = v + av * tau
                pt = psi + w * tau + 0.5 * aw * tau * tau
                dx = dx + gw[j] * vt * math.cos(pt)
                dy = dy + gw[j] * vt * math.sin(pt)
            x, y = x + dt * dx, y + dt * dy
            v, psi, w = v + av * dt, psi + w * dt + 0.5 * aw * dt * dt, w + aw * dt
            px[c, k], py[c, k], vv[c, k], ps[c, k], om[c, k] = x, y, v, psi, w
        if hp > n_loop:
            # the zero-input tail as the numpy path writes it: angle addition, then a running sum
            a = 0.0
            b = 0.0
            for j in range(3):
                a = a + gw[j] * math.cos(w * (gx[j] * dt))
                b = b + gw[j] * math.sin(w * (gx[j] * dt))
            sx = 0.0
            sy = 0.0
            # the heading turns by w dt a step: rotate (cos, sin) instead of calling both each
            # step (the numpy path calls them; the two differ by ~1e-15 after Hp steps)
            cp, sp = math.cos(psi), math.sin(psi)
            cw, sw = math.cos(w * dt), math.sin(w * dt)
            for k in range(hp - n_loop):
                sx += dt * v * (cp * a - sp * b)
                sy += dt * v * (sp * a + cp * b)
                t = n_loop + k
                px[c, t], py[c, t], vv[c, t], ps[c, t], om[c, t] = x + sx, y + sy, v, psi + w * (k * dt) + w * dt, w
                cp, sp = cp * cw - sp * sw, sp * cw + cp * sw


# cos(pi sqrt(x)) = sum_n (-pi^2 x)^n / (2n)!  for x = (d / r_max)^2 in [0, 1): 17 terms leave a
# truncation error below 1e-21 and Horner's rounding about 1e-15, against sqrt and cos per cell
_COS_SQRT = np.array([(-math.pi ** 2) ** k / math.factorial(2 * k) for k in range(16, -1, -1)])


@njit(cache=True, nogil=True, inline="always")
def _f_expl_of_x(x, coef):
    """f_expl (fleet_core.grid) at distance r_max sqrt(x), 0 <= x < 1: 0.5 (1 + cos(pi sqrt(x)))."""
    acc = coef[0]
    for k in range(1, coef.shape[0]):
        acc = acc * x + coef[k]
    return 0.5 * (1.0 + acc)


@njit(cache=True, nogil=True)
def _gain(px, py, k_end, grid, d, r_max, outside, out):
    """Eq. 7's gain per candidate (costs.exploration_gain), over each candidate's own window
    of cells; cells are summed in row-major order, as the numpy path's bincount does.

    Each step updates the (2 reach + 1)^2 square around its cell; ``outside`` (footprint_stencil)
    adds +inf where the square leaves the footprint, so those cells keep their distance.  Being
    a tuple, ``outside`` makes the square's side part of the function's type, so a constant of
    its machine code: LLVM unrolls the update, 0.19 -> 0.16 ms a lattice (measured), where
    per-row bounds known only at run time kept it a loop.
    """
    span = len(outside)
    reach = (span - 1) // 2
    n = grid.shape[0]
    r2 = r_max * r_max
    dx2 = np.empty(span)
    ncand = px.shape[0]
    bounds = np.empty((ncand, 4), dtype=np.int64)
    largest = 0
    for c in range(ncand):
        cmin = rmin = 1 << 30
        cmax = rmax = -(1 << 30)
        for t in range(k_end):
            ix = int(math.floor(px[c, t] / d))
            iy = int(math.floor(py[c, t] / d))
            cmin, cmax, rmin, rmax = min(cmin, ix), max(cmax, ix), min(rmin, iy), max(rmax, iy)
        bounds[c, 0], bounds[c, 1] = cmin - reach, rmin - reach
        bounds[c, 2], bounds[c, 3] = cmax - cmin + span, rmax - rmin + span
        largest = max(largest, bounds[c, 2] * bounds[c, 3])
    dmin2 = np.empty(largest)
    xs = np.empty(largest)
    gs = np.empty(largest)
    inv_r2 = 1.0 / r2
    coef = _COS_SQRT
    for c in range(ncand):
        c0, r0, wc, wr = bounds[c, 0], bounds[c, 1], bounds[c, 2], bounds[c, 3]
        dmin2[:wr * wc] = r2
        for t in range(k_end):
            ix = int(math.floor(px[c, t] / d))
            iy = int(math.floor(py[c, t] / d))
            ox = (ix + 0.5) * d - px[c, t]
            oy = (iy + 0.5) * d - py[c, t]
            for k in range(span):
                dx2[k] = (ox + (k - reach) * d) ** 2
            for dr in range(span):
                row = (iy - r0 + dr - reach) * wc + (ix - c0 - reach)
                yy = (oy + (dr - reach) * d) ** 2
                for dc in range(span):
                    # min, not a branch: which footprint is nearer is a coin toss the branch
                    # predictor loses (0.40 -> 0.29 ms a lattice, measured)
                    dmin2[row + dc] = min(dmin2[row + dc], (dx2[dc] + yy) + outside[dr][dc])
        # cells off the grid count as explored (g = 1): only the window's part on the grid
        m = 0
        for rr in range(max(0, -r0), min(wr, n - r0)):
            gr = r0 + rr
            for cc in range(max(0, -c0), min(wc, n - c0)):
                q = dmin2[rr * wc + cc]
                if q >= r2:
                    continue
                g = grid[gr, c0 + cc]
                if g >= 1.0:
                    continue
                xs[m] = q * inv_r2
                gs[m] = g
                m += 1
        # f_expl at every cell that can rise, in a loop free of branches (so LLVM vectorises it)
        for j in range(m):
            xs[j] = _f_expl_of_x(xs[j], coef)
        total = 0.0
        for j in range(m):
            total += max(xs[j] - gs[j], 0.0)
        out[c] = total


@functools.lru_cache(maxsize=8)
def footprint_stencil(r_max: float, d_grid: float) -> tuple:
    """costs.footprint_offsets as the square around the vehicle's cell, a tuple of its rows:
    entry [dr + reach][dc + reach] is 0.0 for an offset (dr, dc) of the footprint and +inf for
    the square's other cells (reach: fleet_core.grid.footprint_reach)."""
    orow, ocol = footprint_offsets(r_max, d_grid)
    reach = footprint_reach(r_max, d_grid)
    outside = np.full((2 * reach + 1, 2 * reach + 1), np.inf)
    outside[orow + reach, ocol + reach] = 0.0
    return tuple(tuple(float(v) for v in row) for row in outside)


@njit(cache=True, nogil=True)
def _score(state, u, mask, others, nomx, nomy, use_nominal, do_expl, k_end, w_expl, grid, v_ref,
           refx, refy, w_mt, k_term, exit_x, exit_y, ball, w_mf, use_track, trackx, tracky, w_track,
           hp, dt, gx, gw, recip, d_safe, alpha, beta, barrier_w, barrier_m, w_coll, d_grid, r_max, outside,
           w_mv, w_mom):
    ncand = u.shape[0]
    px, py = np.empty((ncand, hp)), np.empty((ncand, hp))
    vv, ps, om = np.empty((ncand, hp)), np.empty((ncand, hp)), np.empty((ncand, hp))
    _rollout(state, u, hp, dt, gx, gw, px, py, vv, ps, om)
    coll, expl, mv, mom, mt, mf, track = (np.zeros(ncand), np.zeros(ncand), np.zeros(ncand), np.zeros(ncand),
                                          np.zeros(ncand), np.zeros(ncand), np.zeros(ncand))
    nj = others.shape[0]
    for c in range(ncand):
        if nj:
            s = 0.0
            for t in range(hp):
                pen = 0.0
                for j in range(nj):
                    dd = math.hypot(px[c, t] - others[j, t, 0], py[c, t] - others[j, t, 1])
                    e = 0.0 if dd > d_safe else 0.5 * (1.0 - math.tanh((dd - beta) * alpha))
                    if barrier_w > 0.0:
                        ex, ey = px[c, t], py[c, t]
                        if use_nominal:
                            ex = (1.0 + recip) * px[c, t] - recip * nomx[t]
                            ey = (1.0 + recip) * py[c, t] - recip * nomy[t]
                        de = math.hypot(ex - others[j, t, 0], ey - others[j, t, 1])
                        e = e + barrier_w * max(barrier_m - de, 0.0) ** 2
                    pen += e
                s += pen * mask[t]
            coll[c] = w_coll * s
        smv = smom = smt = 0.0
        for t in range(hp):
            smv += ((vv[c, t] - v_ref) ** 2) * mask[t]
            smom += (om[c, t] ** 2) * mask[t]
            dx, dy = px[c, t] - refx[t], py[c, t] - refy[t]
            smt += math.sqrt(dx * dx + dy * dy + 1e-6) * (mask[t] / (t + 1))
        mv[c], mom[c], mt[c] = w_mv * smv, w_mom * smom, w_mt * smt
        if use_track:
            str_ = 0.0
            for t in range(hp):
                str_ += ((px[c, t] - trackx[t]) ** 2 + (py[c, t] - tracky[t]) ** 2) * mask[t]
            track[c] = w_track * str_
        dx, dy = px[c, k_term] - exit_x, py[c, k_term] - exit_y
        mf[c] = w_mf * max(math.sqrt(dx * dx + dy * dy + 1e-6) - ball, 0.0)
    if do_expl:
        _gain(px, py, k_end, grid, d_grid, r_max, outside, expl)
        for c in range(ncand):
            expl[c] = w_expl * expl[c]
    total = coll + expl + mv + mom + mt + mf + track
    return total, coll, expl, mv, mom, mt, mf, track, px, py, vv, ps, om


@njit(cache=True, nogil=True)
def _interval(rate, lo, hi, limit, dt):
    """fleet_core.dynamics.feasible_interval for one rate."""
    a = max(-limit, (lo - rate) / dt)
    b = min(limit, (hi - rate) / dt)
    return min(a, b), b


@njit(cache=True, nogil=True)
def _project(u, v, w, v_min, v_max, dv_max, w_max, dw_max, dt):
    """uav_agent.mpc.project_feasible."""
    out = u.copy()
    for k in range(out.shape[0]):
        av, bv = _interval(v, v_min, v_max, dv_max, dt)
        aw, bw = _interval(w, -w_max, w_max, dw_max, dt)
        out[k, 0] = min(max(out[k, 0], av), bv)
        out[k, 1] = min(max(out[k, 1], aw), bw)
        v += out[k, 0] * dt
        w += out[k, 1] * dt
    return out


@njit(cache=True, nogil=True)
def _lattice(v0, w0, hc, lv, lw, v_min, v_max, dv_max, w_max, dw_max, dt, prev, with_prev):
    """uav_agent.mpc.candidates: the same sequences in the same order; with ``with_prev``, the
    last row is ``prev`` shifted by one step and projected (mpc.project_feasible)."""
    per = lv.shape[0] * lw.shape[0]
    total = per ** hc
    out = np.empty((total + (1 if with_prev else 0), hc, 2))
    v = np.empty(total)
    w = np.empty(total)
    v[0], w[0] = v0, w0
    count = 1
    for k in range(hc):
        # sequence s of the previous step becomes s * per + (a * Lw + b), as np.repeat orders them
        for s in range(count - 1, -1, -1):
            vs, ws = v[s], w[s]            # row s itself is rewritten first when s = 0
            av, bv = _interval(vs, v_min, v_max, dv_max, dt)
            aw, bw = _interval(ws, -w_max, w_max, dw_max, dt)
            for a in range(lv.shape[0]):
                uv = av + (bv - av) * lv[a]
                for b in range(lw.shape[0]):
                    uw = aw + (bw - aw) * lw[b]
                    r = s * per + a * lw.shape[0] + b
                    for j in range(k):
                        out[r, j, 0], out[r, j, 1] = out[s, j, 0], out[s, j, 1]
                    out[r, k, 0], out[r, k, 1] = uv, uw
                    v[r], w[r] = vs + uv * dt, ws + uw * dt
        count *= per
    if with_prev:
        shifted = np.zeros((hc, 2))
        shifted[:hc - 1] = prev[1:]
        out[total] = _project(shifted, v0, w0, v_min, v_max, dv_max, w_max, dw_max, dt)
    return out


@njit(cache=True, nogil=True)
def _select_cells(grid, seed_px, seed_py, d, margin, slots, cells):
    """The local solve's cell slots (uav_agent.mpc.MpcPlanner._local_params, same choice and
    layout): every cell below 1 within ``margin`` of the seed path, grouped by its nearest
    step, the ``slots`` nearest of each step, slot s of step t in row t * slots + s."""
    n = grid.shape[0]
    hp = seed_px.shape[0]
    c0 = max(int((seed_px.min() - margin) // d), 0)
    c1 = min(int((seed_px.max() + margin) // d) + 1, n)
    r0 = max(int((seed_py.min() - margin) // d), 0)
    r1 = min(int((seed_py.max() + margin) // d) + 1, n)
    if c0 >= c1 or r0 >= r1:
        return
    kept = np.zeros(hp, dtype=np.int64)
    best_d = np.empty((hp, slots))
    for r in range(r0, r1):
        cy = (r + 0.5) * d
        for c in range(c0, c1):
            g = grid[r, c]
            if g >= 1.0:
                continue
            cx = (c + 0.5) * d
            t_near, d_near = 0, math.hypot(cx - seed_px[0], cy - seed_py[0])
            for t in range(1, hp):
                dd = math.hypot(cx - seed_px[t], cy - seed_py[t])
                if dd < d_near:
                    t_near, d_near = t, dd
            if not d_near < margin:
                continue
            # insert into step t_near's list, nearest first; equal distances keep scan order
            k = kept[t_near]
            if k == slots and not d_near < best_d[t_near, slots - 1]:
                continue
            pos = min(k, slots - 1)
            while pos > 0 and d_near < best_d[t_near, pos - 1]:
                best_d[t_near, pos] = best_d[t_near, pos - 1]
                row, prev = t_near * slots + pos, t_near * slots + pos - 1
                cells[row, 0], cells[row, 1], cells[row, 2] = cells[prev, 0], cells[prev, 1], cells[prev, 2]
                pos -= 1
            best_d[t_near, pos] = d_near
            row = t_near * slots + pos
            cells[row, 0], cells[row, 1], cells[row, 2] = cx, cy, g
            kept[t_near] = min(k + 1, slots)


_EMPTY_OTHERS = np.zeros((0, 1, 2))
_EMPTY_PATH = np.zeros(1)


def _columns(path: np.ndarray | None, used: bool) -> tuple[np.ndarray, np.ndarray]:
    """A (Hp, 2) path's x and y as contiguous float64 columns, or placeholders when not ``used``."""
    if not used:
        return _EMPTY_PATH, _EMPTY_PATH
    return (np.ascontiguousarray(path[:, 0], dtype=np.float64),
            np.ascontiguousarray(path[:, 1], dtype=np.float64))


def _neighbours(prob: Problem) -> np.ndarray:
    """``prob.others`` (J, Hp, 2) as contiguous float64, or a placeholder when there are none."""
    return np.ascontiguousarray(prob.others, dtype=np.float64) if prob.others.shape[0] else _EMPTY_OTHERS


# the local solve's parameter slots this kernel writes, by name (uav_agent.mpc.param_layout gives
# where each one starts)
LOCAL_SLOTS = ("state", "exit", "ball", "ref", "balance", "v_home", "term", "mask", "nominal", "others", "cells",
               "track", "track_w")


@njit(cache=True, nogil=True)
def _local_params(out, offs, state, exit_x, exit_y, ball, refx, refy, c_expl, c_mt, c_mf, v_home, k_term, mask,
                  has_nominal, effective, nomx, nomy, others, seed_px, seed_py, barrier, recip, near_limit, maxn,
                  far, grid, d, margin, slots, select, k_end, use_track, trackx, tracky, track_w):
    """uav_agent.mpc.MpcPlanner._local_params into ``out``: the same values in the same slots
    (``offs``: where each of LOCAL_SLOTS starts; matrices column-major, as CasADi reshapes)."""
    hp = mask.shape[0]
    o_state, o_exit, o_ball, o_ref, o_bal, o_vh, o_term, o_mask = \
        offs[0], offs[1], offs[2], offs[3], offs[4], offs[5], offs[6], offs[7]
    o_nom, o_oth, o_cells, o_track, o_tw = offs[8], offs[9], offs[10], offs[11], offs[12]
    for k in range(5):
        out[o_state + k] = state[k]
    out[o_exit], out[o_exit + 1], out[o_ball] = exit_x, exit_y, ball
    out[o_bal], out[o_bal + 1], out[o_bal + 2], out[o_vh] = c_expl, c_mt, c_mf, v_home
    for t in range(hp):
        out[o_ref + t], out[o_ref + hp + t] = refx[t], refy[t]
        out[o_term + t] = 0.0
        out[o_mask + t] = mask[t]
        out[o_nom + t], out[o_nom + hp + t] = (nomx[t], nomy[t]) if has_nominal else (0.0, 0.0)
        out[o_track + t], out[o_track + hp + t] = (trackx[t], tracky[t]) if use_track else (0.0, 0.0)
    out[o_term + k_term - 1] = 1.0
    out[o_tw] = track_w
    # the nearest neighbours (eq. 5, and E's barrier at the reciprocal position), nearest first
    for c in range(2 * hp * maxn):
        out[o_oth + c] = far
    nj = others.shape[0]
    if nj > 0:
        dmin = np.empty(nj)
        for j in range(nj):
            m = np.inf
            for t in range(hp):
                m = min(m, math.hypot(others[j, t, 0] - seed_px[t], others[j, t, 1] - seed_py[t]))
            if barrier:
                for t in range(hp):
                    ex, ey = seed_px[t], seed_py[t]
                    if effective:
                        ex = (1.0 + recip) * seed_px[t] - recip * nomx[t]
                        ey = (1.0 + recip) * seed_py[t] - recip * nomy[t]
                    m = min(m, math.hypot(others[j, t, 0] - ex, others[j, t, 1] - ey))
            dmin[j] = m
        order = np.argsort(dmin, kind="mergesort")
        count = 0
        for q in range(min(nj, maxn)):
            j = order[q]
            if not dmin[j] < near_limit:
                continue
            for t in range(hp):
                out[o_oth + t * maxn + count] = others[j, t, 0]
                out[o_oth + (hp + t) * maxn + count] = others[j, t, 1]
            count += 1
    rows = slots * hp
    cells = np.empty((rows, 3))
    for r in range(rows):
        cells[r, 0], cells[r, 1], cells[r, 2] = -far, -far, 1.0
    if select:
        _select_cells(grid, seed_px[:k_end], seed_py[:k_end], d, margin, slots, cells)
    for r in range(rows):
        out[o_cells + r] = cells[r, 0]
        out[o_cells + rows + r] = cells[r, 1]
        out[o_cells + 2 * rows + r] = cells[r, 2]
    return out


def local_params(prob: Problem, seed_px: np.ndarray, seed_py: np.ndarray, terms: TickTerms, p: MissionParams,
                 w: Weights, offsets: np.ndarray, size: int, slots: int, max_neighbours: int,
                 far: float) -> np.ndarray:
    """The local solve's parameter vector (``size`` values; ``offsets``: where each of LOCAL_SLOTS
    starts), computed by the kernel: uav_agent.mpc.MpcPlanner._local_params's values."""
    b = prob.balance
    hp = p.hp_steps
    has_nominal = prob.nominal is not None
    nomx, nomy = _columns(prob.nominal, has_nominal)
    use_track = prob.track is not None
    trackx, tracky = _columns(prob.track, use_track)
    others = _neighbours(prob)
    return _local_params(
        np.empty(size), offsets, np.ascontiguousarray(prob.state, dtype=np.float64),
        float(prob.exit_xy[0]), float(prob.exit_xy[1]),
        p.exit_ball_radius_m if prob.ball is None else float(prob.ball),
        np.ascontiguousarray(terms.ref[:, 0]), np.ascontiguousarray(terms.ref[:, 1]),
        b.c_expl, b.c_mt, prob.pull * b.c_mf, p.v_opt if terms.v_home is None else terms.v_home,
        terms.k_term, terms.mask, has_nominal, p.reciprocity > 0.0 and has_nominal, nomx, nomy, others,
        np.ascontiguousarray(seed_px, dtype=np.float64), np.ascontiguousarray(seed_py, dtype=np.float64),
        p.barrier_weight > 0.0, p.reciprocity, p.d_safe + 2 * p.v_max * p.hc_steps * p.dt_s * hp,
        max_neighbours, far, np.ascontiguousarray(prob.grid, dtype=np.float64), p.d_grid,
        cell_margin(p), slots, b.c_expl > 0.0, int(terms.mask.sum()), use_track, trackx, tracky,
        0.0 if prob.track is None else w.track * b.c_expl)


def select_cells(grid: np.ndarray, seed_px: np.ndarray, seed_py: np.ndarray, p: MissionParams,
                 cells: np.ndarray) -> None:
    """Fill ``cells`` (slots * Hp, 3), pre-set to the padding, as the numpy path does."""
    _select_cells(np.ascontiguousarray(grid, dtype=np.float64), np.ascontiguousarray(seed_px, dtype=np.float64),
                  np.ascontiguousarray(seed_py, dtype=np.float64), p.d_grid, cell_margin(p),
                  cells.shape[0] // p.hp_steps, cells)


@functools.lru_cache(maxsize=8)
def _levels(count: int) -> np.ndarray:
    """The lattice's levels (uav_agent.mpc.candidate_inputs), read-only."""
    out = np.linspace(0.0, 1.0, count) if count > 1 else np.array([0.5])
    out.setflags(write=False)
    return out


_NO_PREV = np.zeros((1, 2))


def candidates(state: np.ndarray, p: MissionParams, prev_u: np.ndarray | None) -> np.ndarray:
    """:func:`uav_agent.mpc.candidates`, computed by the kernel."""
    prev = _NO_PREV if prev_u is None else np.ascontiguousarray(prev_u, dtype=np.float64)
    return _lattice(float(state[2]), float(state[4]), p.hc_steps, _levels(p.mpc_levels_v),
                    _levels(p.mpc_levels_omega), p.v_min, p.v_max, p.dv_max, p.omega_max, p.domega_max, p.dt_s,
                    prev, prev_u is not None)


def project_feasible(u: np.ndarray, state: np.ndarray, p: MissionParams) -> np.ndarray:
    """:func:`uav_agent.mpc.project_feasible`, computed by the kernel."""
    return _project(np.ascontiguousarray(u, dtype=np.float64), float(state[2]), float(state[4]),
                    p.v_min, p.v_max, p.dv_max, p.omega_max, p.domega_max, p.dt_s)


@njit(cache=True, nogil=True)
def _tick_terms(x, y, exit_x, exit_y, remaining, fixed_speed, v_opt, v_min, v_max, dt, k_term, ref, mask):
    """costs.reference_path (p-hat of eq. 9) into ``ref`` and costs.step_mask into ``mask``, the
    same operations in the same order; returns the reference speed."""
    dx, dy = exit_x - x, exit_y - y
    dist = math.hypot(dx, dy)                 # libm's hypot, as numpy's (not CPython's own)
    ux, uy = (dx / dist, dy / dist) if dist > 1e-9 else (0.0, 0.0)
    speed = v_opt if (remaining <= 0.0 or fixed_speed) else min(max(dist / remaining, v_min), v_max)
    for k in range(ref.shape[0]):
        s = min(speed * dt * (k + 1), dist)
        ref[k, 0], ref[k, 1] = x + s * ux, y + s * uy
        mask[k] = 1.0 if k + 1 <= k_term else 0.0
    return speed


def tick_terms(prob: Problem, p: MissionParams) -> TickTerms:
    """:func:`uav_agent.costs.tick_terms`, computed by the kernel (the same bits)."""
    hp = p.hp_steps
    ref, mask = np.empty((hp, 2)), np.empty(hp)
    k_term = terminal_step(prob.remaining, p)
    speed = _tick_terms(float(prob.state[0]), float(prob.state[1]), float(prob.exit_xy[0]), float(prob.exit_xy[1]),
                        float(prob.arrival_time), p.ref_speed == "v_opt", p.v_opt, p.v_min, p.v_max, p.dt_s, k_term,
                        ref, mask)
    return TickTerms(ref, mask, k_term, speed if p.timed_homing else None)


@functools.lru_cache(maxsize=16)
def _constants(p: MissionParams, w: Weights) -> tuple:
    """The arguments of :func:`_score` that only the mission's parameters set, in its order."""
    return (p.hp_steps, p.dt_s, _GX, _GW, p.reciprocity, p.d_safe, 6.0 / (p.d_safe - p.d_danger),
            0.5 * (p.d_danger + p.d_safe), p.barrier_weight, p.e_barrier_m, w.coll, p.d_grid, p.r_max,
            footprint_stencil(p.r_max, p.d_grid), w.mv, w.momega)


def prepare(prob: Problem, p: MissionParams, w: Weights, terms: TickTerms | None = None):
    """A scorer for this tick's problem: ``score(u, with_parts)`` is :func:`evaluate` with the
    per-problem set-up (reference path, mask, weights) done once for the lattice and the
    refined answer; ``terms``: the problem's costs.tick_terms when the caller has them."""
    bal = prob.balance
    terms = tick_terms(prob, p) if terms is None else terms
    mask = terms.mask
    use_nominal = p.reciprocity > 0.0 and prob.nominal is not None
    nomx, nomy = _columns(prob.nominal, use_nominal)
    ref = terms.ref
    use_track = prob.track is not None and w.track > 0.0
    trackx, tracky = _columns(prob.track, use_track)
    state = np.ascontiguousarray(prob.state, dtype=np.float64)
    rest = (mask, _neighbours(prob), nomx, nomy, use_nominal,
            bal.c_expl > 0.0 and w.expl > 0.0, int(mask.sum()), -w.expl * bal.c_expl,
            np.ascontiguousarray(prob.grid, dtype=np.float64),
            speed_reference(bal.c_expl, p, terms.v_home),
            np.ascontiguousarray(ref[:, 0]), np.ascontiguousarray(ref[:, 1]), w.mt * bal.c_mt,
            terms.k_term - 1, float(prob.exit_xy[0]), float(prob.exit_xy[1]),
            p.exit_ball_radius_m if prob.ball is None else prob.ball,
            prob.pull * w.mf * bal.c_mf, use_track, trackx, tracky, w.track * bal.c_expl) + _constants(p, w)

    def score(u: np.ndarray, with_parts: bool = False):
        out = _score(state, np.ascontiguousarray(u, dtype=np.float64), *rest)
        if not with_parts:
            return out[0]
        return out[0], dict(zip(_PART_KEYS, out[1:]))
    return score


_PART_KEYS = ("coll", "expl", "mv", "momega", "mt", "mf", "track", "px", "py", "v", "psi", "omega")


def evaluate(u: np.ndarray, prob: Problem, p: MissionParams, w: Weights, with_parts: bool = False):
    """:func:`uav_agent.costs.evaluate`, the same arguments and results, computed by the kernel."""
    return prepare(prob, p, w)(u, with_parts)
