"""The agent's optimiser: coarse candidate search seeding a CasADi local solve.

The cost (eq. 12) is non-convex: the collision term has a plateau inside d_danger, and the
exploration term is a max over the predicted trajectory that is flat wherever the map is
already explored.  A local solver from one start stalls on those plateaus.  So each tick:

1. **Coarse search.** A lattice of feasible input sequences (``mpc_levels_v`` x
   ``mpc_levels_omega`` levels per step over the Hc steps, spread over the interval each
   input can take without pushing v or omega out of bounds) plus the previous solution
   shifted by one step, all scored at once by the numpy evaluator.
2. **Local solve.** CasADi's SQP method (exact Hessian of the graph, eigenvalue-clipped
   to stay convex, DAQP subproblems) starts from the best candidate, with the cells and
   neighbours that can matter near it as parameters.  Its answer is re-scored by the same
   numpy evaluator and kept only if it is better, so the refinement can never make a tick
   worse.  Measured on a typical problem: IPOPT reaches the same optimum in 15 iterations
   and 10.7 ms, the SQP in 3 iterations and 1.4 ms (2.2 ms with QRQP subproblems).

The state bounds of eq. 3 are linear in the inputs (v and omega only change during the Hc
steps), so they are posed as linear constraints and no prediction ever saturates.

Scoring runs in the numba kernel (uav_agent.kernel) or, with ``FLEET_KERNEL=numpy``, in the
numpy evaluator above.  The SQP is built once per process and graph and lent to the planners
(:func:`lent_solver`), each calling it through CasADi's buffer interface on a memory of its own
(:class:`SqpCall`), and on the kernel path evaluates its derivatives as compiled C once the
machine has built them (uav_agent.sqp_code).
"""
from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import functools
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from fleet_cli.ros_env import kernel_choice, sqp_codegen_choice
from fleet_core.dynamics import feasible_interval, rollout
from fleet_core.grid import cells_per_side, f_expl
from fleet_core.params import MissionParams

from .costs import Problem, TickTerms, Weights, ball_distance, barrier_penalty, collision_penalty, \
    cell_margin, effective_path, evaluate, smooth_norm, speed_reference, tick_terms
from . import sqp_code
from .hessian import cell_blocks, lagrangian_hessian


@contextlib.contextmanager
def _silenced_stdout():
    """Silence C-level stdout while solvers are made: a QP plugin may print there (qpOASES, the
    subproblems' solver before DAQP, printed its licence whenever a solver or a memory of one
    was made)."""
    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        libc.fflush(None)            # what C code buffered must go to /dev/null, not later to fd 1
        os.dup2(saved, 1)
        os.close(saved)


class CasadiOps:
    tanh = staticmethod(ca.tanh)
    cos = staticmethod(ca.cos)
    sin = staticmethod(ca.sin)
    sqrt = staticmethod(ca.sqrt)
    fmax = staticmethod(ca.fmax)
    fmin = staticmethod(ca.fmin)
    where = staticmethod(ca.if_else)


CASADI = CasadiOps()

# Sizes of the local solve's parameter slots.  Unused slots are padded so they contribute 0.
CELL_SLOTS = 10
MAX_NEIGHBOURS = 6             # neighbour slots of a fleet of 7 or more (neighbour_slots)
# The first SQP iterations make nearly all the gain: on 200 random problems the local solve
# lowered the summed cost from the lattice's by 1.40 with 10 iterations, 1.31 with 2 and
# 1.36 with 3.  Stopping at 3 instead of 6 cut the median solve by 12 % and the p95 by 29 %
# (4.65 -> 4.10 ms, 6.65 -> 4.70 ms) for a mean cost change of 2e-4 per problem; the numpy
# re-scoring keeps the better answer.
MAX_SQP_ITER = 3
_FAR = 1e4


def neighbour_slots(n_vehicles: int) -> int:
    """The local solve's neighbour slots for a fleet of ``n_vehicles``: MAX_NEIGHBOURS, or the
    n - 1 peers a smaller fleet has.  A padded slot adds exact zeros to J, its gradient and its
    Hessian (eq. 5 is 0 beyond d_safe), so the answers are the same bits either way; but each
    slot costs its share of every derivative evaluation (3 instead of 6 slots: -0.05 of a 0.88
    ms solve for n = 4, measured).  The graph already depends on n_vehicles (_graph_key)."""
    return min(MAX_NEIGHBOURS, max(n_vehicles - 1, 1))


def param_layout(hp: int, neighbours: int = MAX_NEIGHBOURS) -> tuple[tuple[str, int], ...]:
    """The local solve's parameter vector, slot by slot: (name, length), with ``neighbours``
    neighbour slots (:func:`neighbour_slots`).

    The one definition that the symbolic graph (:func:`_local_graph` takes its slices in this
    order) and the numbers fed to it (:meth:`MpcPlanner._local_params`, packed by
    :func:`pack_params`, or by uav_agent.kernel.local_params at :func:`param_starts`) all
    follow.  Matrices are stored column-major, as CasADi reshapes them.
    """
    return (("state", 5), ("exit", 2), ("ball", 1), ("ref", 2 * hp),
            ("balance", 3),             # c_expl, c_mt, c_mf (c_mf already carries Problem.pull)
            ("v_home", 1),              # costs.home_speed (E), else v_opt
            ("term", hp),               # one-hot selector of the Phi_mf step
            ("mask", hp),               # 1 for the steps up to T_end
            ("nominal", 2 * hp),        # what the neighbours predict for us (E)
            ("others", 2 * neighbours * hp), ("cells", 3 * CELL_SLOTS * hp),
            ("track", 2 * hp),          # the coverage plan's points (G)
            ("track_w", 1))             # the tracking term's weight, C_expl included (0 outside G)


