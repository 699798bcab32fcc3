"""Where a lockstep tick's wall time goes: timestamps at fixed points of the nodes, and their reading.

A tick of a fleet over DDS is a chain: the simulator sends tick k (``FleetSim._publish_tick``),
each agent process takes it and its agents solve one after another (``UavAgent._solve``, the
plan itself ``AgentCore.plan``), every command reaches the simulator (``FleetSim._on_cmd``),
which steps the world and sends tick k + 1.  :func:`install` wraps those methods so that each
call leaves ``(CLOCK_MONOTONIC ns, thread CPU ns, point, tick, vehicle)`` behind (the clock is
the host's, so the marks of all processes on one host line up; the CPU is the marking thread's,
the node's executor thread), and :func:`analyse` turns a run's marks into medians over the ticks
of each link of the chain, wall time and, for a link that one thread spans, that thread's CPU:
where a tick's wall time goes, and how much of it the nodes' threads spend working.

Nothing in the nodes refers to this module.  ``bench_perf.py`` flies one traced mission
through run_fleet.py: it puts a ``sitecustomize`` calling :func:`install_from_env` on the node
processes' path (:func:`site_dir`) and names the directory for the marks in ``$FLEET_TICK_TRACE``;
each process writes ``trace_<pid>.tsv`` there as each of its nodes shuts down, and again when it
exits.  In one process (the tests), :func:`tracing` does the same and takes the wrappers off
again.  A mark costs about 2 microseconds (the thread's CPU clock is a system call), a tick's
20-30 marks a few per cent of a tick of 4 vehicles.
"""
from __future__ import annotations

import atexit
import contextlib
import importlib.abc
import importlib.util
import os
import sys
import statistics
import time
from collections import defaultdict
from pathlib import Path

ENV = "FLEET_TICK_TRACE"

# (class name, method, point, whose vehicle the mark carries): the simulator's marks carry its
# current tick and the method's first argument, when it has one (the command's sender); an
# agent's carry the method's first argument (the tick) and the named attribute (its vehicle)
_POINTS = (
    ("FleetSim", "_publish_tick", "send", None),
    ("FleetSim", "_on_cmd", "cmd", None),
    ("UavAgent", "_solve", "solve", "i"),
    ("AgentCore", "plan", "plan", "vehicle"),
)


class _Recorder:
    def __init__(self, out_dir: Path | None = None):
        self.marks: list[tuple[int, int, str, int, int]] = []
        self.undo: list[tuple[type, str, object]] = []
        self.out_dir = out_dir

    def replace(self, cls: type, method: str, around) -> None:
        """``cls.method`` (its own, from its ``__dict__``) replaced by ``around(original)``, once;
        :meth:`restore` puts it back."""
        if any(c is cls and m == method for c, m, _ in self.undo):
            return
        original = cls.__dict__[method]
        replaced = around(original)
        replaced.__wrapped__ = original
        setattr(cls, method, replaced)
        self.undo.append((cls, method, original))

    def wrap(self, cls: type, method: str, point: str, vehicle: str | None) -> None:
        marks = self.marks

        def tick_and_vehicle(obj, args):
            if vehicle is None:
                return obj.world.tick, args[0] if args and isinstance(args[0], int) else -1
            return args[0], getattr(obj, vehicle)

        def around(original):
            def traced(obj, *args, **kwargs):
                k, v = tick_and_vehicle(obj, args)
                marks.append((time.monotonic_ns(), time.thread_time_ns(), point + "+", k, v))
                try:
                    return original(obj, *args, **kwargs)
                finally:
                    marks.append((time.monotonic_ns(), time.thread_time_ns(), point + "-", k, v))
            return traced
        self.replace(cls, method, around)

    def wrap_class(self, cls: type) -> None:
        for name, method, point, vehicle in _POINTS:
            if cls.__name__ == name and method in cls.__dict__:
                self.wrap(cls, method, point, vehicle)
        if cls.__name__ == "UavAgent":
            # the planner's class, from the agent's own module (run as __main__ or imported)
            import uav_agent.core as core
            self.wrap_class(core.AgentCore)

    def dump_after_shutdown(self, cls: type) -> None:
        """Write the marks each time a node of ``cls`` has run its ``on_shutdown`` (its files
        written, its departure announced), as well as at the exit: a process whose teardown
        hangs is ended without its atexit handlers (fleet_cli.teardown), or killed by
        run_fleet.py once its grace is out, and its marks were lost with it."""
        owner = next(c for c in cls.__mro__ if "on_shutdown" in c.__dict__)

        def around(original):
            def on_shutdown(obj, *args, **kwargs):
                try:
                    return original(obj, *args, **kwargs)
                finally:
                    self.dump()
            return on_shutdown
        self.replace(owner, "on_shutdown", around)

    def restore(self) -> None:
        for cls, method, original in reversed(self.undo):
            setattr(cls, method, original)
        self.undo.clear()

    def dump(self, out_dir: Path | None = None) -> Path:
        path = Path(out_dir if out_dir is not None else self.out_dir) / f"trace_{os.getpid()}.tsv"
        path.write_text("".join(f"{t}\t{c}\t{p}\t{k}\t{v}\n" for t, c, p, k, v in self.marks))
        return path


