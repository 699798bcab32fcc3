"""The one ``main()`` every node uses: init, spin until done, clean shutdown.

SIGINT and SIGTERM only set a flag that the loop checks between spells of the executor (and
end the spell in progress), and every node's ``stop_requested`` (rclpy's own handlers are
off): an exception raised at an arbitrary bytecode could cut a simulator tick in half,
recorded but not counted, and the partial results written on the way out would disagree with
themselves.  While the nodes are still being built no tick exists and nothing has been
written, so a signal then ends the building at once (an agent builds its planner for a second
or more: run_fleet.py, stopping a fleet whose member died at start-up, would otherwise wait out
its SIGINT grace); one received while the process was still importing counts too
(:mod:`uav_msgs_py.early_signals`).  Like ros2/examples, ``rclpy.shutdown()`` and ``exit()`` are never
called from a callback (a node sets ``done`` instead), and ExternalShutdownException is
handled; the node's exit code is returned (128 + signal number when stopped by one).

SIGUSR1 prints the Python stack of every thread of the process to its stderr (the node's log
under run_fleet.py) and the process goes on: ``kill -USR1 <pid>`` shows where a node that
neither ticks nor leaves is waiting (py-spy, the usual tool, needs ptrace, which containers
often deny).
"""
from __future__ import annotations

import signal
import sys
import time

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from fleet_cli.children import stacks_on_sigusr1
from fleet_cli.ros_env import executor_choice
from fleet_cli.teardown import leave_if_stuck
from uav_msgs_py import early_signals
from uav_msgs_py.fleet_node import DEPARTURE_ACK_S

# the longest the loop leaves the EventsExecutor running callbacks before it looks at its nodes
# and signals again; a node that is done, or a signal, ends the spell at once (_Spells)
SPELL_S = 0.05


def run_node(factory, args=None) -> int:
    """Run the one node ``factory()`` makes; its exit code (see the module docstring)."""
    return run_nodes(lambda: [factory()], args)


def run_nodes(factory, args=None) -> int:
    """Run the nodes ``factory()`` makes, on one context (one DDS participant) and one executor,
    until every one is done (or a signal); the process's exit code is the first non-zero one
    of its nodes (0 when all succeed).

    A node that is done while the others go on (an agent declared lost, one whose callback
    failed: ``FleetNode`` turns that into exit status 1) is dropped on its own: its
    ``on_shutdown`` runs at once (it writes its files and announces its departure), and it
    stays on the executor, inert, until the process ends, since the EventsExecutor cannot take
    a node away with its events still queued (rclpy #1644).
    """
    stop = {"sig": None, "building": True, "nodes": [], "spells": None}

    def on_signal(signum, _frame):
        stop["sig"] = signum
        if stop["building"]:
            raise _StoppedWhileBuilding(signum)
        # before the callback in progress goes on: the handler runs at its next bytecode
        for n in stop["nodes"]:
            n.stop_requested = True
        if stop["spells"] is not None:
            stop["spells"].end()

    stacks_on_sigusr1()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    nodes: list = []
    shut: set[int] = set()
    code = 0
    executor = None
    try:
        try:
            early = early_signals.take()
            if early is not None:       # a SIGINT while the process imported, maybe swallowed
                return 128 + early
            executor = make_executor()
            nodes = list(factory())
            spells = _Spells(executor)
            for n in nodes:
                n.when_done = spells.end
            stop["nodes"], stop["spells"] = nodes, spells
            stop["building"] = False
        except (ValueError, ParameterException) as exc:   # invalid parameters: one readable line
            print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
            for n in nodes:
                n.destroy_node()
            nodes = []
            return 2
        except _StoppedWhileBuilding as stopped:
            code = 128 + stopped.signum           # what on_shutdown hears, if the build got that far
            return code
        for n in nodes:
            executor.add_node(n)
        while True:
            spells.renew()                # before the checks: an end() after them still counts
            if not rclpy.ok() or stop["sig"] is not None or all(n.done for n in nodes):
                break
            spells.spin()
            if len(nodes) > 1:
                for k, n in enumerate(nodes):
                    if n.done and k not in shut and not all(m.done for m in nodes):
                        shut.add(k)
                        n.on_shutdown(n.exit_code)
        if stop["sig"] is not None:
            code = 128 + int(stop["sig"])
        else:
            code = next((n.exit_code for n in nodes if n.exit_code != 0), 0)
    except ExternalShutdownException:
        code = 130
    finally:
        if nodes:
            try:
                for k, n in enumerate(nodes):
                    if k not in shut:
                        n.on_shutdown(code if stop["sig"] is not None or code == 130 else n.exit_code)
                # one wait for all the nodes' departures: a reader that never answers costs it once
                deadline = time.monotonic() + DEPARTURE_ACK_S
                for n in nodes:
                    n.wait_departure_acked(deadline - time.monotonic())
            finally:
                # everything the nodes owe is written: a teardown that hangs (Fast DDS, once in
                # some hundreds of missions) must not keep the process, nor run_fleet.py, waiting
                leave_if_stuck(code)
                for n in nodes:
                    n.destroy_node()
        if executor is not None:
            # a destroyed node's subscriptions live on while the executor holds them: their DDS
            # readers are deleted, and the other participants told, only when it lets go.  Its
            # destructor did that once nothing referred to it any more, which nothing ensured
            # (the exit, fleet_cli.teardown.exit_now, collects nothing): with the executor
            # referred to at the end, a reader vanished unannounced before acknowledging the
            # simulator's final status, and the simulator waited out its 2 s for it (6 quick
            # starts of 6; with it shut down here the wait took 8-42 ms in 8 of 8)
            executor.shutdown()
        rclpy.try_shutdown()
    return code


