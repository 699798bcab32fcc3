"""Performance figures: MPC solve times, a mission's wall time and memory, a scaling sweep.

    python scripts/bench_perf.py --out runs/perf.json          # everything (minutes; n = 64 dominates)
    python scripts/bench_perf.py --skip-fleet --sizes 4,8 --scaling-duration 30   # a quick look
    fleet-bench --skip-scaling                                 # the same tool, as an entry point

It prints, and writes as JSON with ``--out``:

1. **fleet** (``--skip-fleet`` leaves it out): one ``--duration`` s (300), ``--n`` (4) vehicle
   mission through ``scripts/run_fleet.py --quiet`` (node processes over DDS, the agents grouped
   as by default), run as a subprocess and timed from outside (interpreter start-up, node start-up and discovery, the
   mission, stopping, the figure).  Also reported: the summary's ``wall_s`` (from the first
   node's launch to the simulator's exit, so it includes node start-up and discovery) and the
   mission loop alone (tick 0 to the last tick, from the simulator's log lines).  While it runs
   ``/proc/<pid>/status`` of every child of run_fleet is polled every 0.1 s: ``VmHWM`` (peak
   resident memory) and CPU time, the last values before each exits, per node (named from its
   command line: fleet_sim, exit_allocator, uav_agent_<i>).  The per-vehicle-step MPC solve
   times (median, p95, p99; wall and CPU time of the solving thread) come from the agents'
   ``agent_<i>.json``; the mission is flown a second time through run_fleet.py with
   ``FLEET_KERNEL=numpy`` (every agent on the numpy reference path), and the two kernels' solve
   times are printed side by side with the ratio of their CPU medians: what a vehicle's solve
   costs inside a mission, its caches shared with rclpy, Fast DDS and the other processes (its
   plans differ from the kernel's mission by round-off, docs/performance.md).  The same mission is
   then flown in-process
   (``fleet_launch.inprocess.run_inprocess``: the same nodes on one executor, so solves are
   serialised), in a fresh process whose peak memory is the whole fleet's, and once more with
   every agent's answer replayed from that mission instead of solved: the same messages with no
   planning, so its loop is what the nodes and the middleware cost by themselves.  Printed with
   them: the loop against the agents' total solve CPU (through run_fleet.py spread over the
   cores, in-process as it is), and the middleware alone (``fleet_launch.msg_floor``: the tick's
   messages in lockstep with no work, in one process and across run_fleet.py's processes)
   against what each loop target leaves per tick besides the solves.  Last, the mission once
   more through run_fleet.py with its node
   processes traced (``fleet_launch.tick_trace``): a tick's wall time link by link, from the
   simulator sending it through the agents' solves to the simulator stepping the world.
2. **micro**: ``uav_agent.core.AgentCore`` planning alone on one core (the process pinned to one
   CPU): every vehicle of a recorded mission re-plans every tick from the recorded states, its
   peers' recorded predicted paths of the tick before (rounded to the millimetre in
   agent_<i>.json) and the map replayed from the recorded positions, exactly the inputs its
   node had.  With each kernel's solve times: CasADi's counters of its SQP per solve (calls and
   CPU time of the Jacobian, the Hessian, the objective and constraints, the QPs) and the time one
   solver takes to build.  The recorded mission is the fleet mission above, or with
   ``--skip-fleet`` the first mission of the scaling sweep.  Solve times there are free of the
   other nodes' contention (but not of other users of the machine: the CPU time is the robust
   figure).
3. **scaling** (``--skip-scaling``; ``--scaling-mode`` picks one or both kinds).  Through
   ``run_fleet.py`` (its own processes, the agents grouped by ``--agents-per-process auto``): each
   agent process's CPU time per tick once running (all its threads: rclpy, DDS and the solve,
   from ``agent_<i>.json``) divided by its agents, what one vehicle costs per step, and the
   real-time factor; the n agents share this machine's cores, so the real-time factor falls
   with n while the per-vehicle cost should not.
   In-process (one executor for the whole fleet): missions of n = ``--sizes`` vehicles (4, 8, 16,
   32, 64) with n exits on a field of side 78 sqrt(n / 4) m (the paper's density, 4 vehicles on
   78 m), ``--scaling-duration`` s each (60: long enough for every per-tick cost to settle,
   short enough for the whole sweep to take minutes, not hours, at n = 64).  For each:
   per-vehicle-step cost = mission-loop wall seconds / (n ticks), the agents' median solve
   time, the real-time factor = mission seconds / loop wall seconds, and the process's peak
   memory.  The loop excludes start-up (discovery grows with n); the wall time with start-up is
   listed too.

Every in-process mission runs in a fresh ``spawn`` process (rclpy and fork do not mix) on ROS
domain ``--domain-id`` (default $ROS_DOMAIN_ID, else 212: clear of the 1-200 the test suite draws from); the run_fleet mission too, one after
the other.  BLAS thread pools are held to one thread, as run_fleet.py does for its nodes.
A bad argument exits 2 with one line.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a Ctrl-C while importing is one line, not a traceback

# isort: split

import argparse
import json
import math
import os
import platform
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

from fleet_cli.ros_env import keep_dds_local, single_threaded_blas

single_threaded_blas()         # before numpy loads; inherited by every child
keep_dds_local()

from fleet_cli.args import OneLineParser, fail, prog_name, writable_file  # noqa: E402
from fleet_cli.ros_env import check_domain, check_domain_range, environ_set, rmw_choice  # noqa: E402
from fleet_core.metrics import percentiles  # noqa: E402
from fleet_results.solve_times import agent_solve_times  # noqa: E402
from fleet_sim.records import loop_stamps  # noqa: E402
from uav_msgs_py import topics

from . import msg_floor, tick_trace  # noqa: E402
from .calibrate import calibration, calibration_line, python_loop_ms_per_cpu  # noqa: E402
from .procfs import run_fleet_measured  # noqa: E402

PROG, ENTRY_POINT = "bench_perf.py", "fleet-bench"


def parse_sizes(text: str) -> list[int]:
    try:
        sizes = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected whole numbers separated by commas") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: every size must be at least 1")
    return sizes


def parse_args(argv):
    ap = OneLineParser(prog=prog_name(PROG, ENTRY_POINT), description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=4, help="vehicles of the fleet mission (default 4)")
    ap.add_argument("--duration", type=float, default=300.0, help="fleet mission time in s (default 300)")
    ap.add_argument("--seed", type=int, default=1, help="scenario seed of every mission (default 1)")
    ap.add_argument("--config", default="C", help="configuration of every mission (default C)")
    ap.add_argument("--sizes", type=parse_sizes, default=[4, 8, 16, 32, 64],
                    help="fleet sizes of the scaling sweep (default 4,8,16,32,64)")
    ap.add_argument("--scaling-duration", type=float, default=60.0,
                    help="mission time of each scaling mission in s (default 60)")
    ap.add_argument("--scaling-mode", choices=("both", "processes", "inprocess"), default="both",
                    help="scaling missions through run_fleet.py (node processes, agents grouped as "
                         "run_fleet.py does by default), in-process (one executor for the whole fleet), "
                         "or both (default)")
    ap.add_argument("--skip-fleet", action="store_true", help="no run_fleet / in-process fleet mission")
    ap.add_argument("--skip-scaling", action="store_true", help="no scaling sweep")
    ap.add_argument("--skip-micro", action="store_true", help="no single-core planning microbenchmark")
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS domain of every mission (default $ROS_DOMAIN_ID, else 212: clear of the 1-200 the test suite draws from)")
    ap.add_argument("--out", default=None, metavar="FILE.json", help="also write the figures as JSON")
    ap.add_argument("--runs-dir", default=None, metavar="DIR",
                    help="keep the missions' files here (default: a temporary directory, removed at the end)")
    return ap.parse_args(argv)


def check_args(a) -> dict:
    """Validated missions (MissionParams) of the run; ValueError names the bad value."""
    from fleet_core.params import MissionParams
    from fleet_sim.scenario import make_scenario
    rmw_choice()
    env_domain = check_domain(os.environ.get("ROS_DOMAIN_ID"))
    domain = a.domain_id if a.domain_id is not None else (212 if env_domain is None else env_domain)
    check_domain_range(domain, 1)
    out = {"domain": domain, "fleet": None, "scaling": []}
    if not a.skip_fleet:
        out["fleet"] = MissionParams(n_vehicles=a.n, duration_s=a.duration, seed=a.seed, config=a.config)
        make_scenario(out["fleet"])
    if not a.skip_scaling:
        for n in a.sizes:
            p = MissionParams(n_vehicles=n, n_exits=n, field_size_m=round(78.0 * math.sqrt(n / 4.0), 6),
                              duration_s=a.scaling_duration, seed=a.seed, config=a.config)
            make_scenario(p)
            out["scaling"].append(p)
    if a.out:
        writable_file(a.out, "--out")
    return out


def loop_seconds_from_log(path: Path) -> float | None:
    """Seconds from tick 0 to the end, from the simulator's log lines (None if not found)."""
    stamps = loop_stamps(path)
    return None if stamps is None else stamps[1] - stamps[0]


