"""uav_msgs_py.node_main: a node stuck tearing down the middleware still leaves, with its code."""
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

STUCK = """
import sys, time
sys.path.insert(0, {root!r})
import uav_msgs_py.node_main as nm
from uav_msgs_py.fleet_node import FleetNode
nm.SHUTDOWN_GRACE_S = 1.0

class Stuck(FleetNode):
    def __init__(self):
        super().__init__("stuck_node")
        self.exit_code, self.done = 7, True     # its work is over at once

    def on_shutdown(self, code):
        print("outputs written", flush=True)

    def destroy_node(self):                    # what Fast DDS once did to the simulator
        time.sleep(60)

sys.exit(nm.run_node(Stuck))
"""


@pytest.mark.system
def test_a_node_stuck_in_teardown_leaves_after_the_grace_with_its_exit_code(ros_domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", STUCK.format(root=str(ROOT))], capture_output=True, text=True,
                       timeout=30, env=env)
    took = time.monotonic() - t0
    assert r.returncode == 7, r.stderr
    assert "outputs written" in r.stdout          # on_shutdown ran before the watchdog could fire
    assert took < 15.0                            # not the 60 s the teardown would have taken


@pytest.mark.ros
def test_the_executor_is_the_events_executor_unless_asked_otherwise(monkeypatch):
    import pytest
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    import uav_msgs_py.node_main as nm
    from fleet_cli.ros_env import EXECUTOR_ENV
    monkeypatch.delenv(EXECUTOR_ENV, raising=False)
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        assert type(nm.make_executor(ctx)).__name__ == "EventsExecutor"
        monkeypatch.setenv(EXECUTOR_ENV, "single")
        assert isinstance(nm.make_executor(ctx), SingleThreadedExecutor)
        monkeypatch.setenv(EXECUTOR_ENV, "multi")
        with pytest.raises(ValueError, match="expected events or single"):
            nm.make_executor(ctx)
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.system
def test_a_bad_executor_choice_is_one_line_and_status_2(ros_domain):
    code = ("import sys; sys.path.insert(0, {root!r}); import uav_msgs_py.node_main as nm; "
            "from uav_msgs_py.fleet_node import FleetNode; sys.exit(nm.run_node(lambda: FleetNode('n')))")
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), FLEET_EXECUTOR="multi")
    r = subprocess.run([sys.executable, "-c", code.format(root=str(ROOT))], capture_output=True, text=True,
                       timeout=30, env=env)
    assert r.returncode == 2
    assert r.stderr.strip() == "error: FLEET_EXECUTOR='multi': expected events or single"
