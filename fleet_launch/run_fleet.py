"""Fly one mission: the simulator, the exit allocator and n agents in OS processes of their own
(the agents ``--agents-per-process`` to a process, one process per CPU by default).

    python scripts/run_fleet.py --n 4 --seed 1 --config C --out runs/demo
    fleet-run --n 4 --seed 1 --config C --out runs/demo        # the same, as an entry point

Writes into --out: summary.json, trajectories.csv, mission.png, agent_<i>.json,
exit_allocator.json, logs/<node>.log.  Any
mission parameter can be overridden with ``--set name=value`` (``--list-params`` shows
them with units and ranges).  A bad argument exits with status 2 and one line before any
node starts; Ctrl-C or SIGTERM stops every child (SIGINT, then SIGTERM, then SIGKILL to
its process group) and still writes the partial results.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # first: a Ctrl-C while importing is one line, and not lost

# isort: split

import faulthandler
import json
import math
import os
import secrets
import signal
import statistics
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

from fleet_cli.args import OneLineParser, fail, prog_name, writable_dir
from fleet_cli.children import stacks_on_sigusr1
from fleet_cli.ros_env import check_domain, executor_choice, kernel_choice, rmw_choice, sqp_codegen_choice
from fleet_cli.shm import SHM_DIR, remove_zombie_segments
from fleet_cli.teardown import exit_now
from fleet_core.metrics import percentiles
from fleet_core.params import MissionParams, all_specs, ros_params_yaml
from fleet_results.figure import plot_mission
from fleet_results.solve_times import agent_solve_times
from fleet_sim.exit_status import REASONS as SIM_EXIT_REASONS
from fleet_sim.records import last_recorded_tick, summary_from_trajectories, write_json
from fleet_sim.scenario import make_scenario
from uav_msgs_py import codec, topics

from .mission_args import build_params, parse_only, ros_args
from .progress import Progress
from .supervise import TRANSPORTS, Launcher, check_transport, child_env, exit_status, start, stop_all, wait_for_peers

PROG, ENTRY_POINT = "run_fleet.py", "fleet-run"
# rmw_fastrtps's LOCALHOST range probes the unicast ports of 32 participant indices; with 34
# participants on one host the last two never discovered each other (measured, n = 32 agents)
LOCALHOST_PARTICIPANTS = 32


def parse_args(argv):
    ap = OneLineParser(prog=prog_name(PROG, ENTRY_POINT), description=__doc__.split("\n\n")[0])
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
    ap.add_argument("--preset", default=None, metavar="NAME",
                    help="a named set of parameters applied first: paper (the literal reading, README "
                         "\"Readings\"); --params-file, --set and the flags override it")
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
    ap.add_argument("--transport", choices=TRANSPORTS, default="shm",
                    help="how the node processes talk: shm (default: what rmw_fastrtps sets up, shared memory "
                         "between this host's processes) or udp (UDP alone, on 127.0.0.1 under localhost "
                         "discovery): a process frozen for over a second can come back deaf to some writers "
                         "over shared memory, never over UDP")
    ap.add_argument("--peers", default=None, metavar="HOSTS",
                    help="static discovery peers (addresses or names, comma-separated) for networks "
                         "without multicast; sets ROS_STATIC_PEERS")
    ap.add_argument("--agents-per-process", default="auto", metavar="K",
                    help="uav_agent nodes per OS process (one participant each process; default auto: "
                         "ceil(agents / CPUs), one agent process per CPU: 2 for 4 agents on 2 CPUs)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar (there is none either when stderr is not a terminal)")
    return ap.parse_args(argv)


def percentile_stats(values: list[float]) -> dict:
    """The summary's median, p95 and max of solve times (fleet_core.metrics.percentiles)."""
    return {k: v for k, v in percentiles(values).items() if k != "p99"}


