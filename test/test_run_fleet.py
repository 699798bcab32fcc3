"""``scripts/run_fleet.py``: argument errors, real missions in node processes, and how it watches
and leaves them."""
import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from fleet_core.params import MissionParams
from fleet_launch import run_fleet

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "run_fleet.py"


def run(args, tmp_path, domain, timeout=240):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=str(tmp_path))


@pytest.mark.parametrize("args, words", [
    (["--n", "0"], "n_vehicles=0"),
    (["--n", "four"], "invalid int value"),
    (["--config", "Q"], "allowed values are A, B, C"),
    (["--duration", "-3"], "duration_s=-3.0"),
    (["--duration", "0"], "duration_s=0.0"),
    (["--set", "no_such=1"], "unknown parameter 'no_such'"),
    (["--set", "d_safe=5000"], "d_safe=5000.0: allowed range"),
    (["--set", "v_opt"], "expected name=value"),
    (["--set", "exit_capacity=1", "--set", "n_exits=2"], "cannot shelter 4 vehicles"),
    (["--bogus"], "unrecognized arguments"),
])
@pytest.mark.unit
def test_bad_arguments_exit_2_with_one_line(args, words, tmp_path, cli):
    code, out, err = cli(run_fleet.main, args + ["--out", str(tmp_path / "out")])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and lines[0].startswith("run_fleet.py: error: "), err
    assert not (tmp_path / "out").exists()           # nothing started, nothing written


@pytest.mark.unit
def test_an_output_directory_that_cannot_be_made_exits_2_before_any_node(tmp_path, cli):
    (tmp_path / "file").write_text("")
    code, out, err = cli(run_fleet.main, ["--out", str(tmp_path / "file" / "run")])
    assert code == 2 and err.strip() == (f"run_fleet.py: error: --out {tmp_path / 'file' / 'run'}: cannot write "
                                         f"there (Not a directory)"), err
    assert "started" not in out


@pytest.mark.system
def test_a_short_mission_across_processes(tmp_path, ros_domain):
    out = tmp_path / "mission"
    r = run(["--n", "2", "--duration", "20", "--seed", "3", "--out", str(out)], tmp_path, ros_domain)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Expl" in r.stdout and "MPC" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    for key in ("config", "seed", "n_vehicles", "duration_s", "dt_s", "field_size_m", "grid_spacing_m",
                "r_max_m", "d_danger_m", "exits", "expl_pct", "min_separation_m", "danger", "d_exit_m",
                "d_exit_mean_m", "wall_s", "mpc_solve_ms", "interrupted", "lost_vehicles"):
        assert key in s, key
    assert s["n_vehicles"] == 2 and s["field_size_m"] == [78.0, 78.0] and not s["interrupted"]
    assert s["lost_vehicles"] == [] and s["mpc_solve_ms"]["median"] > 0
    with open(out / "trajectories.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == "tick,t,vehicle,x,y,v,psi,omega,u_v,u_omega,exit".split(",")
    assert len(rows) == 2 * 21
    assert {int(r["exit"]) for r in rows} <= {0, 1}
    assert (out / "mission.png").stat().st_size > 10_000
    assert (out / "logs" / "fleet_sim.log").exists()


@pytest.mark.unit
def test_shipped_parameter_file_is_the_parameter_table():
    from fleet_core.params import ros_params_yaml
    assert (ROOT / "config" / "paper_table2.yaml").read_text() == ros_params_yaml()


@pytest.mark.parametrize("text, words", [
    ("/**:\n  ros__parameters:\n    speed: 3\n", "unknown parameter 'speed'"),
    ("/**:\n  ros__parameters:\n    d_safe: 5000.0\n", "d_safe=5000.0: allowed range"),
    ("/**:\n  ros__parameters:\n    n_vehicles: [1, 2]\n", "n_vehicles=[1, 2]: expected int"),
    ("/**: [\n", "is not YAML"),
    ("just text\n", "expected '/**: ros__parameters:"),
])
@pytest.mark.unit
def test_bad_parameter_files_exit_2_with_one_line(text, words, tmp_path, cli):
    f = tmp_path / "p.yaml"
    f.write_text(text)
    code, out, err = cli(run_fleet.main, ["--params-file", str(f), "--out", str(tmp_path / "out")])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.system
def test_a_parameter_file_reaches_every_node(tmp_path, ros_domain):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    n_vehicles: 2\n    duration_s: 12.0\n    seed: 5\n")
    out = tmp_path / "m"
    r = run(["--params-file", str(f), "--set", "seed=6", "--out", str(out)], tmp_path, ros_domain)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert (s["n_vehicles"], s["duration_s"], s["seed"]) == (2, 12.0, 6)     # --set beats the file
    assert s["ticks"] == 12


@pytest.mark.parametrize("module, args, words", [
    ("exit_allocator.node", ["-p", "d_safe:=9000.0"], "d_safe out of range"),
    ("uav_agent.node", ["-p", "vehicle_id:=9"], "vehicle_id=9: allowed range is [0, 3]"),
    ("fleet_sim.node", ["-p", "v_min:=0.9"], "need v_min < v_opt <= v_max"),
])
@pytest.mark.system
def test_a_node_started_by_hand_refuses_bad_parameters_in_one_line(module, args, words, tmp_path, ros_domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", module, "--ros-args", *args], capture_output=True, text=True,
                       timeout=60, env=env, cwd=str(tmp_path))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], r.stderr


