"""``scripts/ros2``: the message-to-YAML walker and the rate statistics (pure), the command line,
and every verb against a real fleet (node processes, on this test's ROS domain)."""
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from nav_msgs.msg import Path as PathMsg
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from fleet_inspect import fmt as fmt
from uav_msgs_py import topics

ROOT = Path(__file__).resolve().parent.parent
ROS2 = ROOT / "scripts" / "ros2"
RUN_FLEET = ROOT / "scripts" / "run_fleet.py"


# -- the YAML walker -------------------------------------------------------------------------

def _cov_lines(diag: dict[int, str]) -> str:
    return "".join(f"  - {diag.get(k, '0.0')}\n" for k in range(36))


@pytest.mark.unit
def test_odometry_prints_exactly_as_ros2_topic_echo():
    m = Odometry()
    m.header.stamp.sec, m.header.stamp.nanosec = 12, 500_000_000
    m.header.frame_id, m.child_frame_id = "map", "uav_0/base_link"
    m.pose.pose.position.x, m.pose.pose.position.y = 1.5, -2.25
    m.pose.pose.orientation.z, m.pose.pose.orientation.w = 0.5, 0.8660254037844386
    m.pose.covariance[0] = 0.01
    m.pose.covariance[7] = 0.01
    m.pose.covariance[35] = 1e-06
    m.twist.twist.linear.x, m.twist.twist.angular.z = 3.0, -0.1
    m.twist.covariance[0] = 0.25
    assert isinstance(m.pose.covariance, np.ndarray)          # the fixed-size array case
    expected = (
        "header:\n"
        "  stamp:\n"
        "    sec: 12\n"
        "    nanosec: 500000000\n"
        "  frame_id: map\n"
        "child_frame_id: uav_0/base_link\n"
        "pose:\n"
        "  pose:\n"
        "    position:\n"
        "      x: 1.5\n"
        "      y: -2.25\n"
        "      z: 0.0\n"
        "    orientation:\n"
        "      x: 0.0\n"
        "      y: 0.0\n"
        "      z: 0.5\n"
        "      w: 0.8660254037844386\n"
        "  covariance:\n"
        + _cov_lines({0: "0.01", 7: "0.01", 35: "1.0e-06"}) +
        "twist:\n"
        "  twist:\n"
        "    linear:\n"
        "      x: 3.0\n"
        "      y: 0.0\n"
        "      z: 0.0\n"
        "    angular:\n"
        "      x: 0.0\n"
        "      y: 0.0\n"
        "      z: -0.1\n"
        "  covariance:\n"
        + _cov_lines({0: "0.25"}) +
        "---\n")
    assert fmt.echo_text(m) == expected
    assert len(expected.splitlines()) == 29 + 2 * 36 + 1


@pytest.mark.unit
def test_multi_array_layout_and_special_floats():
    m = Float64MultiArray()
    m.layout.dim = [MultiArrayDimension(label="rows", size=2, stride=6)]
    m.data = [1.0, -0.5, 1e-05, math.inf, 12345678.9]
    assert fmt.echo_text(m) == (
        "layout:\n"
        "  dim:\n"
        "  - label: rows\n"
        "    size: 2\n"
        "    stride: 6\n"
        "  data_offset: 0\n"
        "data:\n"
        "- 1.0\n"
        "- -0.5\n"
        "- 1.0e-05\n"
        "- .inf\n"
        "- 12345678.9\n"
        "---\n")
    assert fmt.message_to_yaml(Float64MultiArray()) == "layout:\n  dim: []\n  data_offset: 0\ndata: []\n"