class EarlyPlot:
    """mission.png drawn in a thread while the other nodes leave (about 0.8 s of matplotlib,
    measured, that no longer adds to the mission's wall time).  Started only once the simulator
    has exited with its summary written: the figure reads the summary's fixed fields and the
    trajectories, which are complete by then; the summary's later rewrite (finalise) replaces
    the file atomically.  An error is raised where the plot would have run (``join``)."""

    def __init__(self, out: Path):
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(out,), name="mission_plot", daemon=True)
        self._thread.start()

    def _run(self, out: Path) -> None:
        try:
            plot_mission(out)
        except BaseException as exc:  # noqa: BLE001 - raised again by join, in the main thread
            self.error = exc

    def join(self) -> None:
        self._thread.join()
        if self.error is not None:
            raise self.error

    @staticmethod
    def start_if_ready(out: Path, sim_code) -> EarlyPlot | None:
        if sim_code == 0 and (out / "summary.json").exists() and _worth_plotting(out / "trajectories.csv"):
            return EarlyPlot(out)
        return None


def _worth_plotting(csv_path: Path) -> bool:
    """Whether the trajectories hold more than their 47-byte header: something for mission.png
    to draw."""
    return csv_path.exists() and csv_path.stat().st_size > 100


def finalise(out: Path, p: MissionParams, wall: float, interrupted: bool, sim_code,
             plot: bool = True) -> dict | None:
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
    # a mission that flew all its ticks is complete, whatever stopped a process after the last
    # one (a Ctrl-C while the simulator was leaving)
    summary["interrupted"] = bool(summary.get("interrupted") or (interrupted and summary.get("ticks", 0) < p.n_ticks))
    summary["sim_exit_code"] = sim_code
    write_json(summary, path)
    if plot and _worth_plotting(csv_path):
        plot_mission(out)
    return summary


# a fleet larger than this gets the per-vehicle and per-exit lines of the summary as figures over
# the fleet (summary.json keeps every value): at n = 64 each line ran to some 1500 characters
SUMMARY_LIST_MAX = 8
D_EXIT_FAR_M = 1.0        # the summary names the vehicles that ended farther than this from their exit


def print_summary(s: dict, out: Path, p: MissionParams) -> None:
    m = s["mpc_solve_ms"]
    fmt = lambda v: "n/a" if v is None else f"{v:.2f}"
    print(f"mission  config {s['config']}  seed {s['seed']}  {s['n_vehicles']} UAVs  "
          f"{s['duration_s']:.0f} s  {'INTERRUPTED' if s['interrupted'] else 'complete'}")
    print(f"Expl     {s['expl_pct']:.1f} %")
    sep = "n/a (one vehicle)" if s["min_separation_m"] is None else f"{s['min_separation_m']:.2f} m"
    print(f"min sep  {sep}  (danger below {s['d_danger_m']} m: {'YES' if s['danger'] else 'no'})")
    listed = s["n_vehicles"] <= SUMMARY_LIST_MAX
    if listed:
        print("d_exit   " + "  ".join(f"uav_{i} {fmt(d)}" for i, d in enumerate(s["d_exit_m"])) +
              f"   mean {fmt(s['d_exit_mean_m'])} m")
    else:
        print("d_exit   " + _d_exit_figures(s["d_exit_m"]) + f"   mean {fmt(s['d_exit_mean_m'])} m")
    if p.reallocates or max(s.get("exit_occupancy_final", [1])) > 1:
        if listed:
            print("exits    " + "  ".join(f"#{j} {e['x']:.0f},{e['y']:.0f} cap {e['capacity']} holds "
                                          f"{s['exit_occupancy_final'][j]} (max {s['exit_occupancy_max'][j]})"
                                          for j, e in enumerate(s["exits"])))
            moves = "  ".join(f"uav_{i} {c}" for i, c in enumerate(s["reassignments"]))
        else:
            final = s["exit_occupancy_final"]
            print(f"exits    {len(final)}, room for {sum(e['capacity'] for e in s['exits'])}: "
                  f"{sum(1 for h in final if h)} occupied at the end, {final.count(0)} empty; most at one "
                  f"exit {max(final)} (at any tick {max(s['exit_occupancy_max'])})")
            moved = [c for c in s["reassignments"] if c]
            moves = f"{len(moved)} of {len(s['reassignments'])} vehicles moved, {sum(moved)} moves"
        print(f"reassign {moves}   capacity exceeded: {'YES' if s['capacity_exceeded'] else 'never'}")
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


