"""uav_msgs_py.node_main: a node stuck tearing down the middleware still leaves (fleet_cli.teardown),
signals while it builds, its executor, a node failing in a group, SIGUSR1's stack dump."""
import os
import select
import signal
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
import fleet_cli.teardown
fleet_cli.teardown.TEARDOWN_GRACE_S = 1.0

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


@pytest.mark.system
def test_a_teardown_stuck_with_the_gil_held_still_leaves_with_its_stacks(ros_domain):
    """rclpy's destroy calls hold the GIL, so a Fast DDS hang there stops every Python thread
    (the timer above could not run): faulthandler's watchdog ends the process, status 1, with
    the stack of the call it was stuck in."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    stuck_in_c = STUCK.replace("time.sleep(60)", "import ctypes; ctypes.PyDLL(None).sleep(60)  # GIL held")
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", stuck_in_c.format(root=str(ROOT))], capture_output=True,
                       text=True, timeout=90, env=env, check=False)
    took = time.monotonic() - t0
    assert r.returncode == 1, r.stderr
    assert "outputs written" in r.stdout
    assert "Timeout" in r.stderr and "in destroy_node" in r.stderr, r.stderr
    assert took < 15.0


SLOW_BUILD = """
import sys, time
sys.path.insert(0, {root!r})
import uav_msgs_py.node_main as nm

def build():                                   # a node that takes long to build (an agent's planner)
    print("building", flush=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30.0:
        sum(range(10000))
    print("built", flush=True)
    return []

sys.exit(nm.run_nodes(build))
"""


@pytest.mark.system
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_while_the_nodes_are_built_ends_the_process_at_once(ros_domain, sig, code):
    """No tick exists before the nodes are built, so a signal then does not wait for the build
    (run_fleet.py stopping a fleet whose member died at start-up waited out its 2 s grace)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    proc = subprocess.Popen([sys.executable, "-c", SLOW_BUILD.format(root=str(ROOT))], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout.readline().strip() == "building"
    proc.send_signal(sig)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=30)
    assert time.monotonic() - t0 < 5.0             # not the 30 s the build would have taken
    assert proc.returncode == code, err
    assert "built" not in out and "Traceback" not in err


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


@pytest.mark.system
@pytest.mark.parametrize("module", ["fleet_sim.node", "exit_allocator.node"])
def test_a_bad_mission_id_is_one_line_and_status_2(ros_domain, module):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", module, "--ros-args", "-p", "mission_id:=0123456789ABCDEF"],
                       capture_output=True, text=True, timeout=60, env=env, cwd=ROOT, check=False)
    assert r.returncode == 2
    assert r.stderr.strip() == "error: mission_id='0123456789ABCDEF': 16 lowercase hex digits, or '' (the simulator's)"


GROUP = """
import sys, time
sys.path.insert(0, {root!r})
import uav_msgs_py.node_main as nm
from uav_msgs_py.fleet_node import FleetNode

class Faulty(FleetNode):
    def __init__(self):
        super().__init__("faulty_node")
        self.create_timer(0.2, self.boom)
    def boom(self):
        raise RuntimeError("a bug")
    def on_shutdown(self, code):
        print(f"faulty down {{code}} at {{time.monotonic() - T0:.1f}}", flush=True)

class Steady(FleetNode):
    def __init__(self):
        super().__init__("steady_node")
        self.ticks = 0
        self.create_timer(0.1, self.tick)
    def tick(self):
        self.ticks += 1
        self.done = self.ticks >= 15
    def on_shutdown(self, code):
        print(f"steady down {{code}} after {{self.ticks}} ticks", flush=True)

T0 = time.monotonic()
sys.exit(nm.run_nodes(lambda: [Faulty(), Steady()]))
"""