def agent_cpu_per_tick_ms(out_dir: Path) -> list[float]:
    """Each agent's share of its process's CPU time per tick once running (all its threads:
    rclpy, DDS, the solves), from the ``loop_cpu`` of agent_<i>.json (FleetNode.loop_cpu, tick 0
    heard to the last tick heard): what one vehicle's computer pays per step."""
    out = []
    for f in sorted(out_dir.glob("agent_*.json")):
        stats = json.loads(f.read_text())
        rec = stats.get("loop_cpu")
        ticks = rec["last_tick"] - rec["first_tick"] if rec else 0
        if ticks > 0:
            # a process that runs K agents spends its CPU on all K: this vehicle's share
            out.append(1000.0 * rec["process_cpu_s"] / ticks / stats.get("process_agents", 1))
    return out


def fleet_loop_cpu(out_dir: Path) -> dict | None:
    """The fleet's CPU over the mission loop, added up from the ``loop_cpu`` records its nodes
    write (summary.json, exit_allocator.json, agent_<i>.json: FleetNode.loop_cpu), each process
    once (the agents of a group, or every node in-process, report the same process).

    Returns ``{"processes": [{"nodes", "cpu_s", "ticks"}], "cpu_s", "ticks"}`` (``ticks``: the
    longest span of ticks a process was counted over), or None without the simulator's record.
    """
    summary = out_dir / "summary.json"
    sim = json.loads(summary.read_text()).get("loop_cpu") if summary.exists() else None
    if sim is None:
        return None
    records = [(topics.SIM_NODE, sim)]
    allocator = out_dir / "exit_allocator.json"
    if allocator.exists():
        records.append((topics.ALLOCATOR_NODE, json.loads(allocator.read_text()).get("loop_cpu")))
    agents = {int(f.stem.split("_")[1]): f for f in out_dir.glob("agent_*.json")}
    records += [(topics.agent_node_name(i), json.loads(agents[i].read_text()).get("loop_cpu")) for i in sorted(agents)]
    procs: dict[tuple, dict] = {}
    for name, rec in records:
        if rec is None:
            continue
        got = procs.setdefault((rec["host"], rec["pid"]), {"nodes": [], "cpu_s": 0.0, "ticks": 0})
        got["nodes"].append(name)
        # the nodes of one process read its clock at their own ticks: the widest span counts
        if rec["last_tick"] - rec["first_tick"] >= got["ticks"]:
            got["cpu_s"], got["ticks"] = rec["process_cpu_s"], rec["last_tick"] - rec["first_tick"]
    listed = list(procs.values())
    return {"processes": listed, "cpu_s": sum(q["cpu_s"] for q in listed),
            "ticks": max(q["ticks"] for q in listed)}


# -- children (spawned) ------------------------------------------------------------------------

def inprocess_child(values: dict, out_dir: str, domain: int, plans: str = "", replay: bool = False) -> dict:
    """Fly one mission in-process (in a fresh spawned process); times, solves and peak memory.

    The loop time runs from the simulator leaving start-up (tick 0 published) to the mission's
    end, seen between executor spins; agent_<i>.json files are written as the nodes would, so
    the mission can be replayed by :func:`micro_child`.  With ``plans`` (a file), every answer
    of ``AgentCore.plan`` is recorded there, or with ``replay`` read back from it instead of
    solving: the same mission, message for message, with no planning at all, whose loop is what
    the nodes and the middleware cost by themselves.
    """
    import pickle
    import resource
    if out_dir:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        log = open(Path(out_dir) / "nodes.log", "w", buffering=1)
        os.dup2(log.fileno(), 1)          # the nodes' log lines would bury the report
        os.dup2(log.fileno(), 2)

    from fleet_core.params import MissionParams
    from uav_agent.core import AgentCore
    from .inprocess import run_inprocess
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    answers: dict = pickle.loads(Path(plans).read_bytes()) if replay else {}
    if plans:
        solve = AgentCore.plan

        def plan(core, tick, *args, **kwargs):
            if replay:
                return answers[(core.vehicle, tick)]
            answers[(core.vehicle, tick)] = sol = solve(core, tick, *args, **kwargs)
            return sol
        AgentCore.plan = plan            # this spawned process only
    p = MissionParams(**values)
    marks: dict[str, float] = {}

    def during(fleet):
        if "run" not in marks and fleet.sim.phase != "startup":
            marks["run"] = time.monotonic()
        if "end" not in marks and fleet.sim.done:
            marks["end"] = time.monotonic()

    def inspect(_sim, _allocator, agents):
        if out_dir:
            for a in agents:
                (Path(out_dir) / f"agent_{a.i}.json").write_text(json.dumps(a.stats()))

    # a generous wall limit: n = 64 on a slow machine must be measured, not cut short
    s = run_inprocess(p, out_dir, domain_id=domain, wall_timeout_s=3600.0, during=during, inspect=inspect)
    loop = marks["end"] - marks["run"] if "run" in marks and "end" in marks else None
    if plans and not replay:
        Path(plans).write_bytes(pickle.dumps(answers))
    return {"ticks": s["ticks"], "interrupted": s["interrupted"], "wall_s": s["wall_s"], "loop_s": loop,
            "solve_ms": s["solve_ms"], "solve_cpu_ms": s["solve_cpu_ms"], "expl_pct": s["expl_pct"],
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "lost_vehicles": len(s["lost_vehicles"])}


