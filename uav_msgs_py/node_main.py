"""The one ``main()`` every node uses: init, spin until done, clean shutdown.

SIGINT and SIGTERM only set a flag that the loop checks between spins, and every node's
``stop_requested`` (rclpy's own handlers are off): an exception raised at an arbitrary
bytecode could cut a simulator tick in half, recorded but not counted, and the partial
results written on the way out would disagree with themselves.  While the nodes are still
being built no tick exists and nothing has been written, so a signal then ends the building at
once (an agent builds its planner for a second or more: run_fleet.py, stopping a fleet whose
member died at start-up, would otherwise wait out its SIGINT grace); one received while the
process was still importing counts too (:mod:`uav_msgs_py.early_signals`).  Like ros2/examples, ``rclpy.shutdown()`` and ``exit()`` are never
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

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from fleet_cli.children import stacks_on_sigusr1
from fleet_cli.ros_env import executor_choice
from fleet_cli.teardown import leave_if_stuck
from uav_msgs_py import early_signals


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
    stop = {"sig": None, "building": True, "nodes": []}

    def on_signal(signum, _frame):
        stop["sig"] = signum
        if stop["building"]:
            raise _StoppedWhileBuilding(signum)
        # before the callback in progress goes on: the handler runs at its next bytecode
        for n in stop["nodes"]:
            n.stop_requested = True

    stacks_on_sigusr1()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    nodes: list = []
    shut: set[int] = set()
    code = 0
    try:
        try:
            early = early_signals.take()
            if early is not None:       # a SIGINT while the process imported, maybe swallowed
                return 128 + early
            executor = make_executor()
            nodes = list(factory())
            stop["nodes"] = nodes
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
        while rclpy.ok() and stop["sig"] is None and not all(n.done for n in nodes):
            executor.spin_once(timeout_sec=0.1)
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
            finally:
                # everything the nodes owe is written: a teardown that hangs (Fast DDS, once in
                # some hundreds of missions) must not keep the process, nor run_fleet.py, waiting
                leave_if_stuck(code)
                for n in nodes:
                    n.destroy_node()
        rclpy.try_shutdown()
    return code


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
