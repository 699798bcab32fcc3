"""fleet_launch.tick_trace: the links of a tick read from marks, and marks left by a real fleet."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from fleet_core.params import MissionParams
from fleet_launch import tick_trace

MS = 1_000_000          # ns
ROOT = Path(__file__).resolve().parents[1]


def _tick(k: int, t0: int) -> list[tuple[int, int, str, int, int, int]]:
    """Tick k of two agents in one process, starting at t0 (ns), with hand-picked gaps (ms):
    sent 0-0.4, agent 0 solves 1.0-3.0 (plan 1.2-2.7), agent 1 solves 3.1-5.0 (plan 3.4-4.6),
    commands taken at 3.2 and 5.3, tick k + 1 sent at 6.0.  The threads' CPU (ms): the
    simulator's (pid 100) 2.0 a tick, of which 0.3 sending and 0.5 before the last command;
    the agents' process's (pid 200) 5.0 a tick, its plans 1.3 and 1.1, its solves 1.6 each."""
    sim, agents = k * 2.0, k * 5.0
    at = [(0.0, sim, "send+", -1), (0.4, sim + 0.3, "send-", -1),
          (1.0, agents, "solve+", 0), (1.2, agents + 0.1, "plan+", 0), (2.7, agents + 1.4, "plan-", 0),
          (3.0, agents + 1.6, "solve-", 0),
          (3.1, agents + 1.7, "solve+", 1), (3.2, sim + 0.5, "cmd+", 0), (3.4, agents + 1.9, "plan+", 1),
          (4.6, agents + 3.0, "plan-", 1), (5.0, agents + 3.3, "solve-", 1),
          (5.3, sim + 0.8, "cmd+", 1)]
    return [(t0 + int(ms * MS), int(cpu * MS), point, k, v, 200 if v >= 0 and point[:-1] in ("solve", "plan") else 100)
            for ms, cpu, point, v in at]


@pytest.mark.unit
def test_the_links_of_a_tick_are_read_from_its_marks():
    marks = [m for k in range(12) for m in _tick(k, k * 6 * MS)]
    links = tick_trace.analyse(marks, skip=2)
    got = {name: links[name]["median_ms"] for name, _ in tick_trace.LINKS}
    assert got == pytest.approx({"tick": 6.0, "sending": 0.4, "to_first_solve": 1.0, "agents": 3.6,
                                 "plan": 1.35, "solve_rest": 0.6, "to_last_command": 0.7, "stepping": 0.7})
    cpu = {name: links[name]["cpu_median_ms"] for name, _ in tick_trace.LINKS + tick_trace.THREADS}
    # stepping: 2.0 - 0.8; solve_rest: 1.6 - 1.3 and 1.6 - 1.1; an agent's share: 5.0 / 2 agents
    assert cpu == pytest.approx({"tick": None, "sending": 0.3, "to_first_solve": None, "agents": None,
                                 "plan": 1.2, "solve_rest": 0.4, "to_last_command": None, "stepping": 1.2,
                                 "sim_thread": 2.0, "agent_thread": 2.5})
    assert tick_trace.besides(links) == pytest.approx({"sim_ms": 2.0 - 0.3 - 1.2, "agent_ms": 2.5 - 1.2 - 0.4})
    # ticks 2..9 count (the first and last two are left out)
    assert links["to_first_solve"]["count"] == 8 and links["tick"]["count"] == 8
    assert links["plan"]["count"] == 16 and links["agent_thread"]["count"] == 16
    assert links["sim_thread"]["count"] == 8


@pytest.mark.unit
def test_a_tick_without_its_marks_counts_for_no_link():
    marks = [m for k in range(12) for m in _tick(k, k * 6 * MS) if not (k == 6 and m[2].startswith("plan"))]
    links = tick_trace.analyse(marks, skip=2)
    assert links["agents"]["count"] == 7 and links["plan"]["count"] == 14
    assert links["tick"]["count"] == 8
    # the whole-tick share needs only the solves' starts
    assert links["agent_thread"]["count"] == 16


@pytest.mark.ros
def test_an_in_process_fleet_leaves_its_marks_and_the_nodes_are_as_before(tmp_path, ros_domain, run_inprocess):
    import fleet_sim.node as sim_node
    import rclpy.node
    from uav_agent.core import AgentCore
    init, plan = rclpy.node.Node.__init__, AgentCore.plan
    with tick_trace.tracing(tmp_path):
        s = run_inprocess(MissionParams(duration_s=30.0), domain_id=ros_domain)
    assert rclpy.node.Node.__init__ is init and AgentCore.plan is plan
    assert not hasattr(sim_node.FleetSim._publish_tick, "__wrapped__")
    marks = tick_trace.read(tmp_path)
    assert sum(1 for m in marks if m[2] == "send+") == s["ticks"] + 1          # ticks 0 .. 30
    assert sum(1 for m in marks if m[2] == "plan+") == 4 * s["ticks"]
    links = tick_trace.analyse(marks)
    # one executor: a tick holds its four solves, one after another
    assert links["agents"]["median_ms"] > 3 * links["plan"]["median_ms"] > 0
    assert links["tick"]["median_ms"] > links["agents"]["median_ms"]
    # a thread's CPU over a span is at most the span's wall time (clocks read 1 us apart)
    for name, _ in tick_trace.LINKS:
        if links[name]["cpu_median_ms"] is not None:
            assert 0 < links[name]["cpu_median_ms"] <= links[name]["median_ms"] + 0.01
    # one thread: a tick of it read from the simulator's sending or from an agent's solves
    # (the share of one of four) is the same tick
    assert 4 * links["agent_thread"]["cpu_median_ms"] == pytest.approx(links["sim_thread"]["cpu_median_ms"], rel=0.3)


GONE_AT_TEARDOWN = """
import os, sys
sys.path.insert(0, {root!r})
from fleet_launch import tick_trace
rec = tick_trace.install({out!r})
import rclpy
from rclpy.node import Node


class Leaving(Node):
    def on_shutdown(self, code):
        print("on_shutdown", code, flush=True)


rclpy.init()
node = Leaving("leaving")
rec.marks.append((1, 2, "send+", 0, -1))   # what a traced method leaves
node.on_shutdown(4)
os._exit(0)                                # as the teardown watchdog ends a process: no atexit
"""


@pytest.mark.ros
def test_a_process_ended_in_its_teardown_leaves_its_marks(tmp_path, ros_domain):
    """A traced node process writes its marks once its node has shut down, not only at exit: the
    teardown watchdog (fleet_cli.teardown) ends a hung process without its atexit handlers, and
    run_fleet.py kills one whose grace is out; a traced agent's marks were once missing so."""
    r = subprocess.run([sys.executable, "-c", GONE_AT_TEARDOWN.format(root=str(ROOT), out=str(tmp_path))],
                       capture_output=True, text=True, timeout=60, check=False,
                       env=dict(os.environ, ROS_DOMAIN_ID=str(ros_domain)))
    assert r.returncode == 0 and r.stdout.split() == ["on_shutdown", "4"], r.stderr
    assert [m[:5] for m in tick_trace.read(tmp_path)] == [(1, 2, "send+", 0, -1)]
