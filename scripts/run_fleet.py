#!/usr/bin/env python3
"""Fly one mission: the simulator, the exit allocator and n agents, each its own OS process.

    python scripts/run_fleet.py --n 4 --seed 1 --config C --out runs/demo

Writes into --out: summary.json, trajectories.csv, mission.png, logs/<node>.log.  Any
mission parameter can be overridden with ``--set name=value`` (``--list-params`` shows
them with units and ranges).  A bad argument exits with status 2 and one line before any
node starts; Ctrl-C or SIGTERM stops every child (SIGINT, then SIGTERM, then SIGKILL to
its process group) and still writes the partial results.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fleet_core.params import MissionParams, all_specs, parse_overrides  # noqa: E402

STOP_GRACE_S = (2.0, 1.5, 1.0)     # after SIGINT, after SIGTERM, after SIGKILL


class OneLineParser(argparse.ArgumentParser):
    def error(self, message):       # one readable line, status 2 (argparse prints two)
        self.exit(2, f"{self.prog}: error: {message}\n")


def parse_args(argv):
    ap = OneLineParser(prog="run_fleet.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=None, help="number of UAVs (default 4)")
    ap.add_argument("--seed", type=int, default=None, help="scenario seed (default 1)")
    ap.add_argument("--duration", type=float, default=None, help="mission time in s (default 300)")
    ap.add_argument("--config", default=None, help="A, B, C or D (default C); D = C with reallocation")
    ap.add_argument("--exits", type=int, default=None, help="number of exits (default: one per UAV)")
    ap.add_argument("--capacity", type=int, default=None, help="vehicles each exit can shelter (default 1)")
    ap.add_argument("--realloc-period", type=float, default=None, help="s between reallocations in D (default 10)")
    ap.add_argument("--scenario", default=None, help="random (default) or crossing (Fig. 4)")
    ap.add_argument("--realtime", action="store_true", help="pace the simulator to the wall clock")
    ap.add_argument("--out", default=None, help="output directory (default runs/<config>_seed<seed>_n<n>)")
    ap.add_argument("--params-file", default=None, metavar="YAML",
                    help="ROS 2 parameter file (/**: ros__parameters: ...), passed to every node; "
                         "--set and the flags above override it")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override any mission parameter (repeatable)")
    ap.add_argument("--list-params", action="store_true", help="print every parameter and exit")
    ap.add_argument("--dump-params", action="store_true",
                    help="print the mission's parameters as a ROS 2 parameter file and exit")
    ap.add_argument("--quiet", action="store_true", help="no per-tick progress line")
    return ap.parse_args(argv)


def read_params_file(path: str) -> dict:
    """The mission parameters of a ROS 2 parameter file's ``/**`` section, checked."""
    import yaml
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ValueError(f"params file {path!r}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"params file {path!r} is not YAML: {str(exc).splitlines()[0]}") from None
    section = (doc or {}).get("/**", {}) if isinstance(doc, dict) else None
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters", {}), dict):
        raise ValueError(f"params file {path!r}: expected '/**: ros__parameters: {{name: value}}'")
    out = {}
    for name, value in section.get("ros__parameters", {}).items():
        if name in ("out_dir", "vehicle_id", "use_sim_time"):
            continue                      # set per node by the orchestrator
        s = all_specs().get(name)
        if s is None:
            raise ValueError(f"params file {path!r}: unknown parameter {name!r}")
        out[name] = s.check(value)
    return out


def build_params(a) -> dict:
    """Mission parameters from defaults, then --params-file, then --set and the flags.

    Returns the values that differ from the defaults' source (the file and the command
    line), which are what the nodes must be told on top of the file; ``MissionParams(**it)``
    is the mission."""
    values = read_params_file(a.params_file) if a.params_file else {}
    values.update(parse_overrides(a.set))
    for flag, name in (("n", "n_vehicles"), ("seed", "seed"), ("duration", "duration_s"),
                       ("config", "config"), ("scenario", "scenario"), ("exits", "n_exits"),
                       ("capacity", "exit_capacity"), ("realloc_period", "realloc_period_s")):
        v = getattr(a, flag)
        if v is not None:
            values[name] = all_specs()[name].check(v)
    if a.realtime:
        values["realtime"] = True
    MissionParams(**values)               # every relation between them checked here
    return values


def ros_value(v) -> str:
    """A value as rcl parses ``-p name:=value`` (YAML), keeping the declared type."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return "'" + v.replace("'", "''") + "'"     # YAML: '' is empty, '2' stays a string
    return str(v)


def ros_args(p: MissionParams, params_file: str | None, extra: dict) -> list[str]:
    """Every node gets the parameter file (if any) and then every mission value explicitly,
    so all agree with the orchestrator's view even where a file has node-specific sections."""
    out = ["--ros-args"]
    if params_file:
        out += ["--params-file", str(Path(params_file).resolve())]
    for k, v in {**p.to_dict(), **extra}.items():
        out += ["-p", f"{k}:={ros_value(v)}"]
    return out


def child_env() -> dict:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env["PYTHONUNBUFFERED"] = "1"
    # one process per node already fills the cores; BLAS thread pools would oversubscribe them
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM if the orchestrator dies, even by SIGKILL (Linux).

    Each child has its own session (so that a terminal's Ctrl-C reaches only the
    orchestrator, which then stops them in order); without this, an orchestrator killed
    outright would leave them running.
    """
    try:
        import ctypes
        ctypes.CDLL(None).prctl(1, int(signal.SIGTERM))      # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def start(name: str, module: str, args: list[str], logs: Path, env: dict) -> subprocess.Popen:
    log = open(logs / f"{name}.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=env, start_new_session=True, cwd=str(ROOT),
                            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
    proc.node_name = name
    proc.log = log
    return proc


def stop_all(procs: list[subprocess.Popen]) -> None:
    """SIGINT, then SIGTERM, then SIGKILL to each child's process group; reap all."""
    for sig, grace in zip((signal.SIGINT, signal.SIGTERM, signal.SIGKILL), STOP_GRACE_S):
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            break
        for p in alive:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            time.sleep(0.02)
    for p in procs:
        try:
            p.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            pass
        p.log.close()


def percentile_stats(values: list[float]) -> dict:
    import numpy as np
    if not values:
        return {"median": None, "p95": None, "max": None}
    a = np.asarray(values)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def finalise(out: Path, p: MissionParams, wall: float, interrupted: bool, sim_code) -> dict | None:
    from fleet_sim.report import plot_mission, summary_from_trajectories, write_json
    path = out / "summary.json"
    csv_path = out / "trajectories.csv"
    if path.exists():
        summary = json.loads(path.read_text())
    elif csv_path.exists():
        # the simulator died without a summary: rebuild one from the ticks it streamed
        summary = summary_from_trajectories(p, csv_path)
    else:
        return None
    solve, solve_cpu = [], []
    for f in sorted(out.glob("agent_*.json")):
        try:
            stats = json.loads(f.read_text())
            solve += stats["solve_ms"]
            solve_cpu += stats["solve_cpu_ms"]
        except (ValueError, KeyError):
            pass
    summary["wall_s"] = wall
    summary["mpc_solve_ms"] = percentile_stats(solve)
    summary["mpc_solve_cpu_ms"] = percentile_stats(solve_cpu)
    summary["interrupted"] = bool(summary.get("interrupted") or interrupted)
    summary["sim_exit_code"] = sim_code
    write_json(summary, path)
    if csv_path.stat().st_size > 100:
        plot_mission(out)
    return summary


def print_summary(s: dict, out: Path) -> None:
    m = s["mpc_solve_ms"]
    fmt = lambda v: "n/a" if v is None else f"{v:.2f}"
    print(f"mission  config {s['config']}  seed {s['seed']}  {s['n_vehicles']} UAVs  "
          f"{s['duration_s']:.0f} s  {'INTERRUPTED' if s['interrupted'] else 'complete'}")
    print(f"Expl     {s['expl_pct']:.1f} %")
    print(f"min sep  {s['min_separation_m']:.2f} m  (danger below {s['d_danger_m']} m: "
          f"{'YES' if s['danger'] else 'no'})")
    print("d_exit   " + "  ".join(f"uav_{i} {fmt(d)}" for i, d in enumerate(s["d_exit_m"])) +
          f"   mean {fmt(s['d_exit_mean_m'])} m")
    if s.get("config") == "D" or max(s.get("exit_occupancy_final", [1])) > 1:
        print("exits    " + "  ".join(f"#{j} {e['x']:.0f},{e['y']:.0f} cap {e['capacity']} holds "
                                      f"{s['exit_occupancy_final'][j]} (max {s['exit_occupancy_max'][j]})"
                                      for j, e in enumerate(s["exits"])))
        print("reassign " + "  ".join(f"uav_{i} {c}" for i, c in enumerate(s["reassignments"])) +
              f"   capacity exceeded: {'YES' if s['capacity_exceeded'] else 'never'}")
    if s.get("lost_vehicles"):
        print("lost     " + ", ".join(f"uav_{x['vehicle']} at tick {x['tick']}" for x in s["lost_vehicles"]))
    c = s["mpc_solve_cpu_ms"]
    print(f"wall     {s['wall_s']:.1f} s")
    print(f"MPC      per vehicle-step, wall ms: median {fmt(m['median'])}  p95 {fmt(m['p95'])}  "
          f"max {fmt(m['max'])};  CPU ms: median {fmt(c['median'])}  p95 {fmt(c['p95'])}")
    print(f"output   {out}")


def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    if a.list_params:
        for s in all_specs().values():
            rng = f"[{s.min}, {s.max}]" if s.min is not None else (",".join(s.choices) if s.choices else "")
            print(f"{s.name:22s} {s.default!s:>8} {s.unit:8s} {rng:22s} {s.description}")
        return 0
    try:
        p = MissionParams(**build_params(a))
        from fleet_sim.scenario import make_scenario
        make_scenario(p)               # an impossible scenario fails here, before any node starts
    except ValueError as exc:
        print(f"run_fleet.py: error: {exc}", file=sys.stderr)
        return 2
    if a.dump_params:
        from fleet_core.params import ros_params_yaml
        print(ros_params_yaml(p.to_dict()), end="")
        return 0
    out = Path(a.out or f"runs/{p.config}_seed{p.seed}_n{p.n_vehicles}").resolve()
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    for stale in list(out.glob("agent_*.json")) + [out / "summary.json"]:
        stale.unlink(missing_ok=True)
    env = child_env()
    stop = {"sig": None}

    def on_signal(signum, _frame):
        stop["sig"] = signum
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    procs = []
    t0 = time.monotonic()
    sim_code = None
    try:
        pf = a.params_file
        procs.append(start("fleet_sim", "fleet_sim.node", ros_args(p, pf, {"out_dir": str(out)}), logs, env))
        procs.append(start("exit_allocator", "exit_allocator.node", ros_args(p, pf, {}), logs, env))
        for i in range(p.n_vehicles):
            procs.append(start(f"uav_agent_{i}", "uav_agent.node",
                               ros_args(p, pf, {"vehicle_id": i, "out_dir": str(out)}) +
                               ["-r", f"__node:=uav_agent_{i}"], logs, env))
        sim = procs[0]
        print(f"started {len(procs)} processes (ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}); "
              f"logs in {logs}", flush=True)
        while stop["sig"] is None and sim.poll() is None:
            time.sleep(0.05)
        wall = time.monotonic() - t0
        sim_code = sim.poll()
        if stop["sig"] is None:
            # the others see the final status and leave on their own; after a simulator failure
            # they notice its silence within sim_timeout_s
            grace = 5.0 if sim_code == 0 else p.sim_timeout_s + 3.0
            deadline = time.monotonic() + grace
            while time.monotonic() < deadline and any(q.poll() is None for q in procs):
                time.sleep(0.05)
    finally:
        stop_all(procs)
        for s, h in old.items():
            signal.signal(s, h)
    interrupted = stop["sig"] is not None or sim_code != 0
    summary = finalise(out, p, wall, interrupted, sim_code)
    if summary is None:
        print(f"run_fleet.py: error: the simulator wrote no summary (exit code {sim_code}); "
              f"see {logs / 'fleet_sim.log'}", file=sys.stderr)
        return 1
    print_summary(summary, out)
    if stop["sig"] is not None:
        return 128 + int(stop["sig"])
    if sim_code != 0:
        why = f"killed by signal {-sim_code}" if sim_code is not None and sim_code < 0 else f"exit code {sim_code}"
        print(f"run_fleet.py: error: the simulator failed ({why}); results up to tick "
              f"{summary.get('ticks')} written, marked interrupted", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