def _d_exit_figures(d_exit: list) -> str:
    """A large fleet's final distances to the exits in one line: median, the farthest, and the
    vehicles beyond D_EXIT_FAR_M (the first few named); None for a vehicle that was lost."""
    known = [(d, i) for i, d in enumerate(d_exit) if d is not None]
    if not known:
        return "n/a"
    far = sorted(((d, i) for d, i in known if d > D_EXIT_FAR_M), reverse=True)
    named = ", ".join(f"uav_{i} {d:.2f}" for d, i in far[:4]) + (", ..." if len(far) > 4 else "")
    return (f"median {statistics.median(d for d, _ in known):.2f}  {len(far)} of {len(known)} beyond "
            f"{D_EXIT_FAR_M:g} m" + (f" ({named})" if far else ""))


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask, which a container or taskset can
    narrow), else the machine's count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def agents_per_process(text: str, n_agents: int, cpus: int | None = None) -> int:
    """``--agents-per-process``: a whole number >= 1, or ``auto``: ceil(n / CPUs), one agent
    process per CPU (``usable_cpus``).

    Why one per CPU: a solve takes about 1 ms, so what a tick costs beyond it is mostly each
    process's share of the middleware (waking for and taking every peer's update, publishing,
    Fast DDS's threads), paid once per process for all its agents (uav_agent.group.SharedReaders).
    Measured on 2 CPUs, the mission loop was shortest with two agent processes at every size
    tried: 4 agents 1.68-2.49 s with K = 2 against 1.99-2.83 (K = 1) and 2.21-2.83 (K = 4);
    8 agents 1.32 s (K = 4) against 1.61-1.72 (K = 2) and 1.71-1.87 (K = 8); 16 and 32 alike.
    Fewer processes also start sooner (each imports numba, CasADi and rclpy) and hold less
    memory; an agent process that dies takes its K vehicles with it (--agents-per-process 1
    gives each vehicle its own process, as each UAV has its own computer).
    """
    if text.strip().lower() == "auto":
        return max(1, math.ceil(n_agents / (cpus or usable_cpus())))
    try:
        k = int(text)
    except ValueError:
        k = 0
    if k < 1:
        raise ValueError(f"--agents-per-process {text!r}: expected a whole number >= 1 or auto")
    return k


def agent_groups(ids: list[int], per_process: int) -> list[list[int]]:
    """This host's agents, ``per_process`` to a process, in id order."""
    return [ids[k:k + per_process] for k in range(0, len(ids), per_process)]


@dataclass(frozen=True)
class HostPlan:
    """What this host runs (``--only``, ``--agents-per-process``): the simulator, the
    allocator, and its agents grouped per OS process (``agent_groups``)."""
    sim: bool
    allocator: bool
    groups: tuple[tuple[int, ...], ...]

    @classmethod
    def of(cls, sim: bool, allocator: bool, agent_ids: list[int], per_process: int) -> HostPlan:
        return cls(sim, allocator, tuple(tuple(g) for g in agent_groups(agent_ids, per_process)))

    def participants(self, record: bool, rviz: bool) -> int:
        """The DDS participants this host starts, + 1 for run_fleet.py's own (the Launcher)."""
        return int(self.sim) + int(self.allocator) + len(self.groups) + int(record) + int(rviz) + 1


class StartupFailure(Exception):
    """A node process exited before the mission was under way."""

    def __init__(self, proc):
        super().__init__(proc.node_name)
        self.proc = proc


