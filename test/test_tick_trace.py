"""fleet_launch.tick_trace: the links of a tick read from marks, and marks left by a real fleet."""
from __future__ import annotations

import pytest

from fleet_core.params import MissionParams
from fleet_launch import tick_trace

MS = 1_000_000          # ns


def _tick(k: int, t0: int) -> list[tuple[int, str, int, int]]:
    """Tick k of two agents in one process, starting at t0 (ns), with hand-picked gaps (ms):
    sent 0-0.4, agent 0 solves 1.0-3.0 (plan 1.2-2.7), agent 1 solves 3.1-5.0 (plan 3.4-4.6),
    commands taken at 3.2 and 5.3, tick k + 1 sent at 6.0."""
    at = [(0.0, "send+", -1), (0.4, "send-", -1),
          (1.0, "solve+", 0), (1.2, "plan+", 0), (2.7, "plan-", 0), (3.0, "solve-", 0),
          (3.1, "solve+", 1), (3.2, "cmd+", 0), (3.4, "plan+", 1), (4.6, "plan-", 1), (5.0, "solve-", 1),
          (5.3, "cmd+", 1)]
    return [(t0 + int(ms * MS), point, k, v) for ms, point, v in at]


@pytest.mark.unit
def test_the_links_of_a_tick_are_read_from_its_marks():
    marks = [m for k in range(12) for m in _tick(k, k * 6 * MS)]
    links = tick_trace.analyse(marks, skip=2)
    got = {name: links[name]["median_ms"] for name, _ in tick_trace.LINKS}
    assert got == pytest.approx({"tick": 6.0, "sending": 0.4, "to_first_solve": 1.0, "agents": 3.6,
                                 "plan": 1.35, "solve_rest": 0.6, "to_last_command": 0.7, "stepping": 0.7})
    # ticks 2..9 count (the first and last two are left out)
    assert links["to_first_solve"]["count"] == 8 and links["tick"]["count"] == 8
    assert links["plan"]["count"] == 16


@pytest.mark.unit
def test_a_tick_without_its_marks_counts_for_no_link():
    marks = [m for k in range(12) for m in _tick(k, k * 6 * MS) if not (k == 6 and m[1].startswith("plan"))]
    links = tick_trace.analyse(marks, skip=2)
    assert links["agents"]["count"] == 7 and links["plan"]["count"] == 14
    assert links["tick"]["count"] == 8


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
    assert sum(1 for m in marks if m[1] == "send+") == s["ticks"] + 1          # ticks 0 .. 30
    assert sum(1 for m in marks if m[1] == "plan+") == 4 * s["ticks"]
    links = tick_trace.analyse(marks)
    # one executor: a tick holds its four solves, one after another
    assert links["agents"]["median_ms"] > 3 * links["plan"]["median_ms"] > 0
    assert links["tick"]["median_ms"] > links["agents"]["median_ms"]