@pytest.mark.unit
def test_path_of_two_poses_nests_mappings_inside_the_list():
    p = PathMsg()
    p.header.frame_id = "map"
    p.header.stamp.sec = 3
    for k, (x, y) in enumerate([(1.0, 2.0), (1.75, 2.5)]):
        ps = PoseStamped()
        ps.header.frame_id = "map"
        ps.header.stamp.sec = 3 + k
        ps.pose.position.x, ps.pose.position.y = x, y
        p.poses.append(ps)

    def pose(sec, x, y):
        return (f"- header:\n"
                f"    stamp:\n"
                f"      sec: {sec}\n"
                f"      nanosec: 0\n"
                f"    frame_id: map\n"
                f"  pose:\n"
                f"    position:\n"
                f"      x: {x}\n"
                f"      y: {y}\n"
                f"      z: 0.0\n"
                f"    orientation:\n"
                f"      x: 0.0\n"
                f"      y: 0.0\n"
                f"      z: 0.0\n"
                f"      w: 1.0\n")
    assert fmt.echo_text(p) == ("header:\n  stamp:\n    sec: 3\n    nanosec: 0\n  frame_id: map\nposes:\n"
                                + pose(3, "1.0", "2.0") + pose(4, "1.75", "2.5") + "---\n")
    # and --flow-style: one line
    assert fmt.echo_text(p, flow_style=True).startswith(
        "{header: {stamp: {sec: 3, nanosec: 0}, frame_id: map}, poses: [{header: {stamp: {sec: 3,")


@pytest.mark.unit
def test_truncation_and_abbreviations_follow_ros2cli():
    g = OccupancyGrid()
    g.data = [k % 100 for k in range(130)]
    text = fmt.message_to_yaml(g, truncate_length=128)
    tail = text.split("data:\n")[1].splitlines()
    assert len(tail) == 129 and tail[0] == "- 0" and tail[127] == "- 27" and tail[128] == "- '...'"
    assert len(fmt.message_to_yaml(g).split("data:\n")[1].splitlines()) == 130       # no limit
    assert "data: '<sequence type: int8, length: 130>'\n" in fmt.message_to_yaml(g, no_arr=True)
    o = Odometry()
    o.child_frame_id = "x" * 10
    t = fmt.message_to_yaml(o, no_arr=True, truncate_length=4)
    assert "child_frame_id: xxxx...\n" in t and "  covariance: '<array type: double[36]>'\n" in t
    assert "child_frame_id: '<string length: <10>>'\n" in fmt.message_to_yaml(o, no_str=True)
    assert fmt.message_to_yaml(Float64MultiArray(data=[1.0] * 5), no_arr=True).endswith(
        "data: '<sequence type: double, length: 5>'\n")


@pytest.mark.unit
def test_any_object_with_fields_works_without_ros():
    class Fake:
        def __init__(self):
            self.n = np.int32(7)
            self.v = np.array([0.5, 2.0])
            self.name = "12"              # a string that looks like a number stays a string
            self.raw = b"ab"

        @staticmethod
        def get_fields_and_field_types():
            return {"n": "int32", "v": "double[2]", "name": "string", "raw": "sequence<uint8>"}
    assert fmt.echo_text(Fake()) == "n: 7\nv:\n- 0.5\n- 2.0\nname: '12'\nraw: ab\n---\n"


@pytest.mark.unit
def test_field_selection():
    o = Odometry()
    o.pose.pose.position.x = 4.0
    assert fmt.echo_text(fmt.get_field(o, "pose.pose.position")) == "x: 4.0\ny: 0.0\nz: 0.0\n---\n"
    assert fmt.echo_text(fmt.get_field(o, "header.frame_id")) == "\n---\n"
    assert fmt.echo_text(fmt.get_field(o, "pose.pose.position.x")) == "4.0\n---\n"
    with pytest.raises(ValueError, match="no field 'postion' in Pose"):
        fmt.get_field(o, "pose.pose.postion")


# -- hz statistics ---------------------------------------------------------------------------

