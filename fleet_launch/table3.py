"""Reproduce the paper's Table 3: M random missions per configuration, in parallel, resumable.

    python scripts/benchmark_table3.py                                # 70 missions x every configuration
    fleet-table3 --configs A,C --missions 10                          # the same, as an entry point
    python scripts/benchmark_table3.py --configs A,C --missions 10 --out runs/t3_small
    python scripts/benchmark_table3.py --set duration_s=60 --out runs/t3_60s   # any mission parameter

Protocol (paper §7.4): every mission is ``MissionParams()`` with its defaults (78 m field,
4 vehicles, 4 exits, 300 s, the random scenario) and two fields set: ``config`` and ``seed``.
Mission m (0-based) of a campaign with ``--seed S`` flies scenario seed S + m, for every
configuration alike, so that all configurations meet the same starts and exits (default
S = 1: seeds 1-70).  The configurations are ``fleet_core.params.spec("config").choices``, so a
configuration added there is flown without a change here; ``--configs`` selects some.
``--set NAME=VALUE`` changes any other parameter for the whole campaign (``config`` and ``seed``
are the campaign's own).

Deployment: each mission runs the real node classes through
``fleet_launch.inprocess.run_inprocess``.  That differs from ``scripts/run_fleet.py`` only in
deployment: the same nodes exchanging the same topics through the middleware on the executor
the node processes spin, but in one process and one ROS context, so a mission's agents solve
one after the other instead of on separate processes and cores.  The lockstep simulator makes a
seed's trajectories the same either way (README, "Lockstep and determinism"), so the metrics
are those of run_fleet.py; only wall times differ.  Parallelism comes from ``--workers``
worker processes started with the ``spawn`` method (rclpy's middleware threads do not survive
``fork``), worker w on its own ROS domain ``--domain-base`` + w, with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless set, so concurrent missions never hear each
other.  Each worker is its own session (Ctrl-C reaches only this process, which stops the
workers) and dies with this process (PR_SET_PDEATHSIG); its node logs go to
``OUT/logs/worker_<w>.log``.

Resuming: every finished mission is written at once to ``OUT/missions/<config>_seed<s>.json``
(its metrics and every parameter; a temporary file renamed over the name, so a file is either
complete or absent).  Rerunning the same command skips the missions on disk ("N done, K to
run") and flies only the others, so an interrupted campaign (Ctrl-C, kill, a crash) resumes
where it stopped.  A record flown with other parameters is refused (exit 2), never mixed in.
A mission that does not complete (wall timeout, a crashed worker) is reported, not recorded,
and flown again by the next run; the exit status is then 1.

Outputs in ``--out`` (default runs/table3), rebuilt from the records at the end of every run
(also after Ctrl-C, from what is done): ``table3.md`` (the table, also printed: Expl % mean
(std), danger %, d_exit mean (std) with the paper's figures in adjacent columns, see
``fleet_results.campaign`` for the definitions), ``missions.csv`` (one row per mission) and
``table3.png`` (box plots per configuration).  A bad argument exits 2 with one line.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a Ctrl-C while importing is one line, not a traceback

# isort: split

import gc
import os
import queue
import signal
import sys
import time
import traceback
from pathlib import Path

from fleet_cli.args import OneLineParser, fail, prog_name, split_list, writable_dir
from fleet_cli.children import die_with_parent, stop_groups
from fleet_cli.ros_env import check_domain, check_domain_range, keep_dds_local, rmw_choice, single_threaded_blas
from fleet_results import campaign
from fleet_sim.exit_status import ANOTHER_SIMULATOR, REASONS as SIM_EXIT_REASONS

from .progress import Progress

# worker processes in a row that may exit before their first mission before the campaign gives up
MAX_UNBORN_WORKERS = 3

PROG, ENTRY_POINT = "benchmark_table3.py", "fleet-table3"


def parse_args(argv):
    ap = OneLineParser(prog=prog_name(PROG, ENTRY_POINT), description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", type=int, default=70, help="missions per configuration (default 70)")
    ap.add_argument("--configs", default=None,
                    help="comma-separated configurations (default: every choice of the config parameter)")
    ap.add_argument("--seed", type=int, default=1, help="campaign seed S: mission m flies seed S + m (default 1)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help=f"parallel worker processes (default {os.cpu_count()}, the CPU count)")
    ap.add_argument("--out", default="runs/table3", help="output directory (default runs/table3)")
    ap.add_argument("--preset", default=None, metavar="NAME",
                    help="a named set of parameters for every mission, applied before --set: paper")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a mission parameter for every mission (repeatable)")
    ap.add_argument("--domain-base", type=int, default=None,
                    help="ROS domain of worker 0; worker w uses base + w (default $ROS_DOMAIN_ID, else 210: clear of the 1-200 the test suite draws from)")
    ap.add_argument("--mission-timeout", type=float, default=600.0,
                    help="wall seconds after which a mission is abandoned (default 600)")
    ap.add_argument("--keep-runs", action="store_true",
                    help="also keep each mission's summary.json and trajectories.csv in OUT/runs/")
    return ap.parse_args(argv)


def parse_configs(text: str | None, choices: tuple[str, ...]) -> list[str]:
    if text is None:
        return list(choices)
    out = []
    for c in split_list(text, "--configs"):
        if c not in choices:
            raise ValueError(f"--configs: unknown configuration {c!r}; known: {', '.join(choices)}")
        if c not in out:
            out.append(c)
    return out


def plan_campaign(a) -> dict:
    """Check every argument and every mission; returns what the run needs (ValueError: exit 2)."""
    from fleet_core.params import MissionParams, all_specs, parse_overrides, preset, spec
    from fleet_sim.scenario import make_scenario
    configs = parse_configs(a.configs, spec("config").choices)
    if a.missions < 1:
        raise ValueError(f"--missions {a.missions}: expected at least 1")
    if a.workers < 1:
        raise ValueError(f"--workers {a.workers}: expected at least 1")
    if not a.mission_timeout > 0:
        raise ValueError(f"--mission-timeout {a.mission_timeout}: expected a positive number of seconds")
    overrides = {**preset(a.preset), **parse_overrides(a.set)}
    for name, flag in (("config", "--configs"), ("seed", "--seed")):
        if name in overrides:
            raise ValueError(f"--set {name}=...: each mission's {name} comes from the campaign; use {flag}")
    seeds = campaign.mission_seeds(a.seed, a.missions)
    seed_spec = spec("seed")
    for s in (seeds[0], seeds[-1]):
        seed_spec.check(s)
    rmw_choice()
    env_domain = check_domain(os.environ.get("ROS_DOMAIN_ID"))
    base = a.domain_base if a.domain_base is not None else (210 if env_domain is None else env_domain)
    check_domain_range(base, a.workers)
    missions = []
    for c in configs:
        for s in seeds:
            p = MissionParams(**{**overrides, "config": c, "seed": s})
            make_scenario(p)          # a seed whose scenario cannot be drawn fails here, not in a worker
            missions.append((c, s, p))
    return {"configs": configs, "seeds": seeds, "overrides": overrides, "base": base, "missions": missions,
            "d_danger": missions[0][2].d_danger,
            "defaults": {name: s.default for name, s in all_specs().items()}}


# -- workers ---------------------------------------------------------------------------------

def worker_main(index: int, domain: int, tasks, results, out: str, keep_runs: bool, timeout: float,
                parent_pid: int) -> None:
    """Fly missions from ``tasks`` on ROS domain ``domain`` until a None; report on ``results``.
    The parent queues the missions once the campaign's compiled SQP derivatives are in place,
    each with its graph's fingerprint (``uav_agent.mpc.adopt_fingerprint``); the imports do not
    wait for that."""
    os.setsid()            # a terminal's Ctrl-C reaches only the campaign process, which stops us
    if not die_with_parent(parent_pid):
        return
    out_dir = Path(out)
    log = open(out_dir / "logs" / f"worker_{index}.log", "a", buffering=1)
    os.dup2(log.fileno(), 1)      # the nodes' log lines would tear the progress bar apart
    os.dup2(log.fileno(), 2)
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    from fleet_core.params import MissionParams
    from uav_agent.mpc import adopt_fingerprint
    from .inprocess import run_inprocess
    frozen = False
    while True:
        task = tasks.get()
        if task is None:
            break
        config, seed, values, graph = task
        results.put(("start", index, config, seed, None))
        try:
            p = MissionParams(**values)
            adopt_fingerprint(p, graph)
            run_dir = out_dir / "runs" / f"{config}_seed{seed}" if keep_runs else ""
            print(f"=== {config} seed {seed} on domain {domain}", flush=True)
            summary = run_inprocess(p, str(run_dir), domain_id=domain, wall_timeout_s=timeout)
            rec = campaign.mission_record(summary)
            if rec["interrupted"] or rec["ticks"] != p.n_ticks:
                code = summary.get("sim_exit_code")
                why = f": {SIM_EXIT_REASONS[code]}" if code in SIM_EXIT_REASONS else ""
                if code == ANOTHER_SIMULATOR:
                    why += f" ({domain}; --domain-base gives the workers others)"
                results.put(("fail", index, config, seed,
                             f"incomplete after {rec['wall_s']:.0f} s wall (tick {rec['ticks']} of {p.n_ticks}){why}"))
                continue
            campaign.write_json_atomic(rec, out_dir / "missions" / campaign.record_name(config, seed))
            results.put(("done", index, config, seed, None))
        except Exception as exc:          # one mission's failure must not end the campaign
            traceback.print_exc()
            results.put(("fail", index, config, seed, f"{type(exc).__name__}: {' '.join(str(exc).split())}"))
        if not frozen:
            # what the first mission left (modules, compiled kernels, the lent solvers: 150 000
            # objects) lives as long as the worker: out of the collector's sight from now on, a
            # full collection goes through a mission's own objects only, where it went through
            # all of them once a mission (65 ms of a 2 s mission's loop, measured)
            gc.collect()
            gc.freeze()
            frozen = True


class Stop(Exception):
    pass


def run_missions(todo: list, plan: dict, a, out: Path, n_done: int, prepare=None) -> tuple[int, list[str]]:
    """Fly ``todo`` on the workers; returns (missions finished here, failure lines).  ``prepare()``
    runs while the workers start (their imports take a second), before any mission; it returns
    the fingerprint of each mission's graph (or None) for the workers."""
    import multiprocessing as mp
    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    n_workers = min(a.workers, len(todo))

    def start(w: int):
        proc = ctx.Process(target=worker_main, name=f"table3-worker-{w}",
                           args=(w, plan["base"] + w, tasks, results, str(out), a.keep_runs,
                                 a.mission_timeout, os.getpid()))
        proc.start()
        started[w] = False
        return proc

    started: dict[int, bool] = {}           # whether the worker's current process started a mission
    unborn = 0                              # worker processes in a row that died before any mission
    procs = {w: start(w) for w in range(n_workers)}
    inflight: dict[int, tuple | None] = {w: None for w in procs}
    try:
        graphs = prepare() if prepare is not None else [None] * len(todo)
        for (c, s, _), graph in zip(todo, graphs):
            tasks.put((c, s, {**plan["overrides"], "config": c, "seed": s}, graph))
        for _ in range(n_workers):
            tasks.put(None)
    except BaseException:
        stop_workers(list(procs.values()))
        raise
    bar = Progress(n_done + len(todo), n_done, unit="mission", desc="table3")
    finished, here, failures = 0, 0, []
    plotting = None

    def handle(msg) -> None:
        nonlocal finished, here, plotting, unborn
        kind, w, c, s, info = msg
        if kind == "start":
            inflight[w], started[w], unborn = (c, s), True, 0
            return
        inflight[w] = None
        finished += 1
        if kind == "done":
            here += 1
        else:
            failures.append(f"{c} seed {s}: {info}")
            bar.note(f"failed: {c} seed {s}: {info} (see {out / 'logs' / f'worker_{w}.log'})")
        bar.step(done=kind == "done")
        if plotting is None and len(todo) - finished < n_workers:
            # a worker is out of missions and its core idle: the figure's imports go there
            plotting = campaign.import_plotting_in_background()

    try:
        while finished < len(todo):
            try:
                handle(results.get(timeout=0.5))
                continue
            except queue.Empty:
                pass
            for w, proc in list(procs.items()):
                if proc.is_alive():
                    continue
                while True:                  # what it said before dying comes first
                    try:
                        handle(results.get_nowait())
                    except queue.Empty:
                        break
                if inflight[w] is not None:
                    c, s = inflight[w]
                    handle(("fail", w, c, s, f"worker {w} died (exit code {proc.exitcode})"))
                    procs[w] = start(w)      # the dead worker did not take its None: a new one will
                elif proc.exitcode != 0 and finished < len(todo):
                    if not started[w]:
                        # a worker that cannot even start (a broken install): starting it again
                        # forever would hang the campaign
                        unborn += 1
                        if unborn >= MAX_UNBORN_WORKERS:
                            failures.append(f"{len(todo) - finished} missions not flown: workers exit with status "
                                            f"{proc.exitcode} before their first mission, {unborn} times "
                                            f"({last_line(out / 'logs' / f'worker_{w}.log')})")
                            return here, failures
                    procs[w] = start(w)
                else:
                    del procs[w]
            if not procs and finished < len(todo):
                failures.append(f"{len(todo) - finished} missions never reported (every worker has exited)")
                break
    finally:
        bar.close()
        stop_workers(list(procs.values()))
    return here, failures