def watch_mission(sim, procs: list, stop: dict, csv_path: Path, n_ticks: int, show: bool, launcher,
                  started: bool) -> None:
    """Wait while the mission runs (the simulator's process; without one, this host's nodes
    until one of them leaves with status 0 or all have left),
    with a progress bar of the ticks the simulator has streamed to ``trajectories.csv``.

    A child that exits is announced on ``/fleet/departures`` at once (by ``launcher``), so the
    others stop waiting for it; one that exits before the mission is under way (``started``
    false and no tick recorded yet) raises :class:`StartupFailure`.  The bar (on stderr; none
    when stderr is not a terminal or with ``--quiet``) is the only thing this process writes
    meanwhile: every node logs into its own file, so no log line can tear it."""
    if sim is not None:
        running = lambda: sim.poll() is None
    else:
        # a fleet node leaves with status 0 only when the mission is over (its final status, or
        # the simulator leaving cleanly): the others then get the grace they get on the
        # simulator's host, so that one stuck leaving cannot keep this host waiting for ever
        running = lambda: (all(q.returncode != 0 for q in procs if q.poll() is not None and q.roles)
                           and any(q.poll() is None for q in procs))
    bar = Progress(n_ticks, unit="tick", desc="mission", enabled=show and sim is not None,
                   lines_when_not_a_tty=False)
    try:
        while stop["sig"] is None:
            tick = last_recorded_tick(csv_path) if sim is not None else None
            started = started or tick is not None
            for q in procs:
                if q.poll() is not None and not q.announced:
                    launcher.announce(q)
                    # status 0 is a node that flew its mission (a short one can end before this
                    # host has seen every node of the other hosts), never a start-up failure
                    if not started and q.roles and q.returncode != 0:
                        raise StartupFailure(q)
            if not running():
                break
            if tick is not None:
                bar.advance_to(tick)
            time.sleep(0.05)
    finally:
        bar.close()


def main(argv=None) -> int:
    prog = prog_name(PROG, ENTRY_POINT)
    a = parse_args(sys.argv[1:] if argv is None else argv)
    if a.list_params:
        for s in all_specs().values():
            rng = f"[{s.min}, {s.max}]" if s.min is not None else (",".join(s.choices) if s.choices else "")
            print(f"{s.name:22s} {s.default!s:>8} {s.unit:8s} {rng:22s} {s.description}")
        return 0
    try:
        p = MissionParams(**build_params(a))
        make_scenario(p)               # an impossible scenario fails here, before any node starts
        sim_here, alloc_here, agent_ids = parse_only(a.only, p.n_vehicles)
        check_domain(os.environ.get("ROS_DOMAIN_ID"))
        rmw_choice()
        executor_choice()              # the same checks every node makes, once, before any starts
        kernel_choice()
        sqp_codegen_choice()
        if (a.record or a.rviz) and not sim_here:
            raise ValueError("--record and --rviz run on the simulator's host: add sim to --only")
        here = HostPlan.of(sim_here, alloc_here, agent_ids, agents_per_process(a.agents_per_process, len(agent_ids)))
        discovery = discovery_range(a).upper()
        check_transport(a.transport, discovery, os.environ, a.peers)
        participants = here.participants(a.record, a.rviz)
        if discovery == "LOCALHOST" and participants > LOCALHOST_PARTICIPANTS:
            # the last ones would never discover each other and plan blind (measured with 34)
            raise ValueError(f"{participants} DDS participants on this host, but Fast DDS's localhost discovery "
                             f"reaches {LOCALHOST_PARTICIPANTS}: use a larger --agents-per-process, split the fleet "
                             f"across hosts, or --discovery subnet")
        if not a.dump_params:
            mission_dir(a, p)            # last: nothing is made for a command line refused above
    except ValueError as exc:
        return fail(prog, str(exc))
    if a.dump_params:
        print(ros_params_yaml(p.to_dict()), end="")
        return 0
    stop = {"sig": None}

    def on_signal(signum, _frame):
        stop["sig"] = signum
    # in place until main returns: a signal while the results are written is noted, not raised
    # into the middle of them
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    # as in every node process: kill -USR1 prints where this process waits, and it goes on (on
    # the process's own stderr: sys.stderr may be a test's StringIO, which has no descriptor)
    stacks_on_sigusr1(file=sys.__stderr__)
    launchers: list = []
    code = 1
    try:
        early = uav_msgs_py.early_signals.take()
        if early is not None:        # a Ctrl-C while importing, whose KeyboardInterrupt Python dropped
            print(f"{prog}: interrupted", file=sys.stderr)
            return 128 + early
        code = _fly(a, p, prog, stop, here, launchers)
        return code
    finally:
        for launcher in launchers:
            launcher.close(code)
        faulthandler.unregister(signal.SIGUSR1)          # USR1 stays ignored (stacks_on_sigusr1)
        for s, h in old.items():
            signal.signal(s, h)


