"""The fleet split across hosts: two network namespaces joined by a veth pair.

Namespace A holds the simulator and the allocator, namespace B the agents; each has only its
end of the veth (198.18.0.0/24, a benchmarking range that routes nowhere) and its own
loopback, so DDS must discover and talk across the link as between two machines.  The split
mission must give the same trajectories.csv as the same mission on one host (lockstep).
Needs root (CI runs as root); otherwise skipped with the reason.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.system

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "run_fleet.py"
MISSION = ["--n", "3", "--duration", "40", "--seed", "5", "--config", "D", "--quiet"]


@pytest.fixture(params=["multicast", "static", "udp"])
def two_hosts(request):
    """Two namespaces; with "multicast" a multicast route on the link (SUBNET discovery), with
    "static" none, so that only ROS_STATIC_PEERS can join them; "udp" is "multicast" with the
    node processes on UDP alone (run_fleet.py --transport udp)."""
    from fleet_launch.netns import NetnsUnavailable, TwoHosts
    try:
        hosts = TwoHosts(f"{os.getpid() % 100000}{request.param[0]}", multicast=request.param != "static")
        with hosts:
            yield hosts.a, hosts.b, request.param
    except NetnsUnavailable as exc:
        pytest.skip(str(exc))
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()
    assert not {hosts.a, hosts.b} & set(out)          # removed, whatever happened


@pytest.fixture
def lossy_hosts():
    """Two namespaces joined by a link whose loss and partitions the test sets (nftables)."""
    from fleet_launch.netns import NetnsUnavailable, TwoHosts
    if TwoHosts.faults_available() is not None:
        pytest.skip(TwoHosts.faults_available())
    try:
        with TwoHosts(f"{os.getpid() % 100000}l") as hosts:
            yield hosts
    except NetnsUnavailable as exc:
        pytest.skip(str(exc))


def _fleet(args, out, domain, ns=None):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    cmd = [sys.executable, str(SCRIPT), *MISSION, *args, "--out", str(out)]
    if ns is not None:
        cmd = ["ip", "netns", "exec", ns, *cmd]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    proc.out_dir = Path(out)
    return proc


def _node_logs(root: Path, lines: int = 40) -> str:
    """The last lines of every node's log of this test (both hosts): what a hang left behind."""
    tails = []
    for log in sorted(root.glob("*/logs/*.log")):
        last = log.read_text(errors="replace").splitlines()[-lines:]
        tails.append(f"\n--- {log.relative_to(root)}:\n" + "\n".join(last))
    return "".join(tails)


def _dump_stacks(pid: int) -> None:
    """SIGUSR1 to run_fleet.py ``pid`` and its node processes: each writes its threads' stacks
    (run_fleet.py to the test's pipe, each node to its log), so a hang shows where it waits."""
    from fleet_launch.procfs import children_of
    for kid in [pid, *children_of(pid)]:
        try:
            os.kill(kid, signal.SIGUSR1)
        except ProcessLookupError:
            pass
    time.sleep(1.0)


def _finish(proc, timeout=240):
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _dump_stacks(proc.pid)
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"timed out:\n{out}{_node_logs(proc.out_dir.parent)}")
    return proc.returncode, out


def test_a_mission_split_across_two_hosts_flies_as_on_one(two_hosts, tmp_path, ros_domain):
    ns_a, ns_b, how = two_hosts
    t0 = time.monotonic()
    code, log = _finish(_fleet([], tmp_path / "one", ros_domain))
    one_wall = time.monotonic() - t0
    assert code == 0, log
    t0 = time.monotonic()
    if how in ("multicast", "udp"):
        net_a = net_b = ["--discovery", "subnet"] + (["--transport", "udp"] if how == "udp" else [])
    else:                                   # no multicast: each host names the other
        net_a, net_b = ["--peers", "198.18.0.2"], ["--peers", "198.18.0.1"]
    # the agents' host first: the split start must wait for the other host, and say so
    agents = _fleet(["--only", "agents", *net_b], tmp_path / "b", ros_domain, ns_b)
    time.sleep(1.0)
    sim = _fleet(["--only", "sim,allocator", *net_a], tmp_path / "a", ros_domain, ns_a)
    code_a, log_a = _finish(sim)
    code_b, log_b = _finish(agents)
    split_wall = time.monotonic() - t0
    assert code_a == 0 and code_b == 0, log_a + log_b
    assert "waiting for" in log_b and "expected from other hosts" in log_b
    assert "the simulator's host writes the mission's results" in log_b
    assert (tmp_path / "a" / "trajectories.csv").read_text() == (tmp_path / "one" / "trajectories.csv").read_text()
    assert not (tmp_path / "b" / "trajectories.csv").exists()
    assert sorted(p.name for p in (tmp_path / "b").glob("agent_*.json")) == [f"agent_{i}.json" for i in range(3)]
    print(f"{how}: one host {one_wall:.1f} s, two namespaces {split_wall:.1f} s")


def test_a_lossy_link_and_a_partition_change_nothing(lossy_hosts, tmp_path, ros_domain):
    """10 % of the packets dropped both ways for the whole mission, and the link cut for 3 s in
    the middle of it: the split mission still gives the one-host trajectories (lockstep waits,
    Fast DDS repairs what was lost at the fleet profile's 50 ms heartbeats) and nobody is lost."""
    from fleet_sim.records import last_recorded_tick
    hosts = lossy_hosts
    code, log = _finish(_fleet([], tmp_path / "one", ros_domain))
    assert code == 0, log
    hosts.set_loss(10)
    net = ["--discovery", "subnet"]
    agents = _fleet(["--only", "agents", *net], tmp_path / "b", ros_domain, hosts.b)
    sim = _fleet(["--only", "sim,allocator", *net], tmp_path / "a", ros_domain, hosts.a)
    cut_at = None
    t0 = time.monotonic()
    while sim.poll() is None and time.monotonic() - t0 < 240:
        tick = last_recorded_tick(tmp_path / "a" / "trajectories.csv")
        if cut_at is None and tick is not None and tick >= 15:
            hosts.partition(True)
            cut_at = time.monotonic()
        if cut_at is not None and hosts.cut and time.monotonic() - cut_at > 3.0:
            hosts.partition(False)
        time.sleep(0.05)
    code_a, log_a = _finish(sim)
    code_b, log_b = _finish(agents)
    assert cut_at is not None and not hosts.cut
    assert code_a == 0 and code_b == 0, log_a + log_b
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["lost_vehicles"] == [] and not s["interrupted"]
    assert (tmp_path / "a" / "trajectories.csv").read_text() == (tmp_path / "one" / "trajectories.csv").read_text()


def test_a_missing_host_is_named_and_times_out(tmp_path, ros_domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    r = subprocess.run([sys.executable, str(SCRIPT), *MISSION, "--only", "agent=0-1", "--set",
                        "startup_timeout_s=4", "--out", str(tmp_path / "x")],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 3, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "still missing" in err[0]
    assert "exit_allocator" in err[0] and "fleet_sim" in err[0] and "uav_agent_2" in err[0]
    assert "uav_agent_0" not in err[0]