def last_line(path: Path) -> str:
    """The last line a worker wrote to its log (what it died of), with where to read the rest."""
    try:
        lines = [line.strip() for line in path.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        lines = []
    return f"{lines[-1][:200]}; see {path}" if lines else f"see {path}"


def stop_workers(procs) -> None:
    """SIGINT, SIGTERM, then SIGKILL to the workers still running (each leads its own
    session); reap all."""
    by_pid = {proc.pid: proc for proc in procs}
    stop_groups(list(by_pid), lambda pid: by_pid[pid].is_alive())
    for proc in procs:
        proc.join(1.0)


def write_outputs(plan: dict, out: Path, argv: list[str]) -> tuple[str, int]:
    """table3.md, missions.csv, table3.png from the records on disk; returns (table text, missions)."""
    records = []
    for c in plan["configs"]:
        for s in plan["seeds"]:
            r = campaign.load_record(out / "missions" / campaign.record_name(c, s))
            if r is not None:
                records.append(r)
    rows = campaign.aggregate(records, plan["configs"])
    table = campaign.markdown_table(rows)
    notes = campaign.table_notes(plan["d_danger"], plan["seeds"])
    campaign.write_missions_csv(records, out / "missions.csv")
    if records:
        campaign.plot_campaign(records, plan["configs"], out / "table3.png", plan["d_danger"])
    odd = [f"{r['config']} seed {r['seed']}" for r in records if r.get("lost_vehicles") or r.get("capacity_exceeded")]
    if odd:       # counted in the table as flown, but worth a look
        notes += f"Missions with a lost vehicle or an exceeded capacity: {', '.join(odd)}.\n"
    cmd = "python scripts/benchmark_table3.py " + " ".join(argv)
    (out / "table3.md").write_text(f"# Table 3 campaign\n\n`{cmd.strip()}`\n\n{table}\n{notes}")
    return table + "\n" + notes, len(records)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    prog = prog_name(PROG, ENTRY_POINT)
    a = parse_args(argv)
    try:
        plan = plan_campaign(a)
        out = writable_dir(a.out, "--out")
        for d in ("missions", "logs"):
            writable_dir(out / d, "--out")
    except ValueError as exc:
        return fail(prog, str(exc))
    for stale in (out / "missions").glob(".*.tmp"):
        stale.unlink(missing_ok=True)            # a worker killed while writing
    n_done, todo = 0, []
    for c, s, p in plan["missions"]:
        path = out / "missions" / campaign.record_name(c, s)
        rec = campaign.load_record(path)
        if rec is None:
            todo.append((c, s, p))
            continue
        diff = campaign.param_differences(rec.get("params", {}), p.to_dict(), plan["defaults"])
        if diff:
            return fail(prog, f"{path} was flown with other parameters ({'; '.join(diff[:3])}"
                        f"{' ...' if len(diff) > 3 else ''}); use another --out or delete it")
        n_done += 1
    n_workers = min(a.workers, len(todo))
    domains = (f"ROS domains {plan['base']}-{plan['base'] + n_workers - 1}" if n_workers > 1
               else f"ROS domain {plan['base']}")
    seeds = plan["seeds"]
    span = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}-{seeds[-1]}"
    print(f"table3: configurations {','.join(plan['configs'])} x {a.missions} missions ({span}): "
          f"{n_done} done, {len(todo)} to run"
          + (f" on {n_workers} workers, {domains}" if todo else ""), flush=True)

    keep_dds_local()              # inherited by the workers
    single_threaded_blas()
    writing, late = False, []     # late: the signals received once the outputs are being written

    def on_signal(signum, _frame):
        if writing:                   # the table and its figure are written whatever comes now
            late.append(signum)
            return
        raise Stop(signum)
    # explicit, also for SIGINT: a shell starts background jobs with SIGINT ignored
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code, failures, t0 = 0, [], time.monotonic()
    try:
        if todo:
            # every graph's compiled derivatives before the first mission (uav_agent.sqp_code):
            # otherwise the first missions of each would fly on the VM beside a compiler
            from uav_agent.mpc import build_sqp_libraries, describe_sqp_libraries, graph_fingerprint

            def prepare():
                print(describe_sqp_libraries(build_sqp_libraries([p for _, _, p in todo], a.workers)), flush=True)
                return [graph_fingerprint(p) for _, _, p in todo]
            _, failures = run_missions(todo, plan, a, out, n_done, prepare)
    except Stop as exc:
        code = 128 + int(exc.args[0])
    finally:
        writing = True                # from here a signal is noted, not raised into the outputs
    try:
        text, n_rec = write_outputs(plan, out, argv)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    code = code or (128 + late[0] if late else 0)
    print(text, end="")
    total = len(plan["missions"])
    if code:
        left = "the outputs written" if n_rec == total else "run the same command again to resume"
        print(f"interrupted after {time.monotonic() - t0:.0f} s: {n_rec} of {total} missions on disk; {left}",
              file=sys.stderr)
        return code
    if failures:
        print(f"{len(failures)} missions did not complete (run the same command again to retry): "
              + "; ".join(failures[:5]), file=sys.stderr)
        return 1
    print(f"{n_rec} missions; outputs in {out} (table3.md, missions.csv, table3.png)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