@pytest.mark.unit
def test_rate_statistics_by_hand():
    w = fmt.RateWindow()
    assert w.stats() is None and w.report() is None
    for t in (10.0, 11.0, 12.5, 13.0):               # intervals 1.0, 1.5, 0.5
        w.add(t)
    s = w.report()
    # mean 1.0 s -> 1 Hz; population std of (0, +0.5, -0.5) = sqrt(0.5 / 3)
    assert (s.rate_hz, s.min_s, s.max_s, s.window) == (1.0, 0.5, 1.5, 3)
    assert s.std_s == pytest.approx(math.sqrt(0.5 / 3), rel=1e-12)
    assert fmt.format_rate(s) == "average rate: 1.000\n\tmin: 0.500s max: 1.500s std dev: 0.40825s window: 3"
    assert w.report() is None                          # nothing new since
    w.add(13.2)
    assert w.report().window == 4


@pytest.mark.unit
def test_rate_window_keeps_the_last_intervals_and_resets_on_a_time_jump():
    w = fmt.RateWindow(window=2)
    for t in (0.0, 0.1, 0.2, 0.4):                     # keeps 0.1, 0.2
        w.add(t)
    s = w.stats()
    assert s.window == 2 and s.rate_hz == pytest.approx(1 / 0.15) and s.std_s == pytest.approx(0.05)
    assert fmt.format_rate(s) == "average rate: 6.667\n\tmin: 0.100s max: 0.200s std dev: 0.05000s window: 2"
    w3 = fmt.RateWindow(window=3)
    for t in (0.0, 0.1, 0.2, 0.4):
        w3.add(t)
    # intervals 0.1, 0.1, 0.2: mean 2/15 s -> 7.5 Hz; std sqrt(((1/30)^2 * 2 + (1/15)^2) / 3) = sqrt(1/450)
    assert fmt.format_rate(w3.stats()) == ("average rate: 7.500\n\tmin: 0.100s max: 0.200s "
                                           "std dev: 0.04714s window: 3")
    w3.add(0.05)                                       # sim time restarted
    assert w3.stats() is None
    with pytest.raises(ValueError):
        fmt.RateWindow(window=0)


# -- parameters, QoS, names ------------------------------------------------------------------

@pytest.mark.parametrize("pv, text", [
    (SimpleNamespace(type=2, integer_value=4), "Integer value is: 4"),
    (SimpleNamespace(type=3, double_value=0.7), "Double value is: 0.7"),
    (SimpleNamespace(type=4, string_value="C"), "String value is: C"),
    (SimpleNamespace(type=1, bool_value=True), "Boolean value is: True"),
    (SimpleNamespace(type=7, integer_array_value=np.array([2, 1, 3])), "Integer values are: [2, 1, 3]"),
    (SimpleNamespace(type=9, string_array_value=["a", "b"]), "String values are: ['a', 'b']"),
])
@pytest.mark.unit
def test_parameter_values_as_ros2_param_get_says_them(pv, text):
    assert fmt.format_param_value(pv) == text
    assert fmt.format_param_value(pv, hide_type=True) == text.split(": ", 1)[1]


@pytest.mark.unit
def test_parameter_not_set_and_qos_choice_and_hidden_names():
    assert fmt.format_param_value(SimpleNamespace(type=0)) is None
    assert fmt.choose_qos([("RELIABLE", "TRANSIENT_LOCAL")]) == ("RELIABLE", "TRANSIENT_LOCAL")
    assert fmt.choose_qos([("RELIABLE", "TRANSIENT_LOCAL"), ("RELIABLE", "VOLATILE")]) == ("RELIABLE", "VOLATILE")
    assert fmt.choose_qos([("BEST_EFFORT", "VOLATILE"), ("RELIABLE", "VOLATILE")]) == ("BEST_EFFORT", "VOLATILE")
    assert fmt.choose_qos([]) == ("BEST_EFFORT", "VOLATILE")
    assert fmt.is_hidden_name("/_ros2cli_12") and fmt.is_hidden_name("/a/_b/c")
    assert not fmt.is_hidden_name("/uav_0/odom")
    assert fmt.format_topic_list([("/b", ["x/msg/B"]), ("/a", ["x/msg/A", "y/msg/A"])], show_types=True) == [
        "/a [x/msg/A, y/msg/A]", "/b [x/msg/B]"]