class _Spells:
    """How the loop hands its thread to the executor.

    The EventsExecutor runs every callback that comes due for up to SPELL_S in one call
    (``spin_until_future_complete``) instead of one callback a call (``spin_once``: a return into
    Python for every message and timer, each paying the call's set-up and the loop's checks).
    Six interleaved pairs of quick starts through run_fleet.py: the CPU outside the solves
    1.43-1.76x the solve CPU (median 1.55) with ``spin_once``, 1.31-1.54x (median 1.47) with
    spells; loop / (solve CPU / 2 cores) median 3.27 -> 3.09.

    This rclpy ends such a call at its deadline only if no event is ready then: with one always
    ready (a timer slower than its period, a flood on a topic) it would never return, and the loop
    would never see a node's end or a signal.  So the call waits on a future that :meth:`end`
    completes, which every node calls as it becomes done (``FleetNode.when_done``) and the signal
    handler calls too.  The SingleThreadedExecutor keeps ``spin_once``, whose wake-ups rebuild the
    wait set anyway."""

    def __init__(self, executor):
        self.executor = executor
        self._one_at_a_time = isinstance(executor, SingleThreadedExecutor)
        self._end = Future()

    def renew(self) -> None:
        if self._end.done():
            self._end = Future()

    def end(self) -> None:
        """End the spell in progress (or the next one) at once: from a callback or a signal
        handler, on the loop's thread."""
        if not self._end.done():
            self._end.set_result(None)

    def spin(self) -> None:
        if self._one_at_a_time:
            self.executor.spin_once(timeout_sec=0.1)
        else:
            self.executor.spin_until_future_complete(self._end, timeout_sec=SPELL_S)


class _StoppedWhileBuilding(BaseException):
    """A signal while the nodes are built (a BaseException, as KeyboardInterrupt: no library
    handler of Exception swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = int(signum)


def make_executor(context=None):
    """The executor a node process spins: rclpy's EventsExecutor unless ``$FLEET_EXECUTOR`` is
    ``single`` (SingleThreadedExecutor).

    Why: an agent hears every peer's cooperation update each tick, and they arrive one by one
    as the peers finish solving.  The SingleThreadedExecutor rebuilds its wait set in Python at
    every wake-up, so an agent's CPU per tick grew with the fleet (13.5 ms at n = 12, for a 4.9 ms
    solve); the EventsExecutor (C++, shipped with these Jazzy wheels as rclpy.experimental)
    dispatches each message without that: 9.1 ms (measured in the same conditions, 40 s missions
    through run_fleet.py).  Lockstep makes the trajectories identical with either.
    """
    if executor_choice() == "single":
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)