@pytest.mark.system
def test_a_node_that_fails_leaves_alone_and_its_group_goes_on(ros_domain):
    """Two nodes in one process (as uav_agent.group runs K agents): a bug in one's callback ends
    that node only (logged, status 1, its on_shutdown at once); the other finishes its work; the
    process exits with the failed node's status."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    r = subprocess.run([sys.executable, "-c", GROUP.format(root=str(ROOT))], capture_output=True, text=True,
                       timeout=30, env=env)
    assert r.returncode == 1, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("faulty down 1 at 0.") and lines[1] == "steady down 0 after 15 ticks", r.stdout
    assert "callback failed, leaving" in r.stderr and "RuntimeError: a bug" in r.stderr


SWALLOWED = """
import os, signal, sys
sys.path.insert(0, {root!r})
# Python's own start, as for run_fleet.py's nodes (a pytest run as a shell's background job
# would have this process start with SIGINT ignored)
signal.signal(signal.SIGINT, signal.default_int_handler)
import uav_msgs_py.early_signals                 # what every node module imports first


class Finalised:
    def __del__(self):                         # code the interpreter runs for itself, as an
        os.kill(os.getpid(), signal.SIGINT)    # import lock's weakref callback: the
        for _ in range(1000):                  # KeyboardInterrupt raised here is only printed
            pass


Finalised()
print("imported on", flush=True)               # the default handler alone: the stop is lost here
import uav_msgs_py.node_main as nm


def build():
    print("built", flush=True)
    return []

sys.exit(nm.run_nodes(build))
"""


@pytest.mark.system
def test_a_sigint_swallowed_while_importing_still_stops_the_node(ros_domain):
    """A SIGINT whose KeyboardInterrupt the interpreter drops ("Exception ignored in ...") while
    a node process imports: run_nodes sees it was asked and leaves with 130, building nothing
    (2 of 53 start-up aborts had an allocator build its node and wait for SIGTERM; one log
    showed the dropped KeyboardInterrupt)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    r = subprocess.run([sys.executable, "-c", SWALLOWED.format(root=str(ROOT))], capture_output=True, text=True,
                       timeout=60, env=env, check=False)
    assert "Exception ignored" in r.stderr and "KeyboardInterrupt" in r.stderr     # it was swallowed
    assert r.stdout.splitlines() == ["imported on"], r.stdout
    assert r.returncode == 130, r.stderr


BUSY = """
import sys, time
sys.path.insert(0, {root!r})
import uav_msgs_py.node_main as nm
from uav_msgs_py.fleet_node import FleetNode

class Busy(FleetNode):
    def __init__(self):
        super().__init__("busy_node")
        self.t0 = time.monotonic()
        self.create_timer(0.05, self.inside_a_long_callback)

    def inside_a_long_callback(self):
        print("spinning", flush=True)
        time.sleep(0.5)                        # where the stack dump must find the node
        if time.monotonic() - self.t0 > 3.0:
            self.exit_code, self.done = 0, True

sys.exit(nm.run_node(Busy))
"""


@pytest.mark.system
def test_sigusr1_prints_where_a_node_waits_and_the_node_goes_on(ros_domain):
    """``kill -USR1`` on a node process: every thread's stack on stderr (the node's log), the
    waiting callback in it, and the node carries on to its own end (status 0, not killed)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    proc = subprocess.Popen([sys.executable, "-c", BUSY.format(root=str(ROOT))], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout.readline().strip() == "spinning"
    proc.send_signal(signal.SIGUSR1)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "Current thread" in err and "in inside_a_long_callback" in err, err
    assert out.count("spinning") >= 2                # it went on after the dump


LATE_USR1 = """
import faulthandler, os, signal, sys
sys.path.insert(0, {root!r})
from fleet_cli.children import stacks_on_sigusr1
# a fresh process's disposition, whatever this one inherited: run_fleet.main, called in-process by
# an earlier test, leaves USR1 ignored in pytest's process, and an ignored signal stays ignored
# across exec (then the bare case survived its USR1)
signal.signal(signal.SIGUSR1, signal.SIG_DFL)
if sys.argv[1] == "helper":
    stacks_on_sigusr1()