# -- the command line ------------------------------------------------------------------------

def ros2_env(domain: int) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


def ros2(args, env, timeout=60):
    return subprocess.run([str(ROS2), *args], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.mark.parametrize("args, words", [
    (["topic", "frob"], "invalid choice: 'frob'"),
    (["topic", "echo"], "required: topic_name"),
    (["topic", "hz", "/clock", "--window", "0"], "must be a positive integer"),
    (["topic", "echo", "/clock", "--truncate-length", "-3"], "must be a non-negative integer"),
    (["param", "get", "fleet_sim"], "required: parameter_name"),
    (["bag", "play"], "invalid choice: 'bag'"),
    ([], "required: COMMAND"),
])
@pytest.mark.unit
def test_bad_command_lines_exit_2_with_one_line(args, words, cli):
    from fleet_inspect import cli as ros2_cli
    code, out, err = cli(ros2_cli.main, args)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], err


def _doc(text: str) -> dict:
    """The first message of an echo's output."""
    assert "\n---\n" in text, text
    return yaml.safe_load(text.split("\n---\n")[0])


@pytest.mark.system
def test_every_verb_against_a_running_fleet(tmp_path, ros_domain):
    """A 2-UAV mission paced at 1 tick/s (so /clock has a known rate and the mission outlives
    the checks); every command is run as a user would, in its own process."""
    env = ros2_env(ros_domain)
    log = open(tmp_path / "fleet.out", "w")
    fleet = subprocess.Popen([sys.executable, str(RUN_FLEET), "--n", "2", "--duration", "90", "--realtime",
                              "--seed", "2", "--quiet", "--out", str(tmp_path / "mission")],
                             stdout=log, stderr=subprocess.STDOUT, env=env, cwd=str(tmp_path))
    # run_fleet.py's own participant (it reports its children's exits) is on the graph too
    expected_nodes = sorted("/" + n for n in (topics.SIM_NODE, topics.ALLOCATOR_NODE, f"fleet_launcher_{fleet.pid}",
                                              topics.agent_node_name(0), topics.agent_node_name(1)))
    try:
        # the fleet is up once every node is listed (nodes take a few seconds to start)
        deadline = time.monotonic() + 40
        while True:
            r = ros2(["node", "list"], env)
            assert r.returncode == 0, r.stderr
            if r.stdout.split() == expected_nodes:       # sorted, and this CLI's own node hidden
                break
            assert fleet.poll() is None, (tmp_path / "fleet.out").read_text()
            assert time.monotonic() < deadline, f"nodes never all listed: {r.stdout!r}"

        # counts need every participant discovered: 5 s is past Fast DDS's 3 s announcement period
        slow = ["--spin-time", "5"]
        jobs = {
            "list": ["topic", "list", "-t", *slow],
            "info": ["topic", "info", topics.CLOCK, *slow],
            "odom": ["topic", "echo", topics.odom(0), "--once", "--timeout", "20"],
            "assignment": ["topic", "echo", topics.ASSIGNMENT, "--once", "--timeout", "20"],
            "param": ["param", "get", topics.SIM_NODE, "n_vehicles"],
            "params": ["param", "list", "/" + topics.SIM_NODE],
            "no_topic": ["topic", "echo", "/no/such", "--once"],
            "no_param": ["param", "get", "fleet_sim", "no_such"],
            "no_node": ["param", "get", "no_such_node", "n_vehicles"],
        }
        procs = {k: subprocess.Popen([str(ROS2), *a], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env) for k, a in jobs.items()}
        res = {k: p.communicate(timeout=45) + (p.returncode,) for k, p in procs.items()}
        for k in ("list", "info", "odom", "assignment", "param", "params"):
            assert res[k][2] == 0, (k, res[k])

        lines = res["list"][0].splitlines()
        for name, typ in ((topics.CLOCK, "rosgraph_msgs/msg/Clock"), (topics.odom(0), "nav_msgs/msg/Odometry"),
                          (topics.odom(1), "nav_msgs/msg/Odometry"), (topics.MAP, "nav_msgs/msg/OccupancyGrid"),
                          (topics.ASSIGNMENT, "std_msgs/msg/Int32MultiArray"),
                          (topics.cmd_accel(1), "geometry_msgs/msg/AccelStamped"),
                          (topics.exit_costs(1), "std_msgs/msg/Float64MultiArray"),
                          ("/rosout", "rcl_interfaces/msg/Log")):
            assert f"{name} [{typ}]" in lines, (name, lines)
        assert lines == sorted(lines) and not any(x.startswith(topics.vehicle_ns(2) + "/") for x in lines)

        # the simulator publishes the clock; the allocator and both agents run on sim time
        # nobody subscribes to /clock: the fleet nodes keep use_sim_time off (uav_msgs_py.fleet_node)
        assert res["info"][0] == "Type: rosgraph_msgs/msg/Clock\nPublisher count: 1\nSubscription count: 0\n"

        odom = _doc(res["odom"][0])
        assert odom["header"]["frame_id"] == topics.MAP_FRAME == "map"
        assert odom["child_frame_id"] == topics.base_frame(0)
        assert 0.0 <= odom["pose"]["pose"]["position"]["x"] <= 78.0 and odom["pose"]["pose"]["position"]["z"] == 0.0
        assert len(odom["pose"]["covariance"]) == 36 and len(odom["twist"]["covariance"]) == 36
        assert res["odom"][0].count("\n---\n") == 1                      # --once: one message

        a = _doc(res["assignment"][0])                                   # latched: arrives though published long ago
        assert a["layout"]["dim"] == [{"label": "vehicles", "size": 2, "stride": 2}]
        assert a["data"][0] == 0 and sorted(a["data"][1:]) == [0, 1]     # round 0, one exit each

        assert res["param"][0] == "Integer value is: 2\n"
        names = [x.strip() for x in res["params"][0].splitlines()]
        assert {"n_vehicles", "duration_s", "use_sim_time"} <= set(names) and names == sorted(names)

        for k, words in (("no_topic", "Unknown topic '/no/such'"), ("no_param", "Parameter not set."),
                         ("no_node", "Node not found: '/no_such_node'")):
            out, err, code = res[k]
            assert code == 1 and out == "" and len(err.strip().splitlines()) == 1 and words in err, (k, res[k])

        # realtime: one tick a second, so the clock's rate is 1 Hz (after the others, so that
        # its own /clock reader is not in the count above)
        t0 = time.monotonic()
        r = ros2(["topic", "hz", topics.CLOCK, "--count", "2"], env, timeout=40)
        assert r.returncode == 0, r.stderr
        reports = r.stdout.strip().split("average rate: ")[1:]
        assert len(reports) == 2 and time.monotonic() - t0 < 20
        rate, rest = reports[-1].split("\n\t")
        assert 0.8 < float(rate) < 1.25, r.stdout
        words = rest.split()
        assert words[0] == "min:" and 0.7 < float(words[1].rstrip("s")) <= float(words[3].rstrip("s")) < 1.4
        assert words[-2] == "window:" and int(words[-1]) >= 1
    finally:
        fleet.send_signal(signal.SIGINT)
        try:
            fleet.wait(timeout=20)
        except subprocess.TimeoutExpired:
            fleet.kill()
            fleet.wait(timeout=10)
        log.close()


@pytest.mark.system
def test_ctrl_c_stops_hz_with_status_130(ros_domain):
    """Nothing to listen to: hz waits for discovery, and Ctrl-C ends it at once, cleanly."""
    p = subprocess.Popen([str(ROS2), "topic", "hz", "/clock", "--spin-time", "30"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=ros2_env(ros_domain))
    time.sleep(3.0)                  # past the imports: the handler is in place
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 130 and time.monotonic() - t0 < 3.0 and "Traceback" not in err, err