# what the micro benchmark replays with: (name, scoring kernel, SQP derivatives) -- the numpy
# reference path, the kernel path as configured ($FLEET_SQP_CODEGEN), and the kernel path on
# CasADi's virtual machine (what the compiled derivatives gain; left out when they are off)
MICRO_VARIANTS = (("numpy", "numpy", "off"), ("numba", "numba", None), ("numba-vm", "numba", "off"))


def micro_child(mission_dir: str, variants: tuple = MICRO_VARIANTS) -> dict:
    """Re-plan every tick of every vehicle of a recorded mission with AgentCore, on one CPU, once
    per variant (name, kernel, codegen of uav_agent.mpc.MpcPlanner): each vehicle has one core
    per variant, fed the same inputs, and every tick the variants take turns to go first, so all
    see the same machine.

    Per variant: the solve times, what evaluated the SQP's derivatives, CasADi's counters of its
    SQP per solve (calls and CPU us of sqpmethod's functions, warm-up solves included), the time
    to build one SQP solver, and how many replayed commands equal the recorded ones (1e-6);
    across variants: the largest difference between their commands on any vehicle-step.
    """
    import numpy as np

    from fleet_core.params import MissionParams
    from fleet_sim.records import read_trajectories
    from uav_agent.core import AgentCore, predict_from_path, predict_from_state

    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    d = Path(mission_dir)
    summary = json.loads((d / "summary.json").read_text())
    p = MissionParams(**summary["params"])
    exits = np.array([[e["x"], e["y"]] for e in summary["exits"]])
    cols = read_trajectories(d / "trajectories.csv")
    ticks = cols["tick"].astype(int)
    veh = cols["vehicle"].astype(int)
    state = {(int(k), int(i)): np.array([cols[c][r] for c in ("x", "y", "v", "psi", "omega")])
             for r, (k, i) in enumerate(zip(ticks, veh))}
    u_rec = {(int(k), int(i)): (cols["u_v"][r], cols["u_omega"][r]) for r, (k, i) in enumerate(zip(ticks, veh))}
    exit_at = {(int(k), int(i)): int(cols["exit"][r]) for r, (k, i) in enumerate(zip(ticks, veh))}
    live = {}
    for k, i in zip(ticks, veh):
        live.setdefault(int(k), []).append(int(i))
    plans = {}
    for f in d.glob("agent_*.json"):
        st = json.loads(f.read_text())
        plans[st["vehicle"]] = {int(k): np.array(xy) for k, xy in st["plans"]}
    n_ticks = min(int(summary["ticks"]), p.n_ticks)
    hp = p.hp_steps
    solved, worst = 0, 0.0
    for i in range(p.n_vehicles):
        cores = {name: AgentCore(p, i, kernel=k, codegen=c) for name, k, c in variants}
        if i == 0:
            if "numba" in cores and cores["numba"].planner.sqp_code != "c":
                variants = tuple(v for v in variants if v[0] != "numba-vm")      # the same as "numba"
                cores.pop("numba-vm", None)
            kernels = tuple(v[0] for v in variants)
            out = {k: {"solve_ms": [], "solve_cpu_ms": [], "commands_reproduced": 0,
                       "sqp_code": cores[k].planner.sqp_code, "sqp_counters": {}, "sqp_solves": 0,
                       "sqp_build_ms": _solver_build_ms(p, cores[k].planner.sqp_code)} for k in kernels}
        start = np.array([state[(0, j)][:2] for j in live[0]])
        for core in cores.values():
            core.set_fleet_start(start, exits)
        for k in range(n_ticks):
            if (k, i) not in state:
                break
            peers = [j for j in live[k] if j != i]
            deltas = []
            if k > 0:
                for j in live[k - 1]:
                    if j != i:
                        deltas.append(cores[kernels[0]].grid.observe(state[(k - 1, j)][None, :2]))
            for core in cores.values():
                for delta in deltas:
                    core.merge(*delta)
                core.observe(state[(k, i)])
            others, pos_now = [], {}
            for j in peers:
                path = plans.get(j, {}).get(k - 1)
                if path is not None and len(path) >= 2:
                    others.append(predict_from_path(k - 1, path, k, hp))
                    pos_now[j] = path[1]
                else:
                    others.append(predict_from_state(state[(k, j)] if k == 0 else state[(k - 1, j)], p))
                    pos_now[j] = state[(k, j)][:2] if k == 0 else None
            e = exit_at[(k, i)]
            if e < 0:
                continue
            mates = sorted(j for j in live[k] if exit_at.get((k, j)) == e)
            positions = [state[(k, i)][:2] if j == i else pos_now.get(j) for j in mates]
            others = np.array(others).reshape(-1, hp, 2)
            order = kernels[k % len(kernels):] + kernels[:k % len(kernels)]
            u0 = {}
            for name in order:
                core = cores[name]
                target, shared, loiter = core.shelter_target(k, e, exits[e], mates, positions)
                u0[name] = core.plan(k, state[(k, i)], others, target, shared, loiter).u[0]
                out[name]["commands_reproduced"] += int(np.allclose(u0[name], u_rec[(k, i)], atol=1e-6))
            solved += 1
            worst = max([worst] + [float(np.abs(u0[a] - u0[kernels[0]]).max()) for a in kernels])
        for name, core in cores.items():
            out[name]["solve_ms"] += core.solve_ms
            out[name]["solve_cpu_ms"] += core.solve_cpu_ms
            counters = core.planner.sqp_counters()
            if counters:
                out[name]["sqp_solves"] += len(core.solve_ms) + 1           # and its warm-up
                for key, value in counters.items():
                    out[name]["sqp_counters"][key] = out[name]["sqp_counters"].get(key, 0.0) + value
    return {"cpu": cpu, "vehicle_steps": solved, "kernels": out, "max_command_difference": worst}