def param_starts(layout) -> tuple[dict[str, int], int]:
    """Where each slot of ``layout`` starts in the parameter vector, and the vector's length."""
    start, size = {}, 0
    for name, length in layout:
        start[name], size = size, size + length
    return start, size


def pack_params(layout, values: dict) -> np.ndarray:
    """The parameter vector of ``layout`` from one array per slot (raveled); ValueError when
    a slot has the wrong length."""
    out = []
    for name, size in layout:
        v = np.asarray(values[name], dtype=float).ravel()
        if v.size != size:
            raise ValueError(f"parameter slot {name!r}: {v.size} values for {size}")
        out.append(v)
    return np.concatenate(out)


def candidate_inputs(state: np.ndarray, p: MissionParams) -> np.ndarray:
    """The coarse lattice of feasible input sequences, shape (C, Hc, 2)."""
    lv = np.linspace(0.0, 1.0, p.mpc_levels_v) if p.mpc_levels_v > 1 else np.array([0.5])
    lw = np.linspace(0.0, 1.0, p.mpc_levels_omega) if p.mpc_levels_omega > 1 else np.array([0.5])
    seqs = np.zeros((1, 0, 2))
    v = np.array([state[2]])
    w = np.array([state[4]])
    for _ in range(p.hc_steps):
        av, bv = feasible_interval(v, p.v_min, p.v_max, p.dv_max, p.dt_s)
        aw, bw = feasible_interval(w, -p.omega_max, p.omega_max, p.domega_max, p.dt_s)
        uv = av[:, None] + (bv - av)[:, None] * lv[None, :]          # (S, Lv)
        uw = aw[:, None] + (bw - aw)[:, None] * lw[None, :]          # (S, Lw)
        s_count = seqs.shape[0]
        uv_g = np.repeat(uv, lw.size, axis=1).reshape(s_count, -1)
        uw_g = np.tile(uw, (1, lv.size)).reshape(s_count, -1)
        step_u = np.stack([uv_g, uw_g], axis=-1)                      # (S, Lv*Lw, 2)
        seqs = np.concatenate([np.repeat(seqs, step_u.shape[1], axis=0),
                               step_u.reshape(-1, 1, 2)], axis=1)
        v = np.repeat(v, step_u.shape[1]) + seqs[:, -1, 0] * p.dt_s
        w = np.repeat(w, step_u.shape[1]) + seqs[:, -1, 1] * p.dt_s
    return seqs


def candidates(state: np.ndarray, p: MissionParams, prev_u: np.ndarray | None) -> np.ndarray:
    """A tick's candidates: the coarse lattice (:func:`candidate_inputs`) and, once there is a
    previous answer ``prev_u`` (Hc, 2), that answer shifted by one step (the last input 0) and
    projected into the feasible set (:func:`project_feasible`), last."""
    cands = candidate_inputs(state, p)
    if prev_u is None:
        return cands
    shifted = np.vstack([prev_u[1:], np.zeros((1, 2))])
    return np.concatenate([cands, project_feasible(shifted, state, p)[None]], axis=0)


def project_feasible(u: np.ndarray, state: np.ndarray, p: MissionParams) -> np.ndarray:
    """Clip one sequence (Hc, 2) step by step into the feasible set of eq. 3."""
    out = np.array(u, dtype=float)
    v, w = float(state[2]), float(state[4])
    for k in range(out.shape[0]):
        av, bv = feasible_interval(np.array(v), p.v_min, p.v_max, p.dv_max, p.dt_s)
        aw, bw = feasible_interval(np.array(w), -p.omega_max, p.omega_max, p.domega_max, p.dt_s)
        out[k, 0] = float(np.clip(out[k, 0], av, bv))
        out[k, 1] = float(np.clip(out[k, 1], aw, bw))
        v += out[k, 0] * p.dt_s
        w += out[k, 1] * p.dt_s
    return out