def _hook_nodes(rec: _Recorder):
    """Wrap the traced classes when their first node is built: a node process runs its module as
    ``__main__`` (``python -m fleet_sim.node``), so the classes are known only then."""
    from rclpy.node import Node

    def around(original):
        def init(node, *args, **kwargs):
            for cls in type(node).__mro__:
                rec.wrap_class(cls)
            if rec.out_dir is not None and hasattr(type(node), "on_shutdown"):      # a fleet node's process
                rec.dump_after_shutdown(type(node))
            return original(node, *args, **kwargs)
        return init
    rec.replace(Node, "__init__", around)


def install(out_dir: str | Path) -> _Recorder:
    """Trace this process from now on; its marks go to ``out_dir`` as its nodes shut down and
    when it exits."""
    rec = _Recorder(Path(out_dir))
    _hook_nodes(rec)
    atexit.register(rec.dump)
    return rec


class _AfterImport(importlib.abc.MetaPathFinder):
    """Calls ``then`` once ``name`` has been imported, so that a process that never imports it
    (run_fleet.py itself) is left as it was."""

    def __init__(self, name: str, then):
        self.name, self.then = name, then

    def find_spec(self, fullname, path, target=None):
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)
        run, then = spec.loader.exec_module, self.then

        def exec_module(module):
            run(module)
            then()
        spec.loader.exec_module = exec_module
        return spec


def install_from_env() -> None:
    """:func:`install` into ``$FLEET_TICK_TRACE`` when it is set (the node processes'
    sitecustomize), once the process imports rclpy's nodes."""
    out = os.environ.get(ENV)
    if not out:
        return
    if "rclpy.node" in sys.modules:
        install(out)
    else:
        sys.meta_path.insert(0, _AfterImport("rclpy.node", lambda: install(out)))


@contextlib.contextmanager
def tracing(out_dir: str | Path):
    """Trace this process within the block (an in-process fleet), writing its marks at the end."""
    rec = _Recorder()
    _hook_nodes(rec)
    try:
        yield rec
    finally:
        rec.restore()
        rec.dump(Path(out_dir))


def site_dir(tmp: Path) -> Path:
    """A directory holding a ``sitecustomize`` that starts tracing in every process that has it on
    its ``PYTHONPATH`` (and ``$FLEET_TICK_TRACE`` set)."""
    d = Path(tmp) / "tick_trace_site"
    d.mkdir(parents=True, exist_ok=True)
    # this checkout last on the path: a process starts its sitecustomize before it has put its
    # own directory there
    root = Path(__file__).resolve().parents[1]
    (d / "sitecustomize.py").write_text(f"import sys\nsys.path.append({str(root)!r})\n"
                                        "from fleet_launch.tick_trace import install_from_env\n"
                                        "install_from_env()\n")
    return d


def read(trace_dir: str | Path) -> list[tuple[int, int, str, int, int, int]]:
    """Every mark of a run, from all its processes: (monotonic ns, thread CPU ns, point, tick,
    vehicle, the process's pid)."""
    out = []
    for f in Path(trace_dir).glob("trace_*.tsv"):
        pid = int(f.stem.split("_")[1])
        for line in f.read_text().splitlines():
            t, c, p, k, v = line.split("\t")
            out.append((int(t), int(c), p, int(k), int(v), pid))
    return out


# the links of a tick's chain, in the order analyse reports them
LINKS = (
    ("tick", "tick k sent to tick k + 1 sent"),
    ("sending", "the simulator sending a tick (status, clock, odometry)"),
    ("to_first_solve", "tick sent to the first agent's solve starting"),
    ("agents", "first solve starting to the last plan done (the agents, one after another in each process)"),
    ("plan", "one plan (AgentCore.plan)"),
    ("solve_rest", "one solve outside its plan (maps, predictions, messages)"),
    ("to_last_command", "last plan done to the simulator taking the last command"),
    ("stepping", "the last command taken to the next tick sent (the simulator's step)"),
)
# a whole tick of a node's thread, in CPU: what it spends besides the links above (taking and
# decoding messages, the executor, timers) is this less the links it spans
THREADS = (
    ("sim_thread", "the simulator's thread, tick k sent to tick k + 1 sent"),
    ("agent_thread", "an agent's share of its process's thread, its solve of tick k to its solve of k + 1"),
)