@pytest.mark.system
def test_plot_mission_redraws_and_refuses_a_bad_directory(tmp_path, ros_domain):
    out = tmp_path / "m"
    assert run(["--n", "2", "--duration", "10", "--out", str(out)], tmp_path, ros_domain).returncode == 0
    (out / "mission.png").unlink()
    plot = ROOT / "scripts" / "plot_mission.py"
    r = subprocess.run([sys.executable, str(plot), str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and (out / "mission.png").stat().st_size > 10_000
    r = subprocess.run([sys.executable, str(plot), str(tmp_path / "nowhere")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "has no summary.json" in r.stderr


@pytest.mark.system
def test_a_single_vehicle_mission_has_no_separation_and_still_reports(tmp_path, ros_domain):
    r = run(["--n", "1", "--duration", "5", "--quiet", "--out", str(tmp_path / "one")], tmp_path, ros_domain)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert s["min_separation_m"] is None and not s["danger"] and s["ticks"] == 5
    assert "min sep  n/a (one vehicle)" in r.stdout and (tmp_path / "one" / "mission.png").stat().st_size > 1000



@pytest.mark.parametrize("env, words", [
    ({"ROS_DOMAIN_ID": "233"}, "ROS_DOMAIN_ID='233': expected a whole number in 0..232"),
    ({"ROS_DOMAIN_ID": "seven"}, "ROS_DOMAIN_ID='seven'"),
    ({"FLEET_EXECUTOR": "multi"}, "FLEET_EXECUTOR='multi': expected events or single"),
    ({"FLEET_KERNEL": "fortran"}, "FLEET_KERNEL='fortran': expected numba or numpy"),
    ({"FLEET_SQP_CODEGEN": "always"}, "FLEET_SQP_CODEGEN='always': expected auto or off"),
    ({"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}, "RMW_IMPLEMENTATION='rmw_cyclonedds_cpp': the fleet runs on rmw_fastrtps_cpp"),
])
@pytest.mark.unit
def test_a_bad_environment_exits_2_with_one_line(env, words, tmp_path, cli, monkeypatch):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    code, out, err = cli(run_fleet.main, ["--n", "2", "--out", str(tmp_path / "out")])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.unit
def test_exit_statuses_read_as_a_shell_reads_them():
    from fleet_launch.supervise import exit_status
    assert [exit_status(c) for c in (0, 1, 3, -9, -15, None)] == [0, 1, 3, 137, 143, 0]


@pytest.mark.parametrize("script, module", [
    ("run_fleet.py", "fleet_launch.run_fleet"), ("benchmark_table3.py", "fleet_launch.table3"),
    ("bench_perf.py", "fleet_launch.bench"), ("bench_link.py", "fleet_launch.link_bench"),
    ("ros2", "fleet_inspect.cli"), ("plot_mission.py", "fleet_results.cli")])
@pytest.mark.unit
def test_ctrl_c_while_a_command_imports_is_one_line(script, module):
    """A KeyboardInterrupt nobody catches (Ctrl-C before the command's handler is in place) is
    one line, not the traceback of the import it cut short; the process still ends by SIGINT."""
    code = (f"import sys; sys.path.insert(0, {str(ROOT)!r}); sys.argv[0] = {script!r}; "
            "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
            f"import {module}; raise KeyboardInterrupt")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False)
    assert r.stderr == f"{script}: interrupted\n" and r.returncode == -signal.SIGINT, r.stderr
    r = subprocess.run([sys.executable, "-c", code.replace("KeyboardInterrupt", "ValueError('x')")],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 1 and r.stderr.startswith("Traceback") and "ValueError: x" in r.stderr


@pytest.mark.unit
def test_a_node_module_interrupted_while_importing_names_its_module(tmp_path):
    """``python -m uav_agent.node`` has argv[0] ``.../node.py``, as every node package's module
    is called: the one line names the module instead (here a stand-in package, run with -m)."""
    pkg = tmp_path / "fleetprobe"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "node.py").write_text(
        f"import sys; sys.path.insert(0, {str(ROOT)!r})\n"
        "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "import uav_msgs_py.early_signals\n"
        "raise KeyboardInterrupt\n")
    r = subprocess.run([sys.executable, "-m", "fleetprobe.node"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.stderr == "fleetprobe.node: interrupted\n" and r.returncode == -signal.SIGINT, r.stderr


@pytest.mark.unit
def test_a_ctrl_c_python_dropped_while_importing_stops_run_fleet_before_any_node(cli, tmp_path):
    """A SIGINT whose KeyboardInterrupt the interpreter dropped while run_fleet.py imported
    (uav_msgs_py.early_signals kept it): main leaves with 130 before starting anything."""
    import uav_msgs_py.early_signals as early
    early.asked = signal.SIGINT
    code, out, err = cli(run_fleet.main, ["--n", "2", "--out", str(tmp_path / "out")])
    assert code == 130 and out == "" and err == "run_fleet.py: interrupted\n", (out, err)
    assert early.take() is None and not (tmp_path / "out" / "logs" / "fleet_sim.log").exists()


@pytest.mark.unit
def test_every_node_process_gets_the_fleet_dds_profile_unless_one_is_named(monkeypatch):
    from fleet_launch.supervise import FASTDDS_PROFILE, child_env
    for var in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.delenv(var, raising=False)
    env = child_env()
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(FASTDDS_PROFILE) and FASTDDS_PROFILE.is_file()
    text = FASTDDS_PROFILE.read_text()
    assert "<heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>" in text
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/etc/mine.xml")
    assert child_env()["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/etc/mine.xml"


@pytest.mark.unit
def test_the_udp_transport_is_the_fleet_profile_with_udp_alone(monkeypatch, tmp_path):
    """--transport udp: the fleet's profile, its times unchanged, with one UDPv4 transport and
    no built-in ones; under the localhost range bound to 127.0.0.1 with 127.0.0.1 as the initial
    peer, and the children under the subnet range (rmw_fastrtps would add shared memory under
    localhost)."""
    import xml.etree.ElementTree as ET

    from fleet_launch.supervise import (
        FASTDDS_PROFILE,
        UDP_PROFILE_NAME,
        child_env,
        udp_profile,
    )
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    for var in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "ROS_STATIC_PEERS",
                "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.delenv(var, raising=False)
    env = child_env(transport="udp", profile_dir=tmp_path)
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(tmp_path / UDP_PROFILE_NAME)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    fleet = ET.fromstring(FASTDDS_PROFILE.read_text())
    udp = ET.fromstring((tmp_path / UDP_PROFILE_NAME).read_text())
    rtps = "p:participant/p:rtps"
    assert [e.text for e in udp.findall("p:transport_descriptors/p:transport_descriptor/p:type", ns)] == ["UDPv4"]
    assert udp.find("p:transport_descriptors/p:transport_descriptor/p:interfaceWhiteList/p:address", ns).text \
        == "127.0.0.1"
    assert udp.find(f"{rtps}/p:useBuiltinTransports", ns).text == "false"
    assert udp.find(f"{rtps}/p:userTransports/p:transport_id", ns).text == "fleet_udp"
    assert udp.find(f"{rtps}/p:builtin/p:initialPeersList/p:locator/p:udpv4/p:address", ns).text == "127.0.0.1"
    for times in ("p:data_writer/p:times", "p:data_reader/p:times", f"{rtps}/p:builtin/p:discovery_config"):
        assert ET.tostring(udp.find(times, ns)) == ET.tostring(fleet.find(times, ns)), times
    # the subnet range: UDP on every interface, no initial peer of its own
    env = child_env("subnet", "10.0.0.2", transport="udp", profile_dir=tmp_path)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET" and env["ROS_STATIC_PEERS"] == "10.0.0.2"
    udp = ET.fromstring((tmp_path / UDP_PROFILE_NAME).read_text())
    assert udp.find("p:transport_descriptors/p:transport_descriptor/p:interfaceWhiteList", ns) is None
    assert udp.find(f"{rtps}/p:builtin/p:initialPeersList", ns) is None
    # the default leaves the transports to rmw_fastrtps
    env = child_env()
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(FASTDDS_PROFILE) and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    with pytest.raises(ValueError, match="already names its transports"):
        udp_profile(udp_profile(FASTDDS_PROFILE.read_text(), True), True)


@pytest.mark.unit
def test_run_fleet_refuses_what_the_udp_transport_cannot_serve_in_one_line(cli, tmp_path, monkeypatch):
    for var in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "ROS_STATIC_PEERS"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = tmp_path / "out"
    code, _, err = cli(run_fleet.main, ["--transport", "udp", "--peers", "10.0.0.2", "--out", str(out)])
    says = ("run_fleet.py: error: --transport udp keeps the localhost discovery range on 127.0.0.1, where "
            "static peers are not: use --discovery subnet with --peers")
    assert code == 2 and err.strip().splitlines() == [says], err
    from fleet_launch.supervise import FASTDDS_PROFILE, check_transport
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(FASTDDS_PROFILE))     # the fleet's own: fine
    check_transport("udp", "LOCALHOST", os.environ)
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/etc/mine.xml")
    code, _, err = cli(run_fleet.main, ["--transport", "udp", "--out", str(out)])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "$FASTRTPS_DEFAULT_PROFILES_FILE names yours" in err
    code, _, err = cli(run_fleet.main, ["--transport", "tcp", "--out", str(out)])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--transport" in err, err
    assert not out.exists()                      # refused before anything was made


@pytest.mark.unit
def test_environ_set_puts_the_environment_back_even_after_an_error(monkeypatch):
    from fleet_cli.ros_env import environ_set
    monkeypatch.setenv("FLEET_TEST_HELD", "before")
    monkeypatch.delenv("FLEET_TEST_UNSET", raising=False)
    with pytest.raises(RuntimeError), environ_set({"FLEET_TEST_HELD": "during", "FLEET_TEST_UNSET": "x"}):
        assert os.environ["FLEET_TEST_HELD"] == "during" and os.environ["FLEET_TEST_UNSET"] == "x"
        raise RuntimeError
    assert os.environ["FLEET_TEST_HELD"] == "before" and "FLEET_TEST_UNSET" not in os.environ


@pytest.mark.unit
def test_the_launcher_announces_itself_ten_times_as_often_as_the_fleet():
    """Its profile is the fleet's with only the participant's announcement period changed."""
    import xml.etree.ElementTree as ET

    from fleet_launch.supervise import (
        FASTDDS_PROFILE,
        LAUNCHER_ANNOUNCE_S,
        announcing_profile,
    )
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    lease = "p:participant/p:rtps/p:builtin/p:discovery_config/p:leaseAnnouncement"

    def period(root):
        e = root.find(lease, ns)
        return int(e.find("p:sec", ns).text) + int(e.find("p:nanosec", ns).text) * 1e-9
    fleet = ET.fromstring(FASTDDS_PROFILE.read_text())
    launcher = ET.fromstring(announcing_profile(FASTDDS_PROFILE.read_text(), LAUNCHER_ANNOUNCE_S))
    assert period(fleet) == pytest.approx(0.5) and period(launcher) == pytest.approx(0.05)
    hb = "p:data_writer/p:times/p:heartbeatPeriod/p:nanosec"
    assert launcher.find(hb, ns).text == fleet.find(hb, ns).text == "50000000"
    assert len(list(launcher.iter())) == len(list(fleet.iter()))
    # a profile that announces at the default period gets the element; 1.25 s is 1 s + 250 ms
    bare = ('<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">'
            '<participant profile_name="x" is_default_profile="true"/></profiles>')
    assert period(ET.fromstring(announcing_profile(bare, 1.25))) == pytest.approx(1.25)
    with pytest.raises(ValueError, match="no default participant profile"):
        announcing_profile(bare.replace(' is_default_profile="true"', ""), 0.05)


@pytest.mark.system
def test_the_launchers_own_profile_does_not_reach_the_children(ros_domain, monkeypatch):
    from fleet_launch.supervise import (
        FASTDDS_PROFILE,
        GRAPH_ENVS,
        PROFILE_ENVS,
        Launcher,
        child_env,
    )
    for var in GRAPH_ENVS:          # the Launcher sets these in this process: put back afterwards
        if var in os.environ and var not in PROFILE_ENVS:
            monkeypatch.setenv(var, os.environ[var])
        else:
            monkeypatch.delenv(var, raising=False)
    env = dict(child_env(), ROS_DOMAIN_ID=str(ros_domain))
    launcher = Launcher(env)
    try:
        # set for the making of its participant only, this process's environment is as it was
        assert not any(os.environ.get(k) for k in PROFILE_ENVS)
        assert child_env()["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(FASTDDS_PROFILE)
    finally:
        launcher.node.destroy_node()
        launcher.rclpy.try_shutdown(context=launcher.ctx)


@pytest.mark.ros
def test_the_launcher_waits_for_acknowledgements_once_for_each_announcement(ros_domain):
    """Launcher.flush waits (up to 1 s) only for what was announced since the last flush:
    after a simulator crash the dead reader never acknowledges, and close's flush waited out a
    second second for it."""
    from types import SimpleNamespace

    from fleet_launch.supervise import Launcher
    from uav_msgs_py import codec

    class CountingPub:
        def __init__(self, pub):
            self.pub, self.waits = pub, 0

        def publish(self, msg):
            self.pub.publish(msg)

        def wait_for_all_acked(self, timeout):
            self.waits += 1
            return self.pub.wait_for_all_acked(timeout)

    def exited(vehicle):
        return SimpleNamespace(announced=False, roles=[(codec.AGENT, vehicle)], returncode=1,
                               poll=lambda: 1, node_name=f"uav_agent_{vehicle}")
    launcher = Launcher({"ROS_DOMAIN_ID": str(ros_domain)})
    pub = launcher.pub = CountingPub(launcher.pub)
    try:
        launcher.flush()
        assert pub.waits == 0                       # nothing announced: nothing to wait for
        launcher.announce(exited(0))
        launcher.flush()
        launcher.flush()
        assert pub.waits == 1
        launcher.announce(exited(1))
    finally:
        launcher.close(0)
    assert pub.waits == 2                           # close flushes the second announcement


@pytest.mark.unit
def test_link_bench_refuses_unknown_cases_in_one_line(cli):
    from fleet_launch import link_bench
    assert link_bench.check_cases("clean,loss5,kill") == ["clean", "loss5", "kill"]
    for bad in ("loss0", "loss100", "flood", "kill,,pause"):
        code, out, err = cli(link_bench.main, ["--cases", bad])
        assert code == 2 and len(err.strip().splitlines()) == 1 and "--cases" in err, (bad, err)
    # where the figures or the missions cannot be written, before any mission flies
    for flag, bad, says in (("--out", "/proc/x.json", "cannot write it"), ("--runs-dir", "/proc/x", "cannot write there")):
        code, out, err = cli(link_bench.main, ["--cases", "clean", flag, bad])
        assert code == 2 and err.strip().startswith(f"bench_link.py: error: {flag} {bad}: {says}"), err


def _summary(n: int, d_exit: list, reassignments: list, final: list, occ_max: list) -> dict:
    """A summary.json's fields that print_summary reads, for a mission of config D."""
    return {"config": "D", "seed": 3, "n_vehicles": n, "duration_s": 300.0, "interrupted": False,
            "expl_pct": 50.0, "min_separation_m": 5.0, "d_danger_m": 4.0, "danger": False,
            "d_exit_m": d_exit, "d_exit_mean_m": 1.0, "exits": [{"x": 1.0, "y": 2.0, "capacity": 2}] * len(final),
            "exit_occupancy_final": final, "exit_occupancy_max": occ_max, "reassignments": reassignments,
            "capacity_exceeded": False, "lost_vehicles": [], "wall_s": 1.0,
            "mpc_solve_ms": {"median": None}, "mpc_solve_cpu_ms": {"median": None}}


@pytest.mark.unit
def test_the_summary_of_a_large_fleet_gives_figures_not_a_line_per_vehicle(capsys):
    p = MissionParams(config="D")
    run_fleet.print_summary(_summary(2, [0.5, 3.25], [0, 2], [1, 1], [2, 1]), Path("x"), p)
    lines = {ln[:8].strip(): ln[9:] for ln in capsys.readouterr().out.splitlines()}
    assert lines["d_exit"] == "uav_0 0.50  uav_1 3.25   mean 1.00 m"
    assert lines["reassign"] == "uav_0 0  uav_1 2   capacity exceeded: never"
    assert lines["exits"].startswith("#0 1,2 cap 2 holds 1 (max 2)  #1 1,2 cap 2 holds 1 (max 1)")
    # 12 vehicles, one lost (None), six beyond 1 m: the four farthest named, farthest first
    d_exit = [0.1, 7.0, None, 0.2, 2.0, 1.5, 0.3, 9.0, 0.0, 3.0, 1.2, 0.4]
    final, occ_max = [2, 2, 0, 1, 2, 2, 0, 1, 0, 1], [2, 2, 1, 1, 2, 2, 0, 2, 0, 1]
    run_fleet.print_summary(_summary(12, d_exit, [0, 1, 0, 0, 3, 0, 0, 0, 0, 1, 0, 0], final, occ_max), Path("x"), p)
    lines = {ln[:8].strip(): ln[9:] for ln in capsys.readouterr().out.splitlines()}
    assert lines["d_exit"] == ("median 1.20  6 of 11 beyond 1 m (uav_7 9.00, uav_1 7.00, uav_9 3.00, uav_4 2.00, "
                               "...)   mean 1.00 m")
    assert lines["exits"] == "10, room for 20: 7 occupied at the end, 3 empty; most at one exit 2 (at any tick 2)"
    assert lines["reassign"] == "3 of 12 vehicles moved, 5 moves   capacity exceeded: never"


@pytest.mark.unit
def test_agents_per_process_and_the_participant_ceiling(cli, tmp_path):
    from fleet_cli.args import parse_ids
    # auto: one agent process per CPU
    assert run_fleet.agents_per_process("auto", 4, cpus=2) == 2
    assert run_fleet.agents_per_process("auto", 5, cpus=2) == 3
    assert run_fleet.agents_per_process("auto", 64, cpus=2) == 32
    assert run_fleet.agents_per_process("auto", 3, cpus=8) == 1
    assert run_fleet.agents_per_process("3", 64) == 3
    assert run_fleet.agent_groups([0, 1, 2, 3, 4], 2) == [[0, 1], [2, 3], [4]]
    # an agents' host (--only agents): three agent processes and run_fleet.py's own participant
    here = run_fleet.HostPlan.of(False, False, [0, 1, 2, 3, 4], 2)
    assert here.groups == ((0, 1), (2, 3), (4,)) and here.participants(record=False, rviz=False) == 4
    assert run_fleet.HostPlan.of(True, True, [7], 1).participants(record=True, rviz=True) == 6
    assert parse_ids("0,2,5-6") == [0, 2, 5, 6] and parse_ids("3") == [3]
    for bad in ("0", "-2", "many"):
        with pytest.raises(ValueError, match="--agents-per-process"):
            run_fleet.agents_per_process(bad, 4)
    # 40 agents one per process on one host, with the simulator, the allocator and run_fleet.py itself:
    # 43 participants, refused before anything starts
    code, out, err = cli(run_fleet.main, ["--n", "40", "--set", "field_size_m=247", "--agents-per-process", "1",
                                          "--discovery", "localhost", "--out", str(tmp_path / "x")])
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "43 DDS participants" in err and "--agents-per-process" in err and not (tmp_path / "x").exists()


@pytest.mark.system
def test_agents_grouped_per_process_fly_the_same_mission(tmp_path, ros_domain):
    """K = 1 and K = 3 agents per process: the same trajectories (every vehicle keeps its node,
    parameters, topics and MPC; only the packaging changes), the same agent files."""
    mission = ["--n", "3", "--duration", "25", "--seed", "6", "--config", "D", "--quiet"]
    runs = {k: run([*mission, "--agents-per-process", str(k), "--out", str(tmp_path / f"k{k}")], tmp_path, ros_domain)
            for k in (1, 2, 3)}                 # K = 2: a group of two beside an agent alone
    assert all(r.returncode == 0 for r in runs.values()), runs[3].stderr
    for k in (2, 3):
        assert (tmp_path / "k1" / "trajectories.csv").read_text() == \
            (tmp_path / f"k{k}" / "trajectories.csv").read_text(), k
    # no agent had to start without its peers matched (the shared reader counts for its group)
    assert "not every peer is matched" not in (tmp_path / "k3" / "logs" / "uav_agents_0-2.log").read_text()
    assert sorted(p.name for p in (tmp_path / "k3" / "logs").iterdir()) == \
        ["exit_allocator.log", "fleet_sim.log", "uav_agents_0-2.log"]
    stats = json.loads((tmp_path / "k3" / "agent_1.json").read_text())
    assert stats["process_agents"] == 3 and stats["ticks_solved"] == 25


class _Child:
    """A stand-in for a started node process: poll() as Popen's, its status set by the test."""

    def __init__(self, code=None, roles=((1, 0),)):
        self.returncode, self.roles, self.announced = code, list(roles), False

    def poll(self):
        return self.returncode


class _Launcher:
    def __init__(self):
        self.told = []

    def announce(self, q):
        q.announced = True
        self.told.append(q)


@pytest.mark.unit
def test_a_host_without_the_simulator_stops_watching_when_a_node_has_flown_the_mission(tmp_path):
    """Without the simulator, status 0 from one of this host's fleet nodes ends the watch (the
    mission is over: the others then get run_fleet.py's grace, then are stopped), while a node
    that left with another status (declared lost) leaves the others flying, watched on."""
    csv_path = tmp_path / "trajectories.csv"
    flown, stuck = _Child(0), _Child(None)          # one done with the mission, one stuck leaving
    launcher = _Launcher()
    stop = {"sig": None}
    threading.Timer(3.0, lambda: stop.update(sig=signal.SIGINT)).start()      # the watch before: for ever
    t0 = time.monotonic()
    run_fleet.watch_mission(None, [flown, stuck], stop, csv_path, 10, False, launcher, True)
    assert time.monotonic() - t0 < 1.0 and launcher.told == [flown]
    lost, flying = _Child(4), _Child(None)
    stop = {"sig": None}
    threading.Timer(0.5, lambda: stop.update(sig=signal.SIGINT)).start()
    t0 = time.monotonic()
    run_fleet.watch_mission(None, [lost, flying], stop, csv_path, 10, False, _Launcher(), True)
    assert time.monotonic() - t0 >= 0.5             # still watching the one that flies on
    # a process with no fleet role (the recorder, the RViz view) says nothing of the mission
    quiet, flying = _Child(0, roles=()), _Child(None)
    stop = {"sig": None}
    threading.Timer(0.3, lambda: stop.update(sig=signal.SIGINT)).start()
    t0 = time.monotonic()
    run_fleet.watch_mission(None, [quiet, flying], stop, csv_path, 10, False, _Launcher(), True)
    assert time.monotonic() - t0 >= 0.3


LAUNCHER_CLOSE = """
import os, sys, time
sys.path.insert(0, {root!r})
import fleet_cli.teardown
fleet_cli.teardown.TEARDOWN_GRACE_S = 1.0
from fleet_launch.supervise import Launcher
launcher = Launcher(dict(os.environ))
{hang}
t0 = time.monotonic()
launcher.close(7)
print(f"closed in {{time.monotonic() - t0:.1f}} s", flush=True)
time.sleep(2.5)                   # past the grace: a bound not taken back would end us with 7
sys.exit(0)
"""


@pytest.mark.system
@pytest.mark.parametrize("hang, code, words", [
    ("", 0, "closed in"),                                                   # the bound is taken back
    ("launcher.node.destroy_node = lambda: time.sleep(60)", 7, None),       # stuck in Python: its status
    ("import ctypes\nlauncher.node.destroy_node = lambda: ctypes.PyDLL(None).sleep(60)", 1, "Timeout"),
])
def test_run_fleets_own_graph_teardown_is_bounded_as_a_nodes(hang, code, words, ros_domain):
    """run_fleet.py closes its Launcher after the results: a Fast DDS teardown that hangs ends the
    process past the grace, with the status main was returning, or 1 with the stacks when the
    hang holds the GIL (then no Python can run), instead of keeping the host's run for ever."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", LAUNCHER_CLOSE.format(root=str(ROOT), hang=hang)],
                       capture_output=True, text=True, timeout=90, env=env, check=False)
    assert r.returncode == code, r.stdout + r.stderr
    assert words is None or words in r.stdout + r.stderr
    assert time.monotonic() - t0 < 20.0


@pytest.mark.unit
def test_only_the_fast_dds_segments_nobody_holds_are_removed(tmp_path):
    """fleet_cli.shm: a segment whose lock file is flocked (a live participant, here this test)
    stays; one whose lock is free (its process was killed) goes with its lock; ports and other
    files are not touched."""
    import fcntl

    from fleet_cli.shm import remove_zombie_segments
    live, dead = "fastrtps_0123456789abcdef", "fastrtps_fedcba9876543210"
    (tmp_path / live).write_bytes(b"x" * 300)
    (tmp_path / dead).write_bytes(b"x" * 1000)
    for name in (f"{live}_el", f"{dead}_el", "fastrtps_port7001", "fastrtps_port7001_el", "other"):
        (tmp_path / name).write_bytes(b"")
    held = os.open(tmp_path / f"{live}_el", os.O_RDONLY)
    fcntl.flock(held, fcntl.LOCK_EX)
    try:
        assert remove_zombie_segments(tmp_path) == (1, 1000)
    finally:
        os.close(held)
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(
        [live, f"{live}_el", "fastrtps_port7001", "fastrtps_port7001_el", "other"])
    assert remove_zombie_segments(tmp_path) == (1, 300)          # released: now nobody's
    assert remove_zombie_segments(tmp_path / "missing") == (0, 0)