else:
    faulthandler.register(signal.SIGUSR1, all_threads=True)
os.kill(os.getpid(), signal.SIGUSR1)       # while registered: the stacks, and on
print("dumped", flush=True)
faulthandler.unregister(signal.SIGUSR1)    # what the interpreter's finalization does
os.kill(os.getpid(), signal.SIGUSR1)
print("survived", flush=True)
"""


@pytest.mark.unit
@pytest.mark.parametrize("how, code, lines", [("helper", 0, ["dumped", "survived"]), ("bare", -signal.SIGUSR1, ["dumped"])])
def test_a_usr1_as_the_process_finalizes_is_ignored_not_fatal(how, code, lines):
    """fleet_cli.children.stacks_on_sigusr1: the stacks while registered; once faulthandler has put
    the old disposition back (as at finalization) a USR1 is ignored.  Registered alone, the same
    signal then kills the process, as it killed a simulator whose mission had just ended."""
    r = subprocess.run([sys.executable, "-c", LATE_USR1.format(root=str(ROOT)), how], capture_output=True,
                       text=True, timeout=30, check=False)
    assert r.returncode == code and r.stdout.split() == lines, r.stderr
    assert "Current thread" in r.stderr


LEAVE = """
import atexit, ctypes, sys
sys.path.insert(0, {root!r})
from fleet_cli.teardown import exit_now

class Held:
    def __del__(self):                   # what the interpreter's finalization would call
        print("finalized")