def _solver_build_ms(p, sqp_code: str, repeat: int = 5) -> float | None:
    """Median ms to build one SQP solver of ``p``'s graph as the planner has it (``c``: on the
    compiled library; ``vm``), or None without a local solve; once per process and graph
    (uav_agent.mpc.LentSolver)."""
    from uav_agent.mpc import local_solver
    if sqp_code == "none":
        return None
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        local_solver(p, compiled=sqp_code == "c")
        times.append(1000.0 * (time.perf_counter() - t0))
    return float(sorted(times)[len(times) // 2])


# sqpmethod's functions, as CasADi counts them, in the order bench_perf prints them
SQP_PARTS = (("nlp_jac_fg", "jac"), ("nlp_hess_l", "hess"), ("nlp_fg", "f,g"), ("QP", "QP"))


def sqp_per_solve(kernel: dict) -> dict:
    """{function: (calls, CPU us)} per solve from micro_child's counters for one variant."""
    n, c = kernel.get("sqp_solves", 0), kernel.get("sqp_counters", {})
    if not n:
        return {}
    return {f: (c.get(f"n_call_{f}", 0.0) / n, 1e6 * c.get(f"t_proc_{f}", 0.0) / n) for f, _ in SQP_PARTS}


SQP_CODE = {"c": "compiled C", "vm": "CasADi VM", "none": "none"}


def sqp_child(values: dict) -> dict:
    """The compiled SQP derivatives of the missions' graph (uav_agent.mpc.build_sqp_libraries),
    built now when missing, so that every planner of the benchmark finds them."""
    from fleet_core.params import MissionParams
    from uav_agent.mpc import build_sqp_libraries
    return build_sqp_libraries([MissionParams(**values)])


def in_child(fn, *args, env: dict | None = None):
    """Run ``fn(*args)`` in a fresh spawned process and return its result; ``env``: variables
    the child starts with besides this process's (read before its first line runs, as glibc's
    allocator reads its own)."""
    import concurrent.futures
    import multiprocessing as mp
    ex = concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"))
    try:
        with environ_set(env or {}):
            job = ex.submit(fn, *args)          # the worker is spawned here, with that environment
        return job.result()
    except BaseException:
        # stopped (SIGTERM, Ctrl-C): the pool would otherwise wait for its worker's whole mission
        for worker in list((getattr(ex, "_processes", None) or {}).values()):
            worker.terminate()
        raise
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


# glibc's heap with fixed thresholds: the numpy path's solves fall in two clusters, about 1.8 and
# 3.1 ms (AMD EPYC, calibration 10 ms), in blocks of ticks that move from run to run, and the
# median of 1200 solves lands in either.  Both thresholds fixed, the replay is one cluster (numpy
# 1.77 ms, the kernel 0.43); either alone left 3.3-3.6 ms.  As we read it, the slow cluster is the
# numpy path's temporaries of a few hundred KB handed back to the system and faulted in again
# while glibc's dynamic thresholds sit below them
FIXED_HEAP = {"MALLOC_MMAP_THRESHOLD_": "8388608", "MALLOC_TRIM_THRESHOLD_": "67108864"}


# -- report ------------------------------------------------------------------------------------

def _f(v, digits=2) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def print_table(headers: list[str], rows: list[list]) -> None:
    """A markdown table of right-aligned columns, after a blank line."""
    print("\n| " + " | ".join(headers) + " |")
    print("|" + " ---: |" * len(headers))
    for row in rows:
        print("| " + " | ".join(str(c) for c in row) + " |")


def stats_line(label: str, wall: list[float], cpu: list[float]) -> str:
    w, c = percentiles(wall), percentiles(cpu)
    return (f"  {label:34s} {len(wall):6d} solves  wall ms median {_f(w['median'])}  p95 {_f(w['p95'])}  "
            f"p99 {_f(w['p99'])}  |  CPU ms median {_f(c['median'])}  p95 {_f(c['p95'])}  p99 {_f(c['p99'])}")


def solve_block(wall: list[float], cpu: list[float]) -> dict:
    return {"vehicle_steps": len(wall), "wall_ms": percentiles(wall), "cpu_ms": percentiles(cpu)}


def _stop_on_sigterm(signum, _frame):
    raise SystemExit(128 + signum)


def main(argv=None) -> int:
    prog = prog_name(PROG, ENTRY_POINT)
    a = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        plan = check_args(a)
    except ValueError as exc:
        return fail(prog, str(exc))
    domain = plan["domain"]
    report: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                "platform": platform.platform(), "loadavg_start": list(os.getloadavg())},
                    "domain_id": domain}
    if a.runs_dir:
        tmp = Path(a.runs_dir).resolve()
        tmp.mkdir(parents=True, exist_ok=True)
    else:
        tmp = Path(tempfile.mkdtemp(prefix="bench_perf_"))
    # SIGTERM (a CI timeout, kill) ends it as Ctrl-C does: the finally blocks stop the mission in
    # flight (run_fleet.py, a spawned in-process one) and remove the temporary missions
    old = signal.signal(signal.SIGTERM, _stop_on_sigterm)
    try:
        return run_all(a, plan, report, tmp, prog)
    finally:
        signal.signal(signal.SIGTERM, old)
        if not a.runs_dir:
            shutil.rmtree(tmp, ignore_errors=True)