def discovery_range(a) -> str:
    """The discovery range the mission asks for, lower case: ``--discovery``, else
    ``$ROS_AUTOMATIC_DISCOVERY_RANGE``, else localhost (what the node processes get, but for
    ``--transport udp``, which keeps localhost its own way: supervise.child_env)."""
    return (a.discovery or os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") or "localhost").lower()


def mission_dir(a, p: MissionParams) -> Path:
    """``--out`` (default ``runs/<config>_seed<seed>_n<n>``), made with its ``logs`` and checked
    writable: ValueError before any node starts if it cannot be."""
    out = writable_dir(a.out or f"runs/{p.config}_seed{p.seed}_n{p.n_vehicles}", "--out")
    writable_dir(out / "logs", "--out")
    return out


def _fly(a, p: MissionParams, prog: str, stop: dict, here: HostPlan, launchers: list) -> int:
    """The mission of ``main``, its children and its results; ``stop["sig"]``: a signal received.
    This host's Launcher is left in ``launchers``, flushed, for ``main`` to close after the
    results (a teardown that hangs is bounded by ending the process: never before them)."""
    out = mission_dir(a, p)
    logs = out / "logs"
    for stale in list(out.glob("agent_*.json")) + [out / n for n in ("summary.json", "mission.png", "exit_allocator.json")]:
        stale.unlink(missing_ok=True)
    # killed processes' Fast DDS segments would stay in the host's memory for good (fleet_cli.shm)
    removed, freed = remove_zombie_segments()
    if removed:
        print(f"removed {removed} Fast DDS shared-memory segment{'s' if removed > 1 else ''} "
              f"({freed / 2**20:.1f} MiB) that killed processes had left in {SHM_DIR}", flush=True)
    env = child_env(a.discovery, a.peers, a.transport, logs)
    partial = a.only is not None
    procs = []
    t0 = time.monotonic()
    sim_code = None
    launcher = None
    plotter = None
    # the mission's id, drawn where its simulator runs and handed to every node started here (the
    # simulator announces it; a node elsewhere takes it from that announcement): departures are
    # stamped with it, so that another mission's on the domain change nothing here
    mission = {"mission_id": secrets.token_hex(8)} if here.sim else {}

    def node_args(extra: dict) -> list[str]:
        """A child's ROS arguments: every mission value, then ``extra`` and the mission's id."""
        return ros_args(p, a.params_file, {**extra, **mission})
    try:
        sim = None
        if a.record:      # first, so that it is there when the simulator looks for it
            procs.append(start(topics.RECORDER_NODE, "fleet_record.node", node_args({"out_dir": str(out)}), logs, env))
        if here.sim:
            sim = start(topics.SIM_NODE, "fleet_sim.node", node_args({
                "out_dir": str(out), "wait_for_nodes": topics.RECORDER_NODE if a.record else ""}),
                logs, env, [(codec.SIMULATOR, 0)])
            procs.append(sim)
        if here.allocator:
            procs.append(start(topics.ALLOCATOR_NODE, "exit_allocator.node", node_args({"out_dir": str(out)}),
                               logs, env, [(codec.ALLOCATOR, 0)]))
        if a.rviz:
            procs.append(start(topics.VIZ_NODE, "fleet_viz.node", node_args({}), logs, env))
        for ids in here.groups:
            names = [topics.agent_node_name(i) for i in ids]
            if len(ids) == 1:            # one node per process: the node's own executable
                procs.append(start(names[0], "uav_agent.node",
                                   node_args({"vehicle_id": ids[0], "out_dir": str(out)}) +
                                   ["-r", f"__node:={names[0]}"], logs, env, [(codec.AGENT, ids[0])]))
            else:
                procs.append(start(f"uav_agents_{ids[0]}-{ids[-1]}", "uav_agent.group",
                                   ["--ids", ",".join(map(str, ids)), *node_args({"out_dir": str(out)})],
                                   logs, env, [(codec.AGENT, i) for i in ids], names))
        # after the children: its rclpy start-up overlaps theirs (a child that exits meanwhile is
        # still seen, and announced, by the first look of watch_mission)
        launcher = Launcher(env, mission.get("mission_id"))
        launchers.append(launcher)
        print(f"started {len(procs)} processes (ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}, discovery "
              f"{discovery_range(a)}{', UDP only' if a.transport == 'udp' else ''}); logs in {logs}", flush=True)
        seen_all = False
        if partial:
            seen = wait_for_peers(p, procs, launcher, stop, prog)
            if seen in ("timeout", "signal"):
                return 128 + int(stop["sig"]) if stop["sig"] is not None else 3      # stopped by finally
            seen_all = seen == "all"
        # without the simulator here, start-up ends once every fleet node was seen on the graph
        watch_mission(sim, procs, stop, out / "trajectories.csv", p.n_ticks, not a.quiet, launcher,
                      started=seen_all and sim is None)
        wall = time.monotonic() - t0
        cut_short = stop["sig"] is not None        # a signal later (while the others leave) is not the mission's
        sim_code = sim.poll() if sim is not None else 0
        if stop["sig"] is None and sim is not None:
            plotter = EarlyPlot.start_if_ready(out, sim_code)
        if stop["sig"] is None:
            # the others see the final status and leave on their own; after a simulator failure
            # they notice its silence within sim_timeout_s
            grace = 5.0 if sim_code == 0 else p.sim_timeout_s + 3.0
            deadline = time.monotonic() + grace
            while time.monotonic() < deadline and stop["sig"] is None and any(q.poll() is None for q in procs):
                time.sleep(0.05)
    except StartupFailure as failed:
        q = failed.proc
        stop_all(procs)
        why = SIM_EXIT_REASONS.get(q.returncode) if q is sim else None
        return fail(prog, f"{q.node_name} exited with status {exit_status(q.returncode)} during start-up "
                    f"({why + ': ' if why else ''}see {logs / (q.node_name + '.log')}); stopped the others", 3)
    finally:
        stop_all(procs)
        if launcher is not None:
            launcher.flush()
    if sim is None:
        codes = {q.node_name: q.returncode for q in procs}
        print(f"this host's nodes are done in {wall:.1f} s: " +
              ", ".join(f"{name} exit {code}" for name, code in codes.items()) +
              "; the simulator's host writes the mission's results")
        if stop["sig"] is not None:
            return 128 + int(stop["sig"])
        return 0 if all(c == 0 for c in codes.values()) else 1
    if sim_code is None:             # still running when a signal ended the watch: stopped since
        sim_code = sim.returncode
    interrupted = cut_short or sim_code != 0
    # a signal from here on waits for the files (on_signal only notes it); one after a complete
    # mission skips its figure, one that cut the mission short still gets the partial one
    summary = finalise(out, p, wall, interrupted, sim_code, plot=plotter is None and (cut_short or stop["sig"] is None))
    if plotter is not None:
        plotter.join()
    if cut_short and (summary is None or not summary.get("ticks")):
        # Ctrl-C during start-up: the user's stop, not a failure, and no tick to report (the
        # simulator, if it was up, wrote its empty records)
        print(f"{prog}: interrupted during start-up: no tick flown (logs in {logs})", file=sys.stderr)
        return 128 + int(stop["sig"])
    if summary is None:
        return fail(prog, f"the simulator wrote no summary (exit code {sim_code}); see {logs / 'fleet_sim.log'}", 1)
    print_summary(summary, out, p)
    if stop["sig"] is not None:
        return 128 + int(stop["sig"])
    if sim_code != 0:
        why = f"killed by signal {-sim_code}" if sim_code is not None and sim_code < 0 else f"exit code {sim_code}"
        if sim_code in SIM_EXIT_REASONS:
            why += f": {SIM_EXIT_REASONS[sim_code]}, see {logs / 'fleet_sim.log'}"
        return fail(prog, f"the simulator failed ({why}); results up to tick {summary.get('ticks')} written, "
                    f"marked interrupted", 1)
    return 0


def cli() -> NoReturn:
    """The ``fleet-run`` command and ``scripts/run_fleet.py``: :func:`main`, then the process ends
    at once (fleet_cli.teardown.exit_now) instead of taking its imports apart first."""
    exit_now(main())


if __name__ == "__main__":
    cli()
