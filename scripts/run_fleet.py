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
# rmw_fastrtps's LOCALHOST range probes the unicast ports of 32 participant indices; with 34
# participants on one host the last two never discovered each other (measured, n = 32 agents)
LOCALHOST_PARTICIPANTS = 32


class OneLineParser(argparse.ArgumentParser):
    def error(self, message):       # one readable line, status 2 (argparse prints two)
        self.exit(2, f"{self.prog}: error: {message}\n")


def parse_args(argv):
    ap = OneLineParser(prog="run_fleet.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=None, help="number of UAVs (default 4)")
    ap.add_argument("--seed", type=int, default=None, help="scenario seed (default 1)")
    ap.add_argument("--duration", type=float, default=None, help="mission time in s (default 300)")
    ap.add_argument("--config", default=None, help="A, B, C, D (the paper's; D = C with reallocation), E (ours) "
                    "or L (the lawnmower peer); default C")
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
    ap.add_argument("--record", action="store_true",
                    help="record every topic into OUT/bag (rosbag2, MCAP); the mission waits for the recorder")
    ap.add_argument("--rviz", action="store_true", help="also start fleet_viz: RViz markers on /fleet/markers")
    ap.add_argument("--only", default=None, metavar="NODES",
                    help="start only these nodes on this host: sim, allocator, agents, agent=I or agent=I-J, "
                         "comma-separated (the others run elsewhere on the same ROS domain)")
    ap.add_argument("--discovery", choices=("localhost", "subnet"), default=None,
                    help="ROS 2 discovery range (default: $ROS_AUTOMATIC_DISCOVERY_RANGE, else localhost)")
    ap.add_argument("--peers", default=None, metavar="HOSTS",
                    help="static discovery peers (addresses or names, comma-separated) for networks "
                         "without multicast; sets ROS_STATIC_PEERS")
    ap.add_argument("--quiet", action="store_true", help="no per-tick progress line")
    return ap.parse_args(argv)


def parse_only(text: str | None, n: int) -> tuple[bool, bool, list[int]]:
    """(simulator?, allocator?, agent ids) this host starts; everything without --only."""
    if text is None:
        return True, True, list(range(n))
    sim = alloc = False
    agents: set[int] = set()
    for token in filter(None, (t.strip() for t in text.split(","))):
        if token == "sim":
            sim = True
        elif token == "allocator":
            alloc = True
        elif token == "agents":
            agents.update(range(n))
        elif token.startswith("agent="):
            lo, _, hi = token[6:].partition("-")
            try:
                ids = range(int(lo), int(hi or lo) + 1)
            except ValueError:
                raise ValueError(f"--only {token!r}: expected agent=I or agent=I-J") from None
            if not ids or ids.start < 0 or ids.stop > n:
                raise ValueError(f"--only {token!r}: agents are numbered 0..{n - 1}")
            agents.update(ids)
        else:
            raise ValueError(f"--only {token!r}: expected sim, allocator, agents, agent=I or agent=I-J")
    if not (sim or alloc or agents):
        raise ValueError("--only names no node")
    return sim, alloc, sorted(agents)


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


def child_env(discovery: str | None = None, peers: str | None = None) -> dict:
    env = dict(os.environ)
    if discovery is not None:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery.upper()
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if peers:
        # rmw's own variable: unicast discovery of these hosts, whatever the range
        env["ROS_STATIC_PEERS"] = ";".join(x.strip() for x in peers.split(",") if x.strip())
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


def fleet_node_names(p: MissionParams) -> set[str]:
    return {"fleet_sim", "exit_allocator", *(f"uav_agent_{i}" for i in range(p.n_vehicles))}


def wait_for_peers(p: MissionParams, procs: list, env: dict, stop: dict) -> bool:
    """A partial start (--only): wait until every fleet node is on the domain, saying who is
    still missing, for at most startup_timeout_s.  Returns False (after one error line) on
    timeout or a signal.

    The nodes would wait for each other anyway (the simulator before tick 0, the agents for
    the first tick); this is for the person at the terminal, who otherwise sees nothing
    while another host is not up yet.  A node seen once counts as there (a short mission can
    be over, and its nodes gone, before this watcher has discovered them all), and the wait
    ends as soon as one of this host's nodes is done."""
    import rclpy
    from rclpy.context import Context
    domain = int(env.get("ROS_DOMAIN_ID", "0") or 0)
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS") if k in env})
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("fleet_launcher_%d" % os.getpid(), context=ctx)
    try:
        expected = fleet_node_names(p)
        local = {q.node_name for q in procs}
        seen: set[str] = set()
        t0 = time.monotonic()
        said = None
        while stop["sig"] is None:
            seen |= set(node.get_node_names())
            missing = sorted(expected - seen)
            if any(q.poll() is not None for q in procs):
                return True                    # the mission ran (or a node failed): main() takes over
            if not missing:
                print(f"all {len(expected)} fleet nodes are on ROS_DOMAIN_ID={domain} "
                      f"({time.monotonic() - t0:.1f} s)", flush=True)
                return True
            if missing != said:
                remote = [m for m in missing if m not in local]
                print("waiting for " + ", ".join(missing) +
                      (f" ({len(remote)} expected from other hosts)" if remote else ""), flush=True)
                said = missing
            if time.monotonic() - t0 > p.startup_timeout_s:
                print(f"run_fleet.py: error: after {p.startup_timeout_s:.0f} s still missing on ROS_DOMAIN_ID="
                      f"{domain}: {', '.join(missing)} (same domain, seed and --discovery on every host?)",
                      file=sys.stderr)
                return False
            time.sleep(0.25)
        return False
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def percentile_stats(values: list[float]) -> dict:
    """The summary's median, p95 and max of solve times (fleet_sim.metrics.percentiles)."""
    from fleet_sim.metrics import percentiles
    return {k: v for k, v in percentiles(values).items() if k != "p99"}


def finalise(out: Path, p: MissionParams, wall: float, interrupted: bool, sim_code) -> dict | None:
    from fleet_sim.report import agent_solve_times, plot_mission, summary_from_trajectories, write_json
    path = out / "summary.json"
    csv_path = out / "trajectories.csv"
    if path.exists():
        summary = json.loads(path.read_text())
    elif csv_path.exists():
        # the simulator died without a summary: rebuild one from the ticks it streamed
        summary = summary_from_trajectories(p, csv_path)
    else:
        return None
    solve, solve_cpu = agent_solve_times(out)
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
    print(f"min sep  {fmt(s['min_separation_m'])} m  (danger below {s['d_danger_m']} m: "
          f"{'YES' if s['danger'] else 'no'})")
    print("d_exit   " + "  ".join(f"uav_{i} {fmt(d)}" for i, d in enumerate(s["d_exit_m"])) +
          f"   mean {fmt(s['d_exit_mean_m'])} m")
    if s.get("config") in ("D", "E") or max(s.get("exit_occupancy_final", [1])) > 1:
        print("exits    " + "  ".join(f"#{j} {e['x']:.0f},{e['y']:.0f} cap {e['capacity']} holds "
                                      f"{s['exit_occupancy_final'][j]} (max {s['exit_occupancy_max'][j]})"
                                      for j, e in enumerate(s["exits"])))
        print("reassign " + "  ".join(f"uav_{i} {c}" for i, c in enumerate(s["reassignments"])) +
              f"   capacity exceeded: {'YES' if s['capacity_exceeded'] else 'never'}")
    if s.get("lost_vehicles"):
        print("lost     " + ", ".join(f"uav_{x['vehicle']} at tick {x['tick']}" for x in s["lost_vehicles"]))
    c = s["mpc_solve_cpu_ms"]
    print(f"wall     {s['wall_s']:.1f} s")
    if m["median"] is None:
        print("MPC      n/a here (no agent_<i>.json in the output: the agents ran on other hosts)")
    else:
        print(f"MPC      per vehicle-step, wall ms: median {fmt(m['median'])}  p95 {fmt(m['p95'])}  "
              f"max {fmt(m['max'])};  CPU ms: median {fmt(c['median'])}  p95 {fmt(c['p95'])}")
    print(f"output   {out}")


# Fast DDS maps domain d to UDP ports 7400 + 250 d + ...: above 232 they leave the port range
MAX_DOMAIN_ID = 232


def check_domain(text: str | None) -> None:
    """ValueError unless ``$ROS_DOMAIN_ID`` is unset, empty or a whole number in 0..232 (else every
    node fails to create its participant and the mission only reports a missing summary)."""
    if text is None or not text.strip():
        return
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_DOMAIN_ID:
        raise ValueError(f"ROS_DOMAIN_ID={text!r}: expected a whole number in 0..{MAX_DOMAIN_ID} (Fast DDS's limit)")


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
        sim_here, alloc_here, agent_ids = parse_only(a.only, p.n_vehicles)
        check_domain(os.environ.get("ROS_DOMAIN_ID"))
        from uav_msgs_py.node_main import executor_choice
        executor_choice()              # the same check every node makes, once, before any starts
        if (a.record or a.rviz) and not sim_here:
            raise ValueError("--record and --rviz run on the simulator's host: add sim to --only")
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
    env = child_env(a.discovery, a.peers)
    partial = a.only is not None
    local_nodes = int(sim_here) + int(alloc_here) + len(agent_ids) + int(a.record) + int(a.rviz)
    if env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and local_nodes > LOCALHOST_PARTICIPANTS:
        print(f"run_fleet.py: warning: {local_nodes} nodes on this host, but Fast DDS's localhost discovery "
              f"reaches {LOCALHOST_PARTICIPANTS} participants: the last ones may never discover each other "
              f"(measured with 34); split the fleet across hosts or use --discovery subnet", file=sys.stderr)
    stop = {"sig": None}

    def on_signal(signum, _frame):
        stop["sig"] = signum
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    procs = []
    t0 = time.monotonic()
    sim_code = None
    try:
        pf = a.params_file
        sim = None
        if a.record:      # first, so that it is there when the simulator looks for it
            procs.append(start("fleet_recorder", "fleet_sim.recorder", ros_args(p, pf, {"out_dir": str(out)}),
                               logs, env))
        if sim_here:
            sim = start("fleet_sim", "fleet_sim.node", ros_args(p, pf, {
                "out_dir": str(out), "wait_for_nodes": "fleet_recorder" if a.record else ""}), logs, env)
            procs.append(sim)
        if alloc_here:
            procs.append(start("exit_allocator", "exit_allocator.node", ros_args(p, pf, {}), logs, env))
        if a.rviz:
            procs.append(start("fleet_viz", "fleet_sim.viz_node", ros_args(p, pf, {}), logs, env))
        for i in agent_ids:
            procs.append(start(f"uav_agent_{i}", "uav_agent.node",
                               ros_args(p, pf, {"vehicle_id": i, "out_dir": str(out)}) +
                               ["-r", f"__node:=uav_agent_{i}"], logs, env))
        print(f"started {len(procs)} processes (ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}, discovery "
              f"{env['ROS_AUTOMATIC_DISCOVERY_RANGE'].lower()}); logs in {logs}", flush=True)
        if partial and not wait_for_peers(p, procs, env, stop):
            return 128 + int(stop["sig"]) if stop["sig"] is not None else 3      # stopped by finally
        while stop["sig"] is None and (sim.poll() is None if sim is not None
                                       else any(q.poll() is None for q in procs)):
            time.sleep(0.05)
        wall = time.monotonic() - t0
        sim_code = sim.poll() if sim is not None else 0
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
    if sim is None:
        codes = {q.node_name: q.returncode for q in procs}
        print(f"this host's nodes are done in {wall:.1f} s: " +
              ", ".join(f"{name} exit {code}" for name, code in codes.items()) +
              "; the simulator's host writes the mission's results")
        if stop["sig"] is not None:
            return 128 + int(stop["sig"])
        return 0 if all(c == 0 for c in codes.values()) else 1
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
