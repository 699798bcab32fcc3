"""The fleet split across hosts: two network namespaces joined by a veth pair.

Namespace A holds the simulator and the allocator, namespace B the agents; each has only its
end of the veth (198.18.0.0/24, a benchmarking range that routes nowhere) and its own
loopback, so DDS must discover and talk across the link as between two machines.  The split
mission must give the same trajectories.csv as the same mission on one host (lockstep).
Needs root (CI runs as root); otherwise skipped with the reason.
"""
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.system

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "run_fleet.py"
MISSION = ["--n", "3", "--duration", "40", "--seed", "5", "--config", "D", "--quiet"]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=20)


@pytest.fixture(params=["multicast", "static"])
def two_hosts(request):
    """Two namespaces; with "multicast" a multicast route on the link (SUBNET discovery), with
    "static" none, so that only ROS_STATIC_PEERS can join them."""
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2) to create network namespaces")
    if os.geteuid() != 0:
        pytest.skip("creating network namespaces needs root (CI runs as root)")
    tag = os.getpid() % 100000
    a, b = f"uavfleet_a{tag}", f"uavfleet_b{tag}"
    va, vb = f"uva{tag}", f"uvb{tag}"          # interface names: at most 15 characters
    made = []
    try:
        for ns in (a, b):
            _ip("netns", "add", ns)
            made.append(ns)
        _ip("link", "add", va, "type", "veth", "peer", "name", vb)
        for ns, dev, addr in ((a, va, "198.18.0.1/24"), (b, vb, "198.18.0.2/24")):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", addr, "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            if request.param == "multicast":      # SUBNET discovery (SPDP) needs a route over the link
                _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
    except subprocess.CalledProcessError as exc:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot create network namespaces here: {exc.stderr.strip() or exc}")
    try:
        yield a, b, request.param
    finally:
        for ns in made:                     # deleting a namespace removes its end of the veth
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)
        assert not {a, b} & set(subprocess.run(["ip", "netns", "list"], capture_output=True,
                                               text=True).stdout.split())


def _fleet(args, out, domain, ns=None):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    cmd = [sys.executable, str(SCRIPT), *MISSION, *args, "--out", str(out)]
    if ns is not None:
        cmd = ["ip", "netns", "exec", ns, *cmd]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def _finish(proc, timeout=240):
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"timed out:\n{out}")
    return proc.returncode, out


def test_a_mission_split_across_two_hosts_flies_as_on_one(two_hosts, tmp_path, ros_domain):
    ns_a, ns_b, how = two_hosts
    t0 = time.monotonic()
    code, log = _finish(_fleet([], tmp_path / "one", ros_domain))
    one_wall = time.monotonic() - t0
    assert code == 0, log
    t0 = time.monotonic()
    if how == "multicast":
        net_a = net_b = ["--discovery", "subnet"]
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