def select_cells(grid: np.ndarray, seed_px: np.ndarray, seed_py: np.ndarray, p: MissionParams,
                 cells: np.ndarray) -> None:
    """The local solve's cell slots for the seed path (steps up to T_end), into ``cells``
    (slots * Hp, 3), pre-set to the padding: every cell below 1 within costs.cell_margin of
    the path, grouped by its nearest step, the ``slots`` nearest of each step."""
    slots = cells.shape[0] // p.hp_steps
    n = grid.shape[0]
    d = p.d_grid
    margin = cell_margin(p)
    c0 = max(int((seed_px.min() - margin) // d), 0)
    c1 = min(int((seed_px.max() + margin) // d) + 1, n)
    r0 = max(int((seed_py.min() - margin) // d), 0)
    r1 = min(int((seed_py.max() + margin) // d) + 1, n)
    if c0 < c1 and r0 < r1:
        cc, rr = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
        cxs = (cc.ravel() + 0.5) * d
        cys = (rr.ravel() + 0.5) * d
        gv = grid[rr.ravel(), cc.ravel()]
        dist = np.hypot(cxs[:, None] - seed_px[None, :], cys[:, None] - seed_py[None, :])
        nearest = dist.argmin(axis=1)
        dmin = dist[np.arange(dist.shape[0]), nearest]
        cand = np.flatnonzero((dmin < margin) & (gv < 1.0))
        # group by nearest step, nearest cells first; keep `slots` per step
        cand = cand[np.lexsort((dmin[cand], nearest[cand]))]
        step_of = nearest[cand]
        first = np.searchsorted(step_of, step_of, side="left")
        rank = np.arange(cand.size) - first
        keep = rank < slots
        # column-major slot layout: slot s of step t sits at row t * slots + s
        rows = step_of[keep] * slots + rank[keep]
        sel = cand[keep]
        cells[rows, 0] = cxs[sel]
        cells[rows, 1] = cys[sel]
        cells[rows, 2] = gv[sel]


# what a mission's scenario, allocation and timeouts are made of: none of it enters the local
# solve's graph (checked by name against costs, hessian, dynamics, grid and this module)
_NOT_IN_GRAPH = ("seed", "scenario", "scenario_draw", "duration_s", "n_exits", "exit_capacity", "exit_capacities",
                 "allocation", "allocation_method", "realloc_period_s", "realloc_hysteresis", "partition_timeout_s",
                 "startup_timeout_s", "peer_timeout_s", "sim_timeout_s", "realtime")


def local_solver(p: MissionParams, compiled: bool = False):
    """A local solve of its own for missions with parameters ``p``: (CasADi SQP solver, the
    objective J as a plain function of (z, p), its assembled Hessian, ``"c"`` or ``"vm"``: what
    evaluates the solver's derivatives).  Planners borrow theirs instead (:func:`lent_solver`).

    The symbolic graph (:func:`_local_graph`, 50-60 ms) is made once per process for every
    mission that differs only in what it does not hold (the seed, the scenario, the allocation,
    the timeouts).  With ``compiled``, the derivatives are the machine's compiled library of
    this graph (uav_agent.sqp_code) once it exists; a missing one is built in the background for
    the planners that come after.
    """
    key = _graph_key(p)
    _, _, local_objective, objective_hessian = _local_graph(key)
    solver, kind = _build_solver(key, compiled)
    return solver, local_objective, objective_hessian, kind


def _build_solver(key: MissionParams, compiled: bool):
    nlp, opts, _, _ = _local_graph(key)
    lib = _library(key) if compiled else None
    with _silenced_stdout():
        if lib is not None and lib.ready():
            try:
                return ca.nlpsol("mpc", "sqpmethod", lib.problem(), {**opts, **lib.options()}), "c"
            except RuntimeError:          # a library that does not load: the VM, as without one
                pass
        elif lib is not None:
            lib.build_in_background()
        return ca.nlpsol("mpc", "sqpmethod", nlp, opts), "vm"


# a solver lends this many memories, then the next planner gets a new solver: a retired solver's
# memories are freed with the last planner that holds one
SOLVER_LOANS = 64
# per process: (graph key, compiled asked for, library ready) -> the solver planners borrow now
_LENDERS: dict = {}


class LentSolver:
    """One graph's SQP solver, shared by the planners of a process, each through a memory of
    its own.

    A CasADi Function keeps what one evaluation leaves for the next (a QP solver's hot start can
    move the last bit of an answer) in a memory object, and a ``FunctionBuffer`` checks out a
    memory of its own: planners calling one solver through their own buffers answer exactly
    as planners with solvers of their own (test_mpc), and a planner costs no solver build (23-30
    ms before ``no_nlp_grad``: a mission of 4 vehicles spent a third of its set-up on them).  A
    memory released by a buffer is handed to the next checkout as it was left, so none is
    released while the solver lends: it keeps every buffer it lent, and after ``SOLVER_LOANS`` a
    new solver takes over.  Nothing may call the solver itself (a keyword call checks out and
    releases a memory too)."""

    def __init__(self, solver: ca.Function, kind: str):
        self.solver, self.kind = solver, kind
        self._lent: list = []

    def lend(self):
        """A (FunctionBuffer, its evaluation) on a memory nobody used before."""
        buf, run = self.solver.buffer()
        self._lent.append(buf)
        return buf, run

    @property
    def spent(self) -> bool:
        return len(self._lent) >= SOLVER_LOANS


def lent_solver(p: MissionParams, compiled: bool = False):
    """:func:`local_solver`'s result for a planner, the solver a :class:`LentSolver`."""
    key = _graph_key(p)
    _, _, local_objective, objective_hessian = _local_graph(key)
    lib = _library(key) if compiled else None
    slot = (key, compiled, lib is not None and lib.ready())
    lender = _LENDERS.get(slot)
    if lender is None or lender.spent:
        lender = _LENDERS[slot] = LentSolver(*_build_solver(key, compiled))
    elif lib is not None and not lib.ready():
        lib.build_in_background()         # a compile that died: the next planner starts another
    return lender, local_objective, objective_hessian, lender.kind


def _graph_key(p: MissionParams) -> MissionParams:
    """``p`` with what the graph does not hold set to the defaults: equal keys, equal graphs."""
    ref = MissionParams()
    return dataclasses.replace(p, **{k: getattr(ref, k) for k in _NOT_IN_GRAPH})


# per process: each graph's compiled library (uav_agent.sqp_code.Library), None without a compiler
_LIBRARIES: dict = {}
# per process: graph fingerprints handed over by a process running the same code (adopt_fingerprint)
_FINGERPRINTS: dict = {}


def _library(key: MissionParams):
    if key not in _LIBRARIES:
        cc = sqp_code.compiler()
        nlp, opts, _, _ = _local_graph(key)

        def vm_solver():
            with _silenced_stdout():
                return ca.nlpsol("mpc", "sqpmethod", nlp, opts)
        graph = _FINGERPRINTS.get(key) or sqp_code.fingerprint(nlp, opts["hess_lag"])
        _LIBRARIES[key] = None if cc is None else sqp_code.Library(graph, cc, vm_solver)
    return _LIBRARIES[key]


def graph_fingerprint(p: MissionParams) -> str | None:
    """The fingerprint (uav_agent.sqp_code.fingerprint) of ``p``'s graph if this process has
    computed it, for another process of the same code (:func:`adopt_fingerprint`)."""
    lib = _LIBRARIES.get(_graph_key(p))
    return None if lib is None else lib.graph


def adopt_fingerprint(p: MissionParams, graph: str | None) -> None:
    """Take ``graph`` as the fingerprint of ``p``'s graph instead of computing it (40 ms a graph):
    what a campaign's parent computed for its workers, which run its code."""
    if graph:
        _FINGERPRINTS[_graph_key(p)] = graph


def build_sqp_libraries(params, workers: int = 2) -> dict:
    """Compile now the missing libraries of the graphs of missions ``params`` (uav_agent.sqp_code),
    ``workers`` compilers at a time, so that every planner after this finds them (a campaign's or a
    benchmark's set-up).  Returns what was done: ``state`` (``off``, ``no C compiler``, ``built``
    or ``cached``; ``failed`` with the compiler's ``error``), ``graphs``, ``built``, ``compile_s``
    (wall) and ``paths``."""
    import concurrent.futures
    if sqp_codegen_choice() == "off":
        return {"state": "off"}
    libs = {}
    for key in {_graph_key(p) for p in params}:
        lib = _library(key)
        if lib is None:
            return {"state": "no C compiler"}
        libs[lib.path] = lib
    missing = [lib for lib in libs.values() if not lib.ready()]
    t0 = time.perf_counter()
    try:
        with concurrent.futures.ThreadPoolExecutor(max(1, workers)) as ex:
            list(ex.map(lambda lib: lib.build_now(), missing))
    except RuntimeError as exc:
        return {"state": "failed", "error": str(exc)}
    return {"state": "built" if missing else "cached", "graphs": len(libs), "built": len(missing),
            "compile_s": time.perf_counter() - t0, "paths": sorted(str(path) for path in libs)}


def describe_sqp_libraries(info: dict) -> str:
    """One line for what :func:`build_sqp_libraries` did."""
    state = info["state"]
    if state == "off":
        return "SQP derivatives: CasADi VM ($FLEET_SQP_CODEGEN=off)"
    if state == "no C compiler":
        return "SQP derivatives: CasADi VM (no C compiler)"
    if state == "failed":
        return f"SQP derivatives: CasADi VM (the compiler failed: {' '.join(info['error'].split())[:200]})"
    where = str(Path(info["paths"][0]).parent) if info["paths"] else ""
    if state == "built":
        return (f"SQP derivatives: compiled C for {info['graphs']} graph(s), {info['built']} built now in "
                f"{info['compile_s']:.1f} s ({where})")
    return f"SQP derivatives: compiled C for {info['graphs']} graph(s), from this machine's cache ({where})"


def sqp_library(p: MissionParams):
    """The compiled library of ``p``'s graph (:class:`uav_agent.sqp_code.Library`, maybe not built
    yet), or None without a C compiler: what a benchmark or a test builds before it measures."""
    return _library(_graph_key(p))


def _symbolic_rollout(z, state, p: MissionParams) -> tuple:
    """fleet_core.dynamics.rollout of the SX inputs z (2 Hc,) from the SX state (5,): the lists
    (px, py, v, psi, omega) of Hp symbols each."""
    u_list = [(z[2 * k], z[2 * k + 1]) for k in range(p.hc_steps)]
    return rollout([state[j] for j in range(5)], u_list, p.hp_steps, p.dt_s, ca.cos, ca.sin)


def _rollout_rows(p: MissionParams) -> ca.Function:
    """The rollout as an SX function of the inputs z (2 Hc,) and the state (5,), returning the
    (1, Hp) rows PX, PY, V, OM: scalar code, called as one node of the MX graph around it."""
    z, st = ca.SX.sym("u", 2 * p.hc_steps), ca.SX.sym("state", 5)
    px, py, v, _, om = _symbolic_rollout(z, st, p)
    return ca.Function("rollout_rows", [z, st], [ca.horzcat(*c) for c in (px, py, v, om)],
                       dict(sqp_code.FUNCTION_OPTIONS))


@functools.lru_cache(maxsize=8)
def _local_graph(p: MissionParams):
    """The local solve's problem for ``p``: (nlpsol's problem dict, its options, J as a plain
    function of (z, p), J's assembled Hessian).  The graph holds only the parameters of the
    problem's shape and weights; everything that changes per tick (state, map cells,
    neighbours, balance) is a parameter of the solve.

    J and the Hessian's cell part are MX, one node per operation on all 210 cells (or all
    neighbours) at once; the rollout and the rest of the Hessian are SX functions called in it,
    scalar code.  As SX throughout, every cell's every operation was a line of its own: 1 MB
    of straight-line C that ran at the pace its instructions came from memory, three times
    slower in a mission than called in a loop.  Both paths evaluate this one graph (the C of
    uav_agent.sqp_code, or CasADi's VM), so they still answer alike to the bit; against the SX
    graph its sums run in another order, and the quick start's 1200 problems replayed through
    both give commands within 2.7e-9 of each other."""
    w = Weights.from_params(p)
    hp, hc = p.hp_steps, p.hc_steps
    maxn = neighbour_slots(p.n_vehicles)
    layout = param_layout(hp, maxn)
    start, total = param_starts(layout)
    z = ca.MX.sym("u", 2 * hc)
    par = ca.MX.sym("p", total)
    slot = {name: par[start[name]:start[name] + size] for name, size in layout}
    st = slot["state"]
    ex = slot["exit"]
    radius = slot["ball"]
    ref = ca.reshape(slot["ref"], hp, 2)
    c_expl, c_mt, c_mf = ca.vertsplit(slot["balance"])
    v_home = slot["v_home"]
    term = slot["term"]
    mask = slot["mask"].T
    nom = ca.reshape(slot["nominal"], hp, 2)
    oth = ca.reshape(slot["others"], maxn, 2 * hp)
    cells = ca.reshape(slot["cells"], CELL_SLOTS * hp, 3)
    PX, PY, V, OM = _rollout_rows(p)(z, st)
    # eq. 5 (in E plus the barrier, at the reciprocal distance: costs.effective_path), the path's
    # row copied for every neighbour in one read (repmat would be a node per copy on MX)
    spread = np.repeat(np.arange(hp), maxn).tolist()

    def dist_to_others(X, Y):
        return ca.sqrt((ca.reshape(X.T[spread], maxn, hp) - oth[:, :hp]) ** 2
                       + (ca.reshape(Y.T[spread], maxn, hp) - oth[:, hp:]) ** 2)
    pen = collision_penalty(dist_to_others(PX, PY), p, CASADI)
    if p.barrier_weight > 0.0:
        pen = pen + barrier_penalty(dist_to_others(*effective_path(PX, PY, nom[:, 0].T, nom[:, 1].T, p)),
                                    p, CASADI)
    j_coll = w.coll * ca.sum2(ca.sum1(pen) * mask)
    # eq. 7 on slots: CELL_SLOTS cells per step t, each one whose nearest seed point is at
    # step t; since f_expl decreases with distance, max_t f(d_t) is f at the nearest
    # point, which a local move can only shift to a neighbouring step.
    # cell row t * CELL_SLOTS + s belongs to step t; each lag reads the path there in one node
    step = np.arange(CELL_SLOTS * hp) // CELL_SLOTS
    path_x, path_y = PX.T, PY.T
    q = None
    for lag in (-1, 0, 1):
        at = np.clip(step + lag, 0, hp - 1).tolist()
        ql = (path_x[at] - cells[:, 0]) ** 2 + (path_y[at] - cells[:, 1]) ** 2 + 1e-9
        q = ql if q is None else ca.fmin(q, ql)
    # f_expl falls with distance, so the best of the three lags is f at the nearest one:
    # one root and one cosine per cell instead of three (a third of the graph, same values)
    best = ca.fmax(cells[:, 2], f_expl(ca.sqrt(q), p.r_max, CASADI))
    j_expl = -w.expl * c_expl * ca.sum1(best - cells[:, 2])
    # eq. 8-9
    steps = ca.DM(np.arange(1, hp + 1)).T
    j_mv = w.mv * ca.sum2((V - speed_reference(c_expl, p, v_home)) ** 2 * mask)
    j_mom = w.momega * ca.sum2(OM**2 * mask)
    j_mt = w.mt * c_mt * ca.sum2(smooth_norm(PX - ref[:, 0].T, PY - ref[:, 1].T, CASADI) * mask / steps)
    pxf = ca.dot(PX.T, term)
    pyf = ca.dot(PY.T, term)
    j_mf = w.mf * c_mf * ball_distance(pxf - ex[0], pyf - ex[1], radius, CASADI)
    trk = ca.reshape(slot["track"], hp, 2)
    j_track = slot["track_w"] * ca.sum2(((PX - trk[:, 0].T) ** 2 + (PY - trk[:, 1].T) ** 2) * mask)
    J = j_coll + j_expl + j_mv + j_mom + j_mt + j_mf + j_track
    # cumulative speed / turn-rate changes, bounded per call (eq. 3)
    g = []
    for k in range(hc):
        g.append(p.dt_s * ca.sum1(z[0:2 * (k + 1):2]))
        g.append(p.dt_s * ca.sum1(z[1:2 * (k + 1):2]))
    quiet = {"print_header": False, "print_iteration": False, "print_status": False,
             "print_time": False, "error_on_fail": False}
    # DAQP (a dual active-set method for small dense QPs) solves these 4-variable QPs in ~4.5 us,
    # qpOASES took ~19, QRQP ~500 (measured).  Its answers are qpOASES's to its tolerances: on the
    # quick start's 1200 problems the commands moved by 7.8e-8 at most, and seven missions of
    # five configurations flew to the same outcomes with the same number of refined ticks
    # calc_lam_p: the parameters' multipliers are never read, and computing them cost 0.14 ms
    # of the 1 ms a call takes (measured)
    opts = dict(quiet, qpsol="daqp", max_iter=MAX_SQP_ITER, convexify_strategy="eigen-clip",
                qpsol_options={"error_on_fail": False}, calc_lam_p=False,
                # nlp_grad (the Lagrangian's gradient, for multipliers nobody reads) was most of
                # the 23-30 ms a solver took to build
                no_nlp_grad=True)
    # the same objective as a plain function, to check it against the numpy evaluator
    local_objective = ca.Function("local_objective", [z, par], [J])
    # its Hessian from per-point pieces (uav_agent.hessian), a third of the instructions of
    # CasADi's own.  Both kernels use it: the SQP stops after 3 iterations, and round-off
    # differences between two Hessians grew to 3e-3 in a few commands (measured), while with
    # the same Hessian the kernels' commands are equal.  The cells' part is MX
    # (hessian.cell_blocks); the rest (neighbours, exit terms, the rollout's derivatives) is SX,
    # handed those five columns: as MX too it ran 2x slower called in a loop (measured)
    zs, pars = ca.SX.sym("u", 2 * hc), ca.SX.sym("p", total)
    slot_sx = {name: pars[start[name]:start[name] + size] for name, size in layout}
    path = _symbolic_rollout(zs, slot_sx["state"], p)
    given = ca.SX.sym("cells", hp, 5)
    rest = ca.Function("hessian_rest", [zs, pars, given],
                       [lagrangian_hessian(zs, slot_sx, path, p, w, maxn, ca.horzsplit(given))],
                       dict(sqp_code.FUNCTION_OPTIONS))
    H = rest(z, par, ca.horzcat(*cell_blocks(slot, PX.T, PY.T, p, w, CELL_SLOTS)))
    objective_hessian = ca.Function("objective_hessian", [z, par], [H])
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", len(g))
    opts["hess_lag"] = ca.Function(sqp_code.HESS_LAG_NAME, [z, par, lam_f, lam_g], [lam_f * H],
                                   ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    return {"x": z, "p": par, "f": J, "g": ca.vertcat(*g)}, opts, local_objective, objective_hessian


class SqpCall:
    """One call of the local solve through CasADi's copy-free buffer interface.

    ``Function.buffer()`` (CasADi issue #2433) evaluates on numpy memory in place: the keyword
    call converts six arguments to DM and six results back, 0.2 of its 0.77 ms (measured on
    the quick-start mission's problems, calibration 15 ms), and the buffer returns what the
    keyword call does (the same bits, from a solver with the same history of solves).  The box
    bounds on the input changes are constant; the cumulative-change bounds (eq. 3) move with the
    state.
    """

    def __init__(self, lender: LentSolver, p: MissionParams):
        self.p = p
        self._lender = lender             # its solver outlives this buffer's memory
        solver = lender.solver
        self._buf, self._eval = lender.lend()
        self._in = {name: i for i, name in enumerate(solver.name_in())}
        self._out = [np.zeros(solver.size1_out(i) * solver.size2_out(i)) for i in range(solver.n_out())]
        self._x = self._out[solver.name_out().index("x")]
        for i, res in enumerate(self._out):
            self._buf.set_res(i, memoryview(res))
        lim = np.tile([p.dv_max, p.domega_max], p.hc_steps)
        self._lbg, self._ubg = np.zeros(2 * p.hc_steps), np.zeros(2 * p.hc_steps)
        # the buffer keeps pointers: every array it reads lives as long as this object
        self._fixed = {"lbx": -lim, "ubx": lim, "lam_x0": np.zeros(lim.size), "lam_g0": np.zeros(lim.size),
                       "lbg": self._lbg, "ubg": self._ubg}
        for name, arr in self._fixed.items():
            self._buf.set_arg(self._in[name], memoryview(arr))

    def __call__(self, u0: np.ndarray, par: np.ndarray, state: np.ndarray) -> np.ndarray | None:
        """The SQP's answer (2 Hc,) from ``u0`` (Hc, 2) with parameters ``par``; None when
        CasADi reports a failed evaluation."""
        p = self.p
        self._lbg[0::2] = p.v_min - state[2]
        self._lbg[1::2] = -p.omega_max - state[4]
        self._ubg[0::2] = p.v_max - state[2]
        self._ubg[1::2] = p.omega_max - state[4]
        x0 = np.ascontiguousarray(u0, dtype=float).ravel()
        par = np.ascontiguousarray(par, dtype=float)
        self._buf.set_arg(self._in["x0"], memoryview(x0))
        self._buf.set_arg(self._in["p"], memoryview(par))
        self._eval()
        if self._buf.ret() != 0:
            return None
        return self._x.copy()

    def counters(self) -> dict[str, float]:
        """CasADi's counters of this buffer's memory since it was lent, over all its solves:
        ``n_call_<f>`` and ``t_proc_<f>`` (CPU s) for sqpmethod's functions (nlp_jac_fg,
        nlp_hess_l, nlp_fg, QP, linesearch, convexify)."""
        return {k: float(v) for k, v in self._buf.stats().items() if k.startswith(("n_call_", "t_proc_"))}


def _numpy_scorer(prob: Problem, p: MissionParams, w: Weights, terms: TickTerms | None = None):
    """The reference path's scorer for one problem (uav_agent.kernel.prepare's counterpart);
    costs.evaluate makes its own ``terms``, as the oracle it is."""
    return lambda u, with_parts=False: evaluate(u, prob, p, w, with_parts)


@dataclass
class Solution:
    u: np.ndarray                 # (Hc, 2) inputs; u[0] is applied
    states: np.ndarray            # (Hp + 1, 5) predicted states, current one first
    cost: float
    coarse_cost: float
    refined: bool                 # the local solve improved on the coarse search
    solve_ms: float              # wall time of the solve
    solve_cpu_ms: float          # CPU time of this thread (what the solve costs, free of contention)
    parts: dict = field(default_factory=dict)


class MpcPlanner:
    """One vehicle's MPC (paper §2.3): minimise eq. 12 over U in U^Hc."""

    def __init__(self, p: MissionParams, kernel: str | None = None, codegen: str | None = None):
        """``kernel``: ``numba`` (uav_agent.kernel) or ``numpy`` (costs.evaluate, the reference)
        scores the candidates; default ``$FLEET_KERNEL`` (fleet_cli.ros_env.kernel_choice).
        ``codegen``: ``auto`` (the numba kernel's SQP evaluates its derivatives as the compiled C
        of uav_agent.sqp_code once this machine has it) or ``off``; default
        ``$FLEET_SQP_CODEGEN``.  The numpy path always stays on CasADi's virtual machine."""
        self.p = p
        self.w = Weights.from_params(p)
        self.kernel = kernel_choice() if kernel is None else kernel
        self.neighbours = neighbour_slots(p.n_vehicles)
        self.layout = param_layout(p.hp_steps, self.neighbours)
        self._compiled_params = None
        if self.kernel == "numba":
            from . import kernel as compiled
            self._prepare, self._candidates, self._project, self._tick_terms = \
                compiled.prepare, compiled.candidates, compiled.project_feasible, compiled.tick_terms
            start, size = param_starts(self.layout)
            if set(start) != set(compiled.LOCAL_SLOTS):      # every slot written, none left as garbage
                raise AssertionError(f"the kernel writes {compiled.LOCAL_SLOTS}, the layout has {tuple(start)}")
            offsets = np.array([start[name] for name in compiled.LOCAL_SLOTS], dtype=np.int64)
            self._compiled_params = functools.partial(
                compiled.local_params, p=p, w=self.w, offsets=offsets, size=size, slots=CELL_SLOTS,
                max_neighbours=self.neighbours, far=_FAR)
        elif self.kernel == "numpy":
            self._prepare, self._candidates, self._project, self._tick_terms = \
                _numpy_scorer, candidates, project_feasible, tick_terms
        else:
            raise ValueError(f"kernel {self.kernel!r}: expected numba or numpy")
        self._prev_u: np.ndarray | None = None
        self._solver = None
        self.sqp_code = "none"                 # no local solve (mpc_refine off)
        with _silenced_stdout():
            if p.mpc_refine:
                lender, self.local_objective, self.objective_hessian, self.sqp_code = lent_solver(
                    p, compiled=self.kernel == "numba" and (codegen or sqp_codegen_choice()) == "auto")
                self._solver = lender.solver
                self._sqp = SqpCall(lender, p)
            self._warm_up()

    def _warm_up(self) -> None:
        """One throw-away solve, so that first-call costs do not land on tick 0."""
        from .weighting import Balance
        p = self.p
        state = np.array([0.5 * p.field_size_m, 0.5 * p.field_size_m, p.v_opt, 0.0, 0.0])
        n = cells_per_side(p.field_size_m, p.d_grid)
        prob = Problem(state, state[:2] + 10.0, np.zeros((0, p.hp_steps, 2)), np.zeros((n, n)),
                       p.duration_s, Balance(1.0, 1.0, 1.0))
        self.solve(prob)
        self._prev_u = None

    # -- local solve ---------------------------------------------------------------------
    def _local_params(self, prob: Problem, seed_px: np.ndarray, seed_py: np.ndarray,
                      terms: TickTerms | None = None) -> np.ndarray:
        """The local solve's parameter vector (param_layout) for the seed path (seed_px, seed_py):
        the kernel's (uav_agent.kernel.local_params) or, on the numpy path, this reference."""
        p = self.p
        hp = p.hp_steps
        terms = self._tick_terms(prob, p) if terms is None else terms
        if self._compiled_params is not None:
            return self._compiled_params(prob, seed_px, seed_py, terms)
        ref = terms.ref
        term = np.zeros(hp)
        term[terms.k_term - 1] = 1.0
        mask = terms.mask
        oth = np.full((self.neighbours, 2 * hp), _FAR)
        nominal = np.zeros((hp, 2)) if prob.nominal is None else np.asarray(prob.nominal, float)
        if prob.others.shape[0]:
            dmin = np.hypot(prob.others[:, :, 0] - seed_px, prob.others[:, :, 1] - seed_py).min(axis=1)
            if p.barrier_weight > 0.0:
                ex, ey = effective_path(seed_px, seed_py, *prob.nominal_xy, p)
                dmin = np.minimum(dmin, np.hypot(prob.others[:, :, 0] - ex, prob.others[:, :, 1] - ey).min(axis=1))
            near = np.argsort(dmin, kind="stable")[:self.neighbours]     # equal distances: the first listed
            near = near[dmin[near] < p.d_safe + 2 * p.v_max * p.hc_steps * p.dt_s * hp]
            oth[:near.size, :hp] = prob.others[near, :, 0]
            oth[:near.size, hp:] = prob.others[near, :, 1]
        slots = CELL_SLOTS
        cells = np.zeros((slots * hp, 3))
        cells[:, 0] = cells[:, 1] = -_FAR
        cells[:, 2] = 1.0
        if prob.balance.c_expl > 0.0:
            k_end = int(mask.sum())          # steps after T_end explore nothing
            seed_px, seed_py = seed_px[:k_end], seed_py[:k_end]
            select_cells(prob.grid, seed_px, seed_py, p, cells)
        b = prob.balance
        ball = p.exit_ball_radius_m if prob.ball is None else prob.ball
        v_home = terms.v_home
        return pack_params(self.layout, {          # matrices column-major (.T), as CasADi reshapes
            "state": prob.state, "exit": prob.exit_xy, "ball": ball, "ref": ref.T,
            "balance": [b.c_expl, b.c_mt, prob.pull * b.c_mf], "v_home": p.v_opt if v_home is None else v_home,
            "term": term, "mask": mask, "nominal": nominal.T, "others": oth.T, "cells": cells.T,
            "track": np.zeros((hp, 2)).T if prob.track is None else np.asarray(prob.track, float).T,
            "track_w": 0.0 if prob.track is None else self.w.track * b.c_expl})

    def _refine(self, prob: Problem, u0: np.ndarray, seed_px, seed_py, terms: TickTerms) -> np.ndarray | None:
        p = self.p
        z = self._sqp(u0, self._local_params(prob, seed_px, seed_py, terms), prob.state)
        if z is None or not np.all(np.isfinite(z)):
            return None
        return self._project(z.reshape(p.hc_steps, 2), prob.state, p)

    # -- public --------------------------------------------------------------------------
    def sqp_counters(self) -> dict[str, float]:
        """The local solve's CasADi counters since this planner was made, its warm-up solve
        included (:meth:`SqpCall.counters`); empty without a local solve."""
        return self._sqp.counters() if self._solver is not None else {}

    def solve(self, prob: Problem) -> Solution:
        """Best inputs for this tick, with the predicted trajectory to publish."""
        t0 = time.perf_counter()
        c0 = time.thread_time()
        p = self.p
        cands = self._candidates(prob.state, p, self._prev_u)
        terms = self._tick_terms(prob, p)
        score = self._prepare(prob, p, self.w, terms)
        costs, parts = score(cands, with_parts=True)
        best = int(np.argmin(costs))
        u_best = cands[best]
        coarse = float(costs[best])
        cost = coarse
        refined = False
        fin, row = parts, best                  # the answer's parts: row ``row`` of ``fin``
        if self._solver is not None:
            try:
                u_ref = self._refine(prob, u_best, parts["px"][best], parts["py"][best], terms)
            except RuntimeError:
                u_ref = None
            if u_ref is not None:
                c_ref, parts_ref = score(u_ref[None], with_parts=True)
                if float(c_ref[0]) < cost - 1e-12:
                    u_best, cost, refined, fin, row = u_ref, float(c_ref[0]), True, parts_ref, 0
        self._prev_u = u_best
        states = np.empty((p.hp_steps + 1, 5))
        states[0] = prob.state
        for j, key in enumerate(("px", "py", "v", "psi", "omega")):
            states[1:, j] = fin[key][row]
        parts_out = {k: float(fin[k][row]) for k in ("coll", "expl", "mv", "momega", "mt", "mf", "track")}
        return Solution(u_best, states, cost, coarse, refined,
                        1000.0 * (time.perf_counter() - t0), 1000.0 * (time.thread_time() - c0), parts_out)