def analyse(marks: list[tuple[int, int, str, int, int, int]], skip: int = 5) -> dict:
    """Medians in ms over the ticks of each link of :data:`LINKS` (wall time, and for a link
    within one thread, ``cpu_median_ms``: that thread's CPU), and of each whole-tick thread of
    :data:`THREADS` (CPU); with how many ticks (solves) each covers.

    Ticks in the first and last ``skip`` are left out (start-up, the end; a quarter each of a
    shorter run).  A tick counts for a link only when it has every mark that link needs.  Per
    agent: ``plan`` and ``solve_rest`` are medians over every solve.  The first command callback
    that completes a tick is the one the simulator steps in, so ``to_last_command`` and
    ``stepping`` use the last ``cmd+`` mark of the tick.  An agent's thread share is its
    process's thread CPU over the tick divided by the agents traced in that process (a group
    solves its agents one after another on one thread; in-process, the simulator's work is on
    that thread too).
    """
    first: dict[tuple[str, int], tuple[int, int]] = {}
    last: dict[tuple[str, int], tuple[int, int]] = {}
    spans: dict[tuple[str, int, int], list[tuple[int, int, int]]] = defaultdict(list)
    agents_of: dict[int, set[int]] = defaultdict(set)
    for t, c, p, k, v, pid in sorted(marks):
        first.setdefault((p, k), (t, c))
        last[(p, k)] = (t, c)
        if p in ("solve+", "solve-", "plan+", "plan-"):
            spans[(p, k, v)].append((t, c, pid))
            agents_of[pid].add(v)
    ticks = sorted(k for (p, k) in first if p == "send+")
    skip = min(skip, len(ticks) // 4)
    ticks = ticks[skip:len(ticks) - skip]
    wall: dict[str, list[float]] = defaultdict(list)
    cpu: dict[str, list[float]] = defaultdict(list)

    def ms(a, b):
        return (b - a) / 1e6

    def both(name, a, b):
        """A link within one thread, from mark a to mark b ((wall ns, CPU ns) each)."""
        wall[name].append(ms(a[0], b[0]))
        cpu[name].append(ms(a[1], b[1]))
    for k in ticks:
        sent, nxt = first.get(("send+", k)), first.get(("send+", k + 1))
        if nxt is not None:
            wall["tick"].append(ms(sent[0], nxt[0]))
            cpu["sim_thread"].append(ms(sent[1], nxt[1]))       # the simulator's thread, all of the tick
        if ("send-", k) in first:
            both("sending", sent, first[("send-", k)])
        if ("solve+", k) in first:
            wall["to_first_solve"].append(ms(sent[0], first[("solve+", k)][0]))
        if ("solve+", k) in first and ("plan-", k) in last:
            wall["agents"].append(ms(first[("solve+", k)][0], last[("plan-", k)][0]))
        if ("plan-", k) in last and ("cmd+", k) in last:
            wall["to_last_command"].append(ms(last[("plan-", k)][0], last[("cmd+", k)][0]))
        if ("cmd+", k) in last and nxt is not None:
            both("stepping", last[("cmd+", k)], nxt)
    for (p, k, v), marks_at in spans.items():
        if p != "solve+" or k not in ticks:
            continue
        start = marks_at[0]
        s_end, p_start, p_end = spans.get(("solve-", k, v)), spans.get(("plan+", k, v)), spans.get(("plan-", k, v))
        if s_end and p_start and p_end:
            both("plan", p_start[0], p_end[0])
            wall["solve_rest"].append(ms(start[0], s_end[0][0]) - ms(p_start[0][0], p_end[0][0]))
            cpu["solve_rest"].append(ms(start[1], s_end[0][1]) - ms(p_start[0][1], p_end[0][1]))
        after = spans.get(("solve+", k + 1, v))
        if after and after[0][2] == start[2]:
            cpu["agent_thread"].append(ms(start[1], after[0][1]) / len(agents_of[start[2]]))

    def median(values):
        return statistics.median(values) if values else None
    out = {name: {"median_ms": median(wall[name]), "count": len(wall[name]),
                  "cpu_median_ms": median(cpu[name]) if name in cpu else None}    # one thread's links only
           for name, _ in LINKS}
    out.update({name: {"cpu_median_ms": median(cpu[name]), "count": len(cpu[name])} for name, _ in THREADS})
    return out


def besides(links: dict) -> dict:
    """From :func:`analyse`'s medians: the simulator's thread CPU a tick besides sending and
    stepping, and an agent's thread share besides its solve (ms; None without the figures).
    Medians subtracted: an account, not a median of differences."""
    def less(whole, *parts):
        values = [links[whole]["cpu_median_ms"]] + [links[p]["cpu_median_ms"] for p in parts]
        return None if any(v is None for v in values) else values[0] - sum(values[1:])
    return {"sim_ms": less("sim_thread", "sending", "stepping"), "agent_ms": less("agent_thread", "plan", "solve_rest")}