def bench_fleet(p, tmp: Path, domain: int, report: dict) -> Path:
    """The fleet mission through run_fleet.py, then in-process; returns its directory."""
    fleet_dir = tmp / "fleet"
    print(f"\nfleet mission: config {p.config}, seed {p.seed}, {p.n_vehicles} UAVs, {p.duration_s:g} s, "
          f"{p.n_ticks} ticks", flush=True)

    spells = {}                 # mission -> the pure-Python calibration per CPU (ms) before and after it

    def fly(name: str, out: Path, numpy: bool = False):
        """One run_fleet.py mission: its measures, solve times (wall, CPU ms) and loop (s)."""
        env = {"FLEET_KERNEL": "numpy"} if numpy else None
        before = python_loop_ms_per_cpu()
        got = run_fleet_measured(p, out, domain, env_extra=env)
        spells[name] = [before, python_loop_ms_per_cpu()]
        if got["exit_code"] != 0 or not (out / "summary.json").exists():
            raise RuntimeError(f"run_fleet.py{' with FLEET_KERNEL=numpy' if numpy else ''} exited "
                               f"{got['exit_code']}; see {tmp}")
        return got, *agent_solve_times(out), loop_seconds_from_log(out / "logs" / "fleet_sim.log")

    # the same mission with the agents on the numpy reference path: what a vehicle's solve costs
    # in a mission either way (caches shared with rclpy, Fast DDS and the other processes).  The
    # missions go kernel, numpy, numpy, kernel: a mission lasts seconds, and a slow spell of a VM
    # through one of them moved a single pair's ratio by a third; the ABBA order cancels a drift,
    # and the ratio is taken between the pooled medians (each pair's is reported too)
    m, wall, cpu, loop = fly("kernel", fleet_dir)
    s = json.loads((fleet_dir / "summary.json").read_text())
    _, ref_wall, ref_cpu, loop_n = fly("numpy", tmp / "fleet_numpy", numpy=True)
    _, ref_wall_2, ref_cpu_2, loop_n2 = fly("numpy_2", tmp / "fleet_numpy_2", numpy=True)
    _, wall_2, cpu_2, loop_2 = fly("kernel_2", tmp / "fleet_2")
    values = {"n_vehicles": p.n_vehicles, "duration_s": p.duration_s, "seed": p.seed, "config": p.config}
    plans = str(tmp / "fleet_inprocess_plans.pickle")
    inproc = in_child(inprocess_child, values, str(tmp / "fleet_inprocess"), domain, plans)
    floor = in_child(inprocess_child, values, str(tmp / "fleet_replayed"), domain, plans, True)
    cores = len(os.sched_getaffinity(0))
    report["fleet"] = {
        "config": p.config, "seed": p.seed, "n_vehicles": p.n_vehicles, "duration_s": p.duration_s,
        "ticks": s["ticks"],
        "run_fleet": {"subprocess_wall_s": m["subprocess_wall_s"], "summary_wall_s": s["wall_s"],
                      "loop_s": loop, "realtime_factor": p.duration_s / loop if loop else None,
                      "solve": solve_block(wall, cpu), "nodes": m["nodes"],
                      "orchestrator_peak_rss_mib": m["orchestrator_peak_rss_mib"]},
        "run_fleet_2": {"loop_s": loop_2, "solve": solve_block(wall_2, cpu_2)},
        "run_fleet_numpy": {"loop_s": [loop_n, loop_n2], "solve": solve_block(ref_wall, ref_cpu),
                            "solve_2": solve_block(ref_wall_2, ref_cpu_2),
                            "kernels": sorted({json.loads(a.read_text())["kernel"]
                                               for a in (tmp / "fleet_numpy").glob("agent_*.json")})},
        "inprocess": {"wall_s": inproc["wall_s"], "loop_s": inproc["loop_s"],
                      "realtime_factor": p.duration_s / inproc["loop_s"] if inproc["loop_s"] else None,
                      "solve": solve_block(inproc["solve_ms"], inproc["solve_cpu_ms"]),
                      "peak_rss_mib": inproc["peak_rss_mib"], "ticks": inproc["ticks"],
                      "loop_s_answers_replayed": floor["loop_s"]},
        "cores": cores,
        # a slow spell of a VM through one mission moves its median by a third: this says which
        "calibration_per_cpu_before_after_ms": spells,
    }
    # the issue-14 ratios: the loop against the solving it waits for
    def total_s(cpu_ms):
        return sum(cpu_ms) / 1000.0

    def per_core(loop_s, cpu_ms):
        return loop_s / (total_s(cpu_ms) / cores) if loop_s and total_s(cpu_ms) else None
    med = {name: percentiles(c)["median"] if c else None
           for name, c in (("k1", cpu), ("n1", ref_cpu), ("n2", ref_cpu_2), ("k2", cpu_2))}
    inproc_cpu_s = total_s(inproc["solve_cpu_ms"])
    report["fleet"]["ratios"] = {
        "run_fleet_loop_over_solve_cpu_per_core": per_core(loop, cpu),
        "inprocess_loop_over_solve_cpu": inproc["loop_s"] / inproc_cpu_s if inproc["loop_s"] and inproc_cpu_s else None,
        "inprocess_replayed_loop_over_solve_cpu": floor["loop_s"] / inproc_cpu_s if floor["loop_s"] and inproc_cpu_s
        else None,
        "run_fleet_2_loop_over_solve_cpu_per_core": per_core(loop_2, cpu_2),
        # the same ratio on the numpy reference path: the overhead the targets were set against
        "run_fleet_numpy_loop_over_solve_cpu_per_core": [per_core(loop_n, ref_cpu), per_core(loop_n2, ref_cpu_2)],
        # what the user waits for: the whole loop of the numpy path's two missions against the
        # kernel's two (a figure that, unlike the ratios to the solve CPU, does not grow as the
        # planner gets faster)
        "run_fleet_loop_numpy_over_kernel": (loop_n + loop_n2) / (loop + loop_2)
        if loop and loop_2 and loop_n and loop_n2 else None,
        "run_fleet_cpu_median_numpy_over_kernel": percentiles(ref_cpu + ref_cpu_2)["median"]
        / percentiles(cpu + cpu_2)["median"] if all(med.values()) else None,
        "run_fleet_cpu_median_numpy_over_kernel_pairs": [med["n1"] / med["k1"], med["n2"] / med["k2"]]
        if all(med.values()) else None}
    r = report["fleet"]["run_fleet"]
    print(f"  run_fleet.py (node processes):      {r['subprocess_wall_s']:.1f} s as a subprocess, "
          f"summary wall_s {r['summary_wall_s']:.1f} s, mission loop {_f(loop, 1)} s "
          f"(real-time factor {_f(r['realtime_factor'], 1)})")
    print(f"  in-process (one executor):           wall_s {inproc['wall_s']:.1f} s, mission loop "
          f"{_f(inproc['loop_s'], 1)} s (real-time factor {_f(report['fleet']['inprocess']['realtime_factor'], 1)}), "
          f"peak memory {inproc['peak_rss_mib']:.0f} MiB")
    print("  peak memory (VmHWM) and CPU time per node of run_fleet.py:")
    for name, rec in m["nodes"].items():
        print(f"    {name:16s} {_f(rec.get('peak_rss_mib'), 0):>6} MiB  {_f(rec.get('cpu_s'), 1):>6} s CPU")
    print(f"    {'(orchestrator)':16s} {_f(m['orchestrator_peak_rss_mib'], 0):>6} MiB")
    print("  MPC solve time per vehicle-step:")
    for name, label, w, c in (("kernel", "run_fleet.py agents", wall, cpu),
                              ("numpy", "  the same, FLEET_KERNEL=numpy", ref_wall, ref_cpu),
                              ("numpy_2", "  numpy again", ref_wall_2, ref_cpu_2),
                              ("kernel_2", "  kernel again", wall_2, cpu_2)):
        b, e = spells[name]
        print(f"{stats_line(label, w, c)}  (calibration per CPU before / after, ms: "
              f"{', '.join(f'{v:.1f}' for v in b.values())} / {', '.join(f'{v:.1f}' for v in e.values())})")
    print(stats_line("in-process agents", inproc["solve_ms"], inproc["solve_cpu_ms"]))
    q = report["fleet"]["ratios"]
    pairs = q["run_fleet_cpu_median_numpy_over_kernel_pairs"] or [None, None]
    print(f"  CPU median numpy / kernel through run_fleet.py (missions kernel, numpy, numpy, kernel; pooled): "
          f"{_f(q['run_fleet_cpu_median_numpy_over_kernel'])}x (pair by pair {_f(pairs[0])}x, {_f(pairs[1])}x)")
    print(f"  the loop against the agents' total solve CPU ({total_s(cpu):.2f} s through run_fleet.py, "
          f"{inproc_cpu_s:.2f} s in-process):")
    print(f"    run_fleet.py: loop / (solve CPU / {cores} cores) {_f(q['run_fleet_loop_over_solve_cpu_per_core'])} "
          f"(the second kernel mission: {_f(q['run_fleet_2_loop_over_solve_cpu_per_core'])}; the numpy path's two: "
          f"{', '.join(_f(v) for v in q['run_fleet_numpy_loop_over_solve_cpu_per_core'])})")
    print(f"    run_fleet.py: the numpy path's loops / the kernel's, both missions each: "
          f"{_f(q['run_fleet_loop_numpy_over_kernel'])}x ({_f(loop_n)} + {_f(loop_n2)} s against "
          f"{_f(loop)} + {_f(loop_2)} s)")
    print(f"    in-process:   loop / solve CPU {_f(q['inprocess_loop_over_solve_cpu'])}; the same mission with "
          f"every answer replayed (no planning) loops in {_f(floor['loop_s'])} s, "
          f"{_f(q['inprocess_replayed_loop_over_solve_cpu'])} x the solve CPU by itself")
    report["fleet"]["loop_cpu"] = accounts = {
        "run_fleet": cpu_account(fleet_loop_cpu(fleet_dir), total_s(cpu), loop, cores),
        "run_fleet_2": cpu_account(fleet_loop_cpu(tmp / "fleet_2"), total_s(cpu_2), loop_2, cores),
        "run_fleet_numpy": cpu_account(fleet_loop_cpu(tmp / "fleet_numpy"), total_s(ref_cpu), loop_n, cores),
        # one process: every node's record is the same process's
        "inprocess": cpu_account(fleet_loop_cpu(tmp / "fleet_inprocess"), inproc_cpu_s, inproc["loop_s"], 1)}
    print_cpu_accounts(accounts, cores)
    bench_floor(p, domain, report, cores, {"run_fleet": (loop, total_s(cpu)),
                                           "inprocess": (inproc["loop_s"], inproc_cpu_s, floor["loop_s"])})
    bench_tick_trace(p, tmp, domain, report)
    return fleet_dir


