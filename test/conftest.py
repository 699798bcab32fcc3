import itertools
import os
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# DDS stays on this machine unless the user asked otherwise
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# no background compiles of the SQP's derivatives (uav_agent.sqp_code) under the tests: the suite
# builds planners of a dozen graphs, and 12 s of compiler per graph would compete with missions
# whose timeouts are a second; test_sqp_code builds and checks the compiled path itself
os.environ.setdefault("FLEET_SQP_CODEGEN", "off")
# this process's own participants (in-process fleets, strangers, listeners) load the Fast DDS
# profile run_fleet.py gives its children, unless the user named one: a participant announcing
# itself every 3 s (Fast DDS's default) can stay unknown to a fleet for the whole of a short mission
from fleet_launch.supervise import FASTDDS_PROFILE, PROFILE_ENVS

if not any(os.environ.get(k) for k in PROFILE_ENVS):
    os.environ[PROFILE_ENVS[0]] = str(FASTDDS_PROFILE)

_counter = itertools.count()
TIERS = ("unit", "ros", "system")


def pytest_collection_modifyitems(config, items):
    """Every test names exactly one tier, so ``-m unit`` / ``-m ros`` / ``-m system`` partition
    the suite (README, "Tests")."""
    wrong = [f"{it.nodeid}: {', '.join(m) or 'none'}" for it in items
             if len(m := [t for t in TIERS if it.get_closest_marker(t) is not None]) != 1]
    if wrong:
        raise pytest.UsageError("tests need exactly one tier marker (unit, ros or system): " + "; ".join(wrong))


def pytest_sessionfinish(session, exitstatus):
    """The unit tier promises no rclpy import: a session that ran only unit tests and ended up
    with rclpy imported fails, naming the promise."""
    items = getattr(session, "items", [])
    if items and all(it.get_closest_marker("unit") for it in items) and "rclpy" in sys.modules:
        session.config.pluginmanager.get_plugin("terminalreporter").write_line(
            "unit tests imported rclpy: a unit test (or what it imports) needs the ros tier", red=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def _fresh_domain() -> int:
    """A ROS domain no other fixture of this run has been given yet (valid ids are 0..232 for
    Fast DDS)."""
    return 1 + (os.getpid() * 13 + next(_counter) * 7) % 200


@pytest.fixture
def ros_domain() -> int:
    """A ROS domain of this test alone."""
    return _fresh_domain()


@pytest.fixture(scope="module")
def module_domain() -> int:
    """A ROS domain of a module-scoped fixture's mission (a reference several tests compare with)."""
    return _fresh_domain()


@pytest.fixture
def params():
    from fleet_core.params import MissionParams
    return MissionParams()


class AssignmentLog:
    """Every ``/fleet/assignment`` broadcast as a listener on the domain hears it: pass
    ``log.nodes`` as run_inprocess's ``extra_nodes``; ``log.rounds`` is [(round, exit_of)]."""

    def __init__(self, n_vehicles: int, n_exits: int):
        self.n_vehicles, self.n_exits = n_vehicles, n_exits
        self.rounds: list[tuple[int, list[int]]] = []

    def nodes(self, ctx):
        from std_msgs.msg import Int32MultiArray

        from uav_msgs_py import codec, qos, topics
        from uav_msgs_py.fleet_node import NoQosEventsNode
        node = NoQosEventsNode("assignment_log", context=ctx)

        def heard(msg):
            rnd, exit_of = codec.decode_assignment(msg, self.n_vehicles, self.n_exits)
            self.rounds.append((rnd, exit_of.tolist()))
        node.create_subscription(Int32MultiArray, topics.ASSIGNMENT, heard, qos.LATCHED_READER)
        return [node]


@pytest.fixture
def assignment_log():
    return AssignmentLog


def _spin_until(executor, cond, timeout_s: float = 10.0) -> bool:
    """Spin ``executor`` until ``cond()`` holds or ``timeout_s`` of wall time pass; whether it
    holds (a test asserts it, or that it never came)."""
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return bool(cond())


@pytest.fixture
def spin_until():
    return _spin_until


@pytest.fixture
def cli(capsys):
    """Call a command's ``main(argv)`` in this process: (exit status, stdout, stderr).

    What a subprocess per argument case used to check, without paying one: argparse's own
    errors end in SystemExit, which is taken as the status the command would exit with."""
    def run(main, argv):
        capsys.readouterr()
        try:
            code = main(list(argv))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        out, err = capsys.readouterr()
        return code, out, err
    return run


@pytest.fixture
def run_inprocess():
    """``fleet_launch.inprocess.run_inprocess``, imported when a test asks for it: so that
    collecting the suite (``-m unit`` included) never imports rclpy."""
    from fleet_launch.inprocess import run_inprocess as run
    return run


@pytest.fixture(scope="session")
def compiled_cache(tmp_path_factory):
    """A cache holding the compiled library of Table 2's graph (built once, about 12 s)."""
    from fleet_core.params import MissionParams
    from uav_agent import mpc, sqp_code
    if sqp_code.compiler() is None:
        pytest.skip("no C compiler: the VM is all there is")
    path = tmp_path_factory.mktemp("sqp_cache")
    old = os.environ.get(sqp_code.CACHE_ENV)
    os.environ[sqp_code.CACHE_ENV] = str(path)
    mpc._LIBRARIES.clear()
    lib = mpc.sqp_library(MissionParams())
    assert not lib.ready()
    assert lib.build_now() > 0.0
    yield path
    mpc._LIBRARIES.clear()
    if old is None:
        os.environ.pop(sqp_code.CACHE_ENV, None)
    else:
        os.environ[sqp_code.CACHE_ENV] = old