held = Held()
atexit.register(lambda: print("atexit handler;", end=" "))
sys.stdout.write("python buffer;")       # no newline to a pipe: still buffered
sys.stdout.write(" ")
ctypes.CDLL(None).printf(b"c buffer;")   # C stdio to a pipe: buffered until flushed
exit_now(5)
print("after")
"""


@pytest.mark.unit
def test_exit_now_runs_the_atexit_handlers_flushes_both_buffers_and_skips_finalization():
    """fleet_cli.teardown.exit_now, as every node process leaves: the status it is given, the
    atexit handlers (tick_trace's dump) and everything still buffered, in Python or in C; and not
    the finalization (a module global's __del__ would print)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}     # buffered, as a node's log is
    r = subprocess.run([sys.executable, "-c", LEAVE.format(root=str(ROOT))], capture_output=True,
                       text=True, timeout=30, check=False, env=env)
    assert r.returncode == 5, r.stderr
    assert r.stdout == "python buffer; atexit handler; c buffer;", r.stdout


SELF_STOP = """
import os, signal, sys
sys.path.insert(0, {root!r})
import uav_msgs_py.node_main as nm
from uav_msgs_py.fleet_node import FleetNode

class Stopped(FleetNode):
    def __init__(self):
        super().__init__("stopped_node")
        self.create_timer(0.05, self.tick)

    def tick(self):
        before = self.stop_requested
        os.kill(os.getpid(), signal.{sig})
        print("before", before, "after", self.stop_requested, flush=True)

    def on_shutdown(self, code):
        print("left", code, self.stop_requested, flush=True)

sys.exit(nm.run_node(Stopped))
"""


@pytest.mark.system
@pytest.mark.parametrize("sig, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_marks_the_nodes_as_stopping_before_the_callback_goes_on(ros_domain, sig, code):
    """run_nodes: a SIGINT or SIGTERM sets every node's stop_requested at once, inside the
    callback it interrupts (what the simulator reads before it counts an agent that leaves with
    the mission as lost), and the process then leaves with 128 + the signal."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    r = subprocess.run([sys.executable, "-c", SELF_STOP.format(root=str(ROOT), sig=sig)], capture_output=True,
                       text=True, timeout=30, env=env, check=False)
    assert r.returncode == code, r.stderr
    assert r.stdout.split("\n")[:2] == ["before False after True", f"left {code} True"], r.stdout


READER_LEAVES = """
import sys, time
sys.path.insert(0, {root!r})
import uav_msgs_py.node_main as nm
from std_msgs.msg import Int32
from uav_msgs_py.fleet_node import FleetNode

class Reader(FleetNode):
    def __init__(self):
        super().__init__("leaving_reader")
        self.create_subscription(Int32, "/node_main_test/leave", self.heard, 10)

    def heard(self, msg):
        self.done = True

print("left", nm.run_node(Reader), flush=True)
time.sleep(60)                  # the process lives on; its reader must be gone all the same
"""


@pytest.mark.system
def test_a_process_that_has_left_run_nodes_has_no_reader_left_on_the_graph(ros_domain):
    """run_nodes shuts its executor down before it returns: the executor holds a destroyed
    node's subscriptions until it lets go, and a reader that outlives its node until the process
    exits may vanish unannounced (the simulator then waited out its 2 s for an acknowledgement of
    the final status that never came).  The child's node leaves at the first message; while the
    child still runs, the test's publisher sees its reader go."""
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Int32

    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    proc = subprocess.Popen([sys.executable, "-c", READER_LEAVES.format(root=str(ROOT))], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = rclpy.create_node("leave_probe", context=ctx)
    try:
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        pub = node.create_publisher(Int32, "/node_main_test/leave", reliable)
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        matched = pub.get_subscription_count() == 1
        assert matched, proc.stderr.read() if proc.poll() is not None else "never matched"
        line = ""
        while not line and time.monotonic() < deadline and proc.poll() is None:
            pub.publish(Int32(data=1))
            if select.select([proc.stdout], [], [], 0.1)[0]:
                line = proc.stdout.readline()         # run_node has returned
        assert line.split() == ["left", "0"], (line, proc.stderr.read() if proc.poll() is not None else "")
        while pub.get_subscription_count() != 0 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        # (the child's teardown watchdog, fleet_cli.teardown, ends it some seconds after it left)
        assert proc.poll() is None, "the child's reader stayed on the graph until the child ended"
        assert pub.get_subscription_count() == 0
    finally:
        proc.kill()
        proc.wait(timeout=10)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


ALWAYS_DUE = """
import sys, time
sys.path.insert(0, {root!r})
import uav_msgs_py.node_main as nm
from uav_msgs_py.fleet_node import FleetNode

class AlwaysDue(FleetNode):
    # a 50 ms timer whose callback takes 60 ms: an event is always ready, so a spell of the
    # executor can only end because the loop is asked to end it
    def __init__(self):
        super().__init__("always_due")
        self.calls = 0
        self.create_timer(0.05, self.tick)

    def tick(self):
        self.calls += 1
        time.sleep(0.06)
        if self.calls == 1:
            print("ticking", flush=True)
        if {done_after} and self.calls >= {done_after}:
            self.done = True

    def on_shutdown(self, code):
        print("left after", self.calls, flush=True)

sys.exit(nm.run_node(AlwaysDue))
"""


@pytest.mark.system
@pytest.mark.parametrize("how, code", [("done", 0), ("SIGINT", 130), ("SIGTERM", 143)])
def test_a_node_whose_events_never_stop_still_leaves_when_done_or_signalled(ros_domain, how, code):
    """run_nodes lets the EventsExecutor run callbacks in spells of up to SPELL_S, but this rclpy
    ends a spell at its deadline only if no event is ready then: a node that is done, or a
    signal, must end it themselves.  With events always ready (a timer slower than its period),
    the node leaves after its 5th call when it sets ``done``, and at once on a signal."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    script = ALWAYS_DUE.format(root=str(ROOT), done_after=5 if how == "done" else 0)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    try:
        assert proc.stdout.readline() == "ticking\n", proc.stderr.read() if proc.poll() is not None else ""
        if how != "done":
            time.sleep(0.5)
            proc.send_signal(getattr(signal, how))
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == code, err
    calls = int(out.split()[-1])
    if how == "done":
        assert calls == 5, out
    else:
        assert 5 <= calls <= 20, out              # signalled after 0.5 s, of 60 ms calls