# the issue-14 targets: loop / solve CPU in-process, loop / (solve CPU / cores) through run_fleet.py
INPROCESS_TARGET, RUN_FLEET_TARGET = 1.2, 1.5
FLOOR_TICKS = 1000


def cpu_account(fleet: dict | None, solve_cpu_s: float, loop_s: float | None, cores: int) -> dict | None:
    """Where a mission loop's CPU went (``fleet``: :func:`fleet_loop_cpu`): per tick in ms, by
    process, in all, in the solves and outside them, and the share of the ``cores`` busy.

    A loop of L seconds on C cores offers at most C L of CPU: a loop of T S / C (S the solve CPU)
    holds at most T S, so the CPU outside the solves must stay within (T - 1) S even if no core
    ever waits.  ``outside_over_solve`` is that CPU over S, measured."""
    if fleet is None or not fleet["ticks"] or not solve_cpu_s:
        return None
    ticks = fleet["ticks"]
    per_tick = 1000.0 * fleet["cpu_s"] / ticks
    solve = 1000.0 * solve_cpu_s / ticks
    return {"ticks": ticks,
            "processes_ms_per_tick": {",".join(q["nodes"]): 1000.0 * q["cpu_s"] / q["ticks"] if q["ticks"] else None
                                      for q in fleet["processes"]},
            "cpu_ms_per_tick": per_tick, "solve_cpu_ms_per_tick": solve, "outside_ms_per_tick": per_tick - solve,
            "outside_over_solve": (per_tick - solve) / solve,
            "cores_busy": fleet["cpu_s"] / (loop_s * cores) if loop_s else None}


def _nodes_label(names: str) -> str:
    """A process's nodes for a line of the report: "fleet_sim", "uav_agent_0,uav_agent_1", or
    "fleet_sim and 5 more nodes" (the in-process fleet)."""
    listed = names.split(",")
    return names if len(listed) <= 2 else f"{listed[0]} and {len(listed) - 1} more nodes"


def print_cpu_accounts(accounts: dict, cores: int) -> None:
    print("  the loop's CPU, each process from tick 0 to the end (the loop_cpu its nodes write), ms a tick:")
    for name, label in (("run_fleet", "run_fleet.py"), ("run_fleet_2", "run_fleet.py again"),
                        ("run_fleet_numpy", "run_fleet.py, FLEET_KERNEL=numpy"), ("inprocess", "in-process")):
        a = accounts.get(name)
        if a is None:
            print(f"    {label}: not recorded")
            continue
        procs = ", ".join(f"{_nodes_label(n)} {_f(v)}" for n, v in a["processes_ms_per_tick"].items())
        busy = _f(100.0 * a["cores_busy"] if a["cores_busy"] else None, 0)
        if name == "inprocess":
            # the executor's one thread runs every node: the target bounds its work, which the
            # process's CPU (Fast DDS's threads too) can only exceed
            room = (f"the {INPROCESS_TARGET:g}x loop target leaves {INPROCESS_TARGET - 1.0:.1f} x to all that the "
                    f"executor's thread does besides; the process's CPU is {busy} % of the loop")
        else:
            room = (f"the {RUN_FLEET_TARGET:g}x loop target leaves at most {RUN_FLEET_TARGET - 1.0:.1f} x, with every "
                    f"core busy the whole loop; the {cores} cores were busy {busy} % of it")
        print(f"    {label}: {procs}; in all {a['cpu_ms_per_tick']:.2f}, the solves {a['solve_cpu_ms_per_tick']:.2f}, "
              f"outside them {a['outside_ms_per_tick']:.2f} = {a['outside_over_solve']:.2f} x the solve CPU ({room})")


def bench_floor(p, domain: int, report: dict, cores: int, loops: dict) -> None:
    """The middleware floor (fleet_launch.msg_floor) in both layouts, and what each loop target
    leaves per tick besides the solves, against it.

    In-process the target allows a tick 1.2 S (S: the agents' solve CPU per tick): 0.2 S besides
    the solves, for the middleware and all of the nodes' Python.  Through run_fleet.py it
    allows 1.5 S / cores of wall time, in which the cores give at most 1.5 S of CPU: 0.5 S besides
    the solves, for every process's middleware and Python, and only if no core ever waits."""
    one = in_child(msg_floor.floor, p.n_vehicles, FLOOR_TICKS, domain, "one")
    procs = msg_floor.floor(p.n_vehicles, FLOOR_TICKS, domain, "processes")
    print("  the middleware alone: the tick's messages in lockstep with no work (fleet_launch.msg_floor)")
    print("    " + msg_floor.floor_line(one))
    print("    " + msg_floor.floor_line(procs))
    ticks = report["fleet"]["ticks"]
    loop, solve_s, replayed = loops["inprocess"]
    rf_loop, rf_solve_s = loops["run_fleet"]
    budget = {"one": one, "processes": procs}
    if ticks and loop and solve_s and one["ok"]:
        s_ms, l_ms = 1000.0 * solve_s / ticks, 1000.0 * loop / ticks
        r_ms = 1000.0 * replayed / ticks if replayed else None
        allow = (INPROCESS_TARGET - 1.0) * s_ms
        budget["inprocess_ms_per_tick"] = {"solve_cpu": s_ms, "loop": l_ms, "replayed_loop": r_ms,
                                           "besides_solves_allowed": allow, "middleware": one["ms_per_tick"]}
        print(f"  per tick, in-process: solves {s_ms:.2f} ms of CPU, loop {l_ms:.2f} ms; the {INPROCESS_TARGET:g}x target "
              f"leaves {allow:.2f} ms besides the solves, the middleware takes {one['ms_per_tick']:.2f} of it"
              + (f" and the nodes' Python outside AgentCore.plan takes {r_ms - one['ms_per_tick']:.2f} now "
                 f"(the replayed loop, {r_ms:.2f} ms, less the middleware)" if r_ms else ""))
    if ticks and rf_loop and rf_solve_s and procs["ok"]:
        s_ms = 1000.0 * rf_solve_s / ticks
        allow = (RUN_FLEET_TARGET - 1.0) * s_ms
        budget["run_fleet_ms_per_tick"] = {"solve_cpu": s_ms, "loop": 1000.0 * rf_loop / ticks,
                                           "target_loop": RUN_FLEET_TARGET * s_ms / cores,
                                           "besides_solves_cpu_allowed": allow, "middleware_cpu": procs["cpu_ms_per_tick"]}
        print(f"  per tick, run_fleet.py: solves {s_ms:.2f} ms of CPU, loop {1000.0 * rf_loop / ticks:.2f} ms; the "
              f"{RUN_FLEET_TARGET:g}x target allows a {RUN_FLEET_TARGET * s_ms / cores:.2f} ms tick, in which {cores} cores "
              f"give {RUN_FLEET_TARGET * s_ms:.2f} ms of CPU: {allow:.2f} ms besides the solves, if no core ever waits; "
              f"the middleware alone uses {procs['cpu_ms_per_tick']:.2f} ms of CPU")
    report["fleet"]["middleware_floor"] = budget


