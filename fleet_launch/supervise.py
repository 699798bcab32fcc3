"""The fleet's node processes: their environment, start, watch and orderly stop."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from fleet_cli.children import die_with_parent, stop_groups
from fleet_cli.ros_env import keep_dds_local, single_threaded_blas
from fleet_core.params import MissionParams
from uav_msgs_py import topics

ROOT = Path(__file__).resolve().parent.parent


def child_env(discovery: str | None = None, peers: str | None = None) -> dict:
    """The environment of every node process: this one's, with the discovery range and static
    peers asked for (DDS stays on this machine unless told otherwise), the project on
    PYTHONPATH, unbuffered logs and one BLAS thread per process."""
    env = dict(os.environ)
    if discovery is not None:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery.upper()
    keep_dds_local(env)
    if peers:
        # rmw's own variable: unicast discovery of these hosts, whatever the range
        env["ROS_STATIC_PEERS"] = ";".join(x.strip() for x in peers.split(",") if x.strip())
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env["PYTHONUNBUFFERED"] = "1"
    single_threaded_blas(env)
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


def start(name: str, module: str, args: list[str], logs: Path, env: dict) -> subprocess.Popen:
    log = open(logs / f"{name}.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=env, start_new_session=True, cwd=str(ROOT),
                            preexec_fn=die_with_parent if sys.platform.startswith("linux") else None)
    proc.node_name = name
    proc.log = log
    return proc


def stop_all(procs: list[subprocess.Popen]) -> None:
    """SIGINT, then SIGTERM, then SIGKILL to each child's process group; reap all."""
    by_pid = {p.pid: p for p in procs}
    stop_groups(list(by_pid), lambda pid: by_pid[pid].poll() is None)
    for p in procs:
        try:
            p.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            pass
        p.log.close()


def fleet_node_names(p: MissionParams) -> set[str]:
    return {topics.SIM_NODE, topics.ALLOCATOR_NODE, *(topics.agent_node_name(i) for i in range(p.n_vehicles))}


def wait_for_peers(p: MissionParams, procs: list, env: dict, stop: dict, prog: str) -> bool:
    """A partial start (--only): wait until every fleet node is on the domain, saying who is
    still missing, for at most startup_timeout_s.  Returns False (after one error line) on
    timeout or a signal.

    The nodes would wait for each other anyway (the simulator before tick 0, the agents for
    the first tick); this is for the person at the terminal, who otherwise sees nothing
    while another host is not up yet.  A node seen once counts as there (a short mission can
    be over, and its nodes gone, before this watcher has discovered them all), and the wait
    ends as soon as one of this host's nodes is done."""
    import rclpy
    from rclpy.context import Context
    domain = int(env.get("ROS_DOMAIN_ID", "0") or 0)
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS") if k in env})
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("fleet_launcher_%d" % os.getpid(), context=ctx)
    try:
        expected = fleet_node_names(p)
        local = {q.node_name for q in procs}
        seen: set[str] = set()
        t0 = time.monotonic()
        said = None
        while stop["sig"] is None:
            seen |= set(node.get_node_names())
            missing = sorted(expected - seen)
            if any(q.poll() is not None for q in procs):
                return True                    # the mission ran (or a node failed): main() takes over
            if not missing:
                print(f"all {len(expected)} fleet nodes are on ROS_DOMAIN_ID={domain} "
                      f"({time.monotonic() - t0:.1f} s)", flush=True)
                return True
            if missing != said:
                remote = [m for m in missing if m not in local]
                print("waiting for " + ", ".join(missing) +
                      (f" ({len(remote)} expected from other hosts)" if remote else ""), flush=True)
                said = missing
            if time.monotonic() - t0 > p.startup_timeout_s:
                print(f"{prog}: error: after {p.startup_timeout_s:.0f} s still missing on ROS_DOMAIN_ID="
                      f"{domain}: {', '.join(missing)} (same domain, seed and --discovery on every host?)",
                      file=sys.stderr)
                return False
            time.sleep(0.25)
        return False
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