def bench_tick_trace(p, tmp: Path, domain: int, report: dict) -> None:
    """The fleet mission once more through run_fleet.py with every node process traced
    (fleet_launch.tick_trace): where a tick's wall time goes, link by link."""
    marks = tmp / "fleet_traced_marks"
    marks.mkdir(parents=True, exist_ok=True)
    site = tick_trace.site_dir(tmp)
    path = os.pathsep.join([str(site)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
    m = run_fleet_measured(p, tmp / "fleet_traced", domain,
                           env_extra={tick_trace.ENV: str(marks), "PYTHONPATH": path})
    if m["exit_code"] != 0:
        raise RuntimeError(f"the traced run_fleet.py mission exited {m['exit_code']}; see {tmp}")
    read = tick_trace.read(marks)
    missing = sorted(set(range(p.n_vehicles)) - {v for _, _, point, _, v, _ in read if point == "plan+"})
    if missing:           # medians over the others would pass for the fleet's
        raise RuntimeError(f"the traced run_fleet.py mission left no marks of vehicle(s) {missing}; see {marks}")
    links = tick_trace.analyse(read)
    report["fleet"]["tick_trace"] = links
    print(f"  one tick, traced through run_fleet.py (medians in ms over {links['tick']['count']} ticks: the wall "
          f"time, and where one thread spans a link, that thread's CPU; the marks cost about 2 us each):")
    for name, label in tick_trace.LINKS:
        c = links[name]["cpu_median_ms"]
        print(f"    {label:92s} {_f(links[name]['median_ms']):>6s}" + (f"   CPU {_f(c)}" if c is not None else ""))
    for name, label in tick_trace.THREADS:
        print(f"    {label:92s} {'':6s}   CPU {_f(links[name]['cpu_median_ms'])}")
    besides = tick_trace.besides(links)
    report["fleet"]["tick_trace_besides"] = besides
    print(f"    so, medians subtracted: the simulator's thread spends {_f(besides['sim_ms'])} ms a tick besides sending "
          f"and stepping (commands taken and decoded, the executor, timers); an agent's share spends "
          f"{_f(besides['agent_ms'])} ms besides its solve (messages taken and decoded, the executor)")


def bench_scaling_processes(a, plan: dict, tmp: Path, domain: int, report: dict) -> None:
    """The scaling sweep through run_fleet.py: what each vehicle's process pays per tick."""
    print(f"\nscaling sweep through run_fleet.py (agents grouped by --agents-per-process auto), config {a.config}, "
          f"{a.scaling_duration:g} s missions, field 78 sqrt(n/4) m, n exits:", flush=True)
    rows = []
    for p in plan["scaling"]:
        run_dir = tmp / f"procs_n{p.n_vehicles}"
        # n processes importing rclpy, numpy and CasADi share two cores: start-up takes about
        # 1.5 s of CPU per node, past the default startup_timeout_s at n = 64
        m = run_fleet_measured(p, run_dir, domain, ("--set", f"startup_timeout_s={60.0 + 10.0 * p.n_vehicles}"))
        s = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
        per = agent_cpu_per_tick_ms(run_dir)
        loop = loop_seconds_from_log(run_dir / "logs" / "fleet_sim.log")
        sim = m["nodes"].get("fleet_sim", {})
        agents_rss = [r["peak_rss_mib"] for name, r in m["nodes"].items()
                      if name.startswith("uav_agent") and "peak_rss_mib" in r]
        # memory per vehicle: every agent process's peak, shared by the agents it runs
        per_vehicle_mib = sum(agents_rss) / p.n_vehicles if agents_rss else None
        # complete: every agent had the simulator and all its peers matched before tick 0
        logs = sorted((run_dir / "logs").glob("uav_agent*.log"))
        complete = bool(logs) and not any("not every peer is matched" in f.read_text(errors="replace") for f in logs)
        account = cpu_account(fleet_loop_cpu(run_dir), sum(agent_solve_times(run_dir)[1]) / 1000.0, loop,
                              len(os.sched_getaffinity(0)))
        rows.append({"n": p.n_vehicles, "field_size_m": p.field_size_m, "exit_code": m["exit_code"],
                     "ticks": s.get("ticks"), "lost_vehicles": len(s.get("lost_vehicles", [])),
                     "agent_cpu_ms_per_tick_median": percentiles(per)["median"],
                     "agent_cpu_ms_per_tick_max": percentiles(per)["max"],
                     "sim_cpu_s": sim.get("cpu_s"), "loop_s": loop,
                     "realtime_factor": p.duration_s / loop if loop else None,
                     "subprocess_wall_s": m["subprocess_wall_s"],
                     "agent_processes": len(agents_rss), "agent_mib_per_vehicle": per_vehicle_mib,
                     "discovery_complete": complete,
                     # the fleet's CPU outside the solves over their CPU, and the cores' busy share
                     "outside_over_solve": account["outside_over_solve"] if account else None,
                     "cores_busy": account["cores_busy"] if account else None,
                     "agent_peak_rss_mib_median": percentiles(agents_rss)["median"]})
        print(f"  n = {p.n_vehicles}: exit {m['exit_code']}, loop {_f(loop, 1)} s, "
              f"{m['subprocess_wall_s']:.1f} s in all", flush=True)
    report["scaling_processes"] = rows
    print_table(["n", "field m", "ticks", "agent processes", "agent CPU ms per vehicle-step, median (max)", "loop s",
                 "real-time factor", "wall s with start-up", "agent MiB per vehicle", "discovery complete",
                 "CPU outside the solves / solve CPU", "cores busy %"],
                [[r["n"], f"{r['field_size_m']:.0f}", r["ticks"], r["agent_processes"],
                  f"{_f(r['agent_cpu_ms_per_tick_median'])} ({_f(r['agent_cpu_ms_per_tick_max'])})",
                  _f(r["loop_s"], 1), _f(r["realtime_factor"], 1), f"{r['subprocess_wall_s']:.1f}",
                  _f(r["agent_mib_per_vehicle"], 0), "yes" if r["discovery_complete"] else "NO",
                  _f(r["outside_over_solve"]), _f(100.0 * r["cores_busy"] if r["cores_busy"] else None, 0)]
                 for r in rows])


def bench_scaling_inprocess(a, plan: dict, tmp: Path, domain: int, report: dict) -> Path | None:
    """The scaling sweep in-process (one executor); returns the first mission's directory."""
    first = None
    print(f"\nscaling sweep (in-process, config {a.config}, {a.scaling_duration:g} s missions, "
          f"field 78 sqrt(n/4) m, n exits):", flush=True)
    rows = []
    for k, p in enumerate(plan["scaling"]):
        run_dir = tmp / f"scaling_n{p.n_vehicles}"
        r = in_child(inprocess_child, {"n_vehicles": p.n_vehicles, "n_exits": p.n_exits,
                                       "field_size_m": p.field_size_m, "duration_s": p.duration_s,
                                       "seed": p.seed, "config": p.config}, str(run_dir), domain)
        if k == 0:
            first = run_dir
        steps = p.n_vehicles * r["ticks"]
        loop = r["loop_s"]
        w, c = percentiles(r["solve_ms"]), percentiles(r["solve_cpu_ms"])
        rows.append({"n": p.n_vehicles, "field_size_m": p.field_size_m, "duration_s": p.duration_s,
                     "ticks": r["ticks"], "vehicle_steps": len(r["solve_ms"]), "wall_s": r["wall_s"],
                     "loop_s": loop,
                     "per_vehicle_step_ms": 1000.0 * loop / steps if loop and steps else None,
                     "solve_wall_ms_median": w["median"], "solve_cpu_ms_median": c["median"],
                     "solve_wall_ms_p95": w["p95"],
                     "realtime_factor": p.duration_s / loop if loop else None,
                     "peak_rss_mib": r["peak_rss_mib"], "interrupted": r["interrupted"],
                     "lost_vehicles": r["lost_vehicles"]})
        print(f"  n = {p.n_vehicles}: {r['ticks']} ticks, loop {_f(loop, 1)} s", flush=True)
    report["scaling"] = rows
    print_table(["n", "field m", "ticks", "vehicle-steps", "wall s (with start-up)", "loop s", "ms per vehicle-step",
                 "solve ms median (CPU)", "real-time factor", "peak MiB"],
                [[r["n"], f"{r['field_size_m']:.0f}", r["ticks"], r["vehicle_steps"], f"{r['wall_s']:.1f}",
                  _f(r["loop_s"], 1), _f(r["per_vehicle_step_ms"]),
                  f"{_f(r['solve_wall_ms_median'])} ({_f(r['solve_cpu_ms_median'])})",
                  _f(r["realtime_factor"], 1), f"{r['peak_rss_mib']:.0f}"] for r in rows])
    return first


def bench_micro(micro_source: Path, report: dict) -> None:
    """AgentCore alone on one pinned core, replaying a recorded mission, each kernel in turn."""
    print(f"\nsingle-core planning (AgentCore replaying {micro_source.name}, pinned to one CPU, "
          f"the kernels taking turns):", flush=True)
    mc = in_child(micro_child, str(micro_source))
    cal = calibration()                   # this machine, now: beside the figures it qualifies
    print("  " + calibration_line(cal))
    report["micro"] = {"calibration": cal, "source": micro_source.name, "cpu": mc["cpu"], "vehicle_steps": mc["vehicle_steps"],
                       "max_command_difference": mc["max_command_difference"], "kernels": {}}
    for name, k in mc["kernels"].items():
        report["micro"]["kernels"][name] = {"solve": solve_block(k["solve_ms"], k["solve_cpu_ms"]),
                                            "commands_reproduced": k["commands_reproduced"]}
        report["micro"]["kernels"][name]["sqp_code"] = k["sqp_code"]
        print(stats_line(f"{name} (SQP {SQP_CODE[k['sqp_code']]}) on CPU {mc['cpu']}", k["solve_ms"],
                         k["solve_cpu_ms"]))
        print(f"    replayed commands equal to the recorded ones (1e-6): {k['commands_reproduced']} of "
              f"{mc['vehicle_steps']}")
        per = sqp_per_solve(k)
        if per:
            report["micro"]["kernels"][name]["sqp_per_solve"] = {f: {"calls": n, "cpu_us": us}
                                                                 for f, (n, us) in per.items()}
            report["micro"]["kernels"][name]["sqp_build_ms"] = k["sqp_build_ms"]
            parts = ", ".join(f"{label} {per[f][0]:.1f} x {per[f][1]:.0f} us" for f, label in SQP_PARTS)
            print(f"    SQP per solve (CasADi's counters): {parts}; one solver built in "
                  f"{k['sqp_build_ms']:.1f} ms")
    med = {n: percentiles(k["solve_cpu_ms"]) for n, k in mc["kernels"].items()}
    if "numpy" in med and "numba" in med and med["numba"]["median"]:
        new = med["numba"]
        ratio = med["numpy"]["median"] / new["median"]
        report["micro"]["cpu_median_ratio"] = ratio
        line = f"  CPU median numpy / numba: {_f(ratio)}x"
        if "numba-vm" in med:
            report["micro"]["compiled_sqp_ratio"] = med["numba-vm"]["median"] / new["median"]
            line += f";  numba-vm / numba: {_f(report['micro']['compiled_sqp_ratio'])}x"
        print(f"{line};  numba p99 / median: {_f(new['p99'] / new['median'])}")
    print(f"  largest difference between the kernels' commands: {mc['max_command_difference']:.2e}")
    if "numpy" in med and "numba" in med:
        bench_fixed_heap(micro_source, report)


def bench_fixed_heap(micro_source: Path, report: dict) -> None:
    """The pinned replay's numpy and numba paths once more, taking turns, in a process whose heap
    thresholds are fixed (FIXED_HEAP): the ratio without the numpy path's allocator clusters."""
    mc = in_child(micro_child, str(micro_source), MICRO_VARIANTS[:2], env=FIXED_HEAP)
    med = {n: percentiles(k["solve_cpu_ms"])["median"] for n, k in mc["kernels"].items()}
    ratio = med["numpy"] / med["numba"] if med["numba"] else None
    report["micro"]["fixed_heap"] = {"env": FIXED_HEAP, "cpu_median_ms": med, "cpu_median_ratio": ratio,
                                     "commands_reproduced": {n: k["commands_reproduced"]
                                                             for n, k in mc["kernels"].items()}}
    env = " ".join(f"{k}={v}" for k, v in FIXED_HEAP.items())
    print(f"  the same two with glibc's heap thresholds fixed ({env}): CPU median numpy {_f(med['numpy'])} ms, "
          f"numba {_f(med['numba'])} ms, numpy / numba {_f(ratio)}x")


def run_all(a, plan: dict, report: dict, tmp: Path, prog: str) -> int:
    domain = plan["domain"]
    micro_source = None
    print(f"bench_perf: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; ROS domain {domain}; "
          f"missions in {tmp}", flush=True)
    report["machine"]["calibration"] = calibration()
    print(calibration_line(report["machine"]["calibration"]), flush=True)
    from fleet_core.params import MissionParams
    from uav_agent.mpc import describe_sqp_libraries
    fleet_p = plan["fleet"] or MissionParams()
    sqp = in_child(sqp_child, {"config": fleet_p.config, "n_vehicles": fleet_p.n_vehicles})
    report["sqp_code"] = sqp
    print(describe_sqp_libraries(sqp), flush=True)
    if plan["fleet"] is not None:
        try:
            micro_source = bench_fleet(plan["fleet"], tmp, domain, report)
        except RuntimeError as exc:
            return fail(prog, str(exc), 1)
    if plan["scaling"] and a.scaling_mode in ("both", "processes"):
        bench_scaling_processes(a, plan, tmp, domain, report)
    if plan["scaling"] and a.scaling_mode in ("both", "inprocess"):
        first = bench_scaling_inprocess(a, plan, tmp, domain, report)
        micro_source = micro_source or first
    if not a.skip_micro and micro_source is not None:
        bench_micro(micro_source, report)
    report["machine"]["loadavg_end"] = list(os.getloadavg())
    if a.out:
        Path(a.out).write_text(json.dumps(report, indent=1) + "\n")
        print(f"\nfigures written to {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
