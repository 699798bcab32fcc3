"""The fleet's node processes: their environment, start, watch and orderly stop."""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fleet_cli.children import die_with_parent, stop_groups
from fleet_cli.ros_env import environ_set, keep_dds_local, single_threaded_blas
from fleet_cli.teardown import leave_if_stuck
from fleet_core.params import MissionParams
from uav_msgs_py import topics

ROOT = Path(__file__).resolve().parent.parent
# the fleet's Fast DDS profile (fast heartbeats: a lost sample is repaired in tens of ms, not 3 s)
FASTDDS_PROFILE = ROOT / "config" / "fastdds_fleet.xml"
PROFILE_ENVS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")   # Fast DDS 2.x, 3.x
# what a node process needs of this process's environment to join the same graph
GRAPH_ENVS = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", *PROFILE_ENVS)
# How often the Launcher's participant announces itself (s), against the fleet profile's 0.5 s.
# The Launcher joins the domain before the node processes (their imports take longer), and a
# participant that was there first was found by the later ones only at its next periodic
# announcement: up to 0.5 s after they joined, often after tick 0.  Each of them then opened the
# Launcher's shared-memory ports in the loop, and as the Launcher's ports carry nothing, Fast DDS's
# port health check could wait a full 333 ms there (eProsima/Fast-DDS#6535: a third of
# healthy_check_timeout_ms, which rmw_fastrtps fixes at 1000 under the localhost discovery
# range), holding up that participant's sends: one tick of the quick start took 336 ms, in 5
# of 12 runs (2.4 ms the others; AMD EPYC, calibration 10 ms).  Announcing every 50 ms, the
# Launcher is found within the node processes' start-up: 0 of 12.  One participant's 20
# announcements a second are a few kB/s.
LAUNCHER_ANNOUNCE_S = 0.05
_PROFILES_NS = "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"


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
    if not any(env.get(k) for k in PROFILE_ENVS):      # a profile the user named wins
        env[PROFILE_ENVS[0]] = str(FASTDDS_PROFILE)
    env["PYTHONUNBUFFERED"] = "1"
    single_threaded_blas(env)
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


def announcing_profile(xml_text: str, period_s: float) -> str:
    """A Fast DDS profiles document like ``xml_text`` whose default participant profile
    announces itself every ``period_s`` (``rtps/builtin/discovery_config/leaseAnnouncement``);
    the rest is unchanged.  ValueError if it has no default participant profile."""
    import xml.etree.ElementTree as ET
    ET.register_namespace("", _PROFILES_NS)
    root = ET.fromstring(xml_text)

    def child(parent, tag):
        found = parent.find(f"{{{_PROFILES_NS}}}{tag}")
        return found if found is not None else ET.SubElement(parent, f"{{{_PROFILES_NS}}}{tag}")
    participant = next((e for e in root.iter(f"{{{_PROFILES_NS}}}participant")
                        if e.get("is_default_profile") == "true"), None)
    if participant is None:
        raise ValueError("no default participant profile")
    lease = child(child(child(child(participant, "rtps"), "builtin"), "discovery_config"), "leaseAnnouncement")
    sec, nsec = divmod(round(period_s * 1e9), 1_000_000_000)
    child(lease, "sec").text, child(lease, "nanosec").text = str(sec), str(nsec)
    return ET.tostring(root, encoding="unicode")


def exit_status(returncode: int | None) -> int:
    """A child's exit status as a shell says it: 128 + n when signal n ended it."""
    if returncode is None:
        return 0
    return 128 - returncode if returncode < 0 else returncode


def start(name: str, module: str, args: list[str], logs: Path, env: dict,
          roles: list[tuple[int, int]] | None = None, nodes: list[str] | None = None) -> subprocess.Popen:
    """Start one node process (``logs/<name>.log``).  ``nodes``: the ROS nodes it runs (default
    ``[name]``); ``roles``: what its exit means, one (codec.AGENT, i), ... per node the mission
    depends on (none for the recorder, the viewer)."""
    log = open(logs / f"{name}.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=env, start_new_session=True, cwd=str(ROOT),
                            preexec_fn=die_with_parent if sys.platform.startswith("linux") else None)
    proc.node_name = name
    proc.nodes = nodes or [name]
    proc.log = log
    proc.roles = roles or []
    proc.announced = False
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


class Launcher:
    """This host's orchestrator on the ROS graph: a participant of its own that says when one of
    its children's processes exits (``/fleet/departures``: the others then stop waiting for it
    at once instead of after ``partition_timeout_s``), and sees which fleet nodes are on the
    domain.  It publishes and reads the graph only, so it needs no executor."""

    def __init__(self, env: dict):
        import rclpy
        from rclpy.context import Context
        from std_msgs.msg import Int32MultiArray

        from uav_msgs_py import qos
        from uav_msgs_py.fleet_node import NoQosEventsNode
        self.rclpy = rclpy
        os.environ.update({k: env[k] for k in GRAPH_ENVS if k in env})
        self.domain = int(env.get("ROS_DOMAIN_ID", "0") or 0)
        self.ctx = Context()
        # with the fleet's own profile (not one the user named): announce faster (LAUNCHER_ANNOUNCE_S).
        # Fast DDS reads the profiles file once, when this process's first participant is made
        ours = env.get(PROFILE_ENVS[0]) == str(FASTDDS_PROFILE) and not env.get(PROFILE_ENVS[1])
        with tempfile.TemporaryDirectory() as tmp:
            profile = Path(tmp) / "fastdds_launcher.xml"
            if ours:
                profile.write_text(announcing_profile(FASTDDS_PROFILE.read_text(), LAUNCHER_ANNOUNCE_S))
            with environ_set({PROFILE_ENVS[0]: str(profile)} if ours else {}):
                rclpy.init(context=self.ctx, domain_id=self.domain)
                self.node = NoQosEventsNode(f"fleet_launcher_{os.getpid()}", context=self.ctx,
                                            start_parameter_services=False, enable_rosout=False)
        self.pub = self.node.create_publisher(Int32MultiArray, topics.DEPARTURES, qos.DEPARTURES)

    def announce(self, proc: subprocess.Popen) -> None:
        """Say, once, that the nodes of ``proc`` exited, with its exit status."""
        if proc.announced or proc.poll() is None:
            return
        from uav_msgs_py import codec
        proc.announced = True
        for role in proc.roles:
            self.pub.publish(codec.encode_departure(*role, exit_status(proc.returncode)))

    def node_names(self) -> set[str]:
        return set(self.node.get_node_names())

    def flush(self) -> None:
        """Wait (at most 1 s) until what was announced is delivered."""
        from rclpy.duration import Duration
        self.pub.wait_for_all_acked(Duration(seconds=1.0))

    def close(self, code: int) -> None:
        """Leave the graph (:meth:`flush` first).  The teardown is bounded as a node's is
        (fleet_cli.teardown): past its grace the process ends with ``code``, the status it
        was about to return, or with 1 if Fast DDS hangs holding the GIL; so call it after the
        results are written."""
        cancel = leave_if_stuck(code)
        try:
            self.flush()
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown(context=self.ctx)
            cancel()


def wait_for_peers(p: MissionParams, procs: list, launcher: Launcher, stop: dict, prog: str) -> str:
    """A partial start (--only): wait until every fleet node is on the domain, saying who is
    still missing, for at most startup_timeout_s.  Returns ``"all"`` (everyone seen), ``"exit"``
    (one of this host's nodes exited first: the caller looks at it) or ``"timeout"`` (after one
    error line), or ``"signal"``.

    The nodes would wait for each other anyway (the simulator before tick 0, the agents for
    the first tick); this is for the person at the terminal, who otherwise sees nothing
    while another host is not up yet.  A node seen once counts as there (a short mission can
    be over, and its nodes gone, before this watcher has discovered them all), and the wait
    ends as soon as one of this host's nodes is done."""
    domain = launcher.domain
    expected = fleet_node_names(p)
    local = {name for q in procs for name in q.nodes}
    seen: set[str] = set()
    t0 = time.monotonic()
    said = None
    while stop["sig"] is None:
        seen |= launcher.node_names()
        missing = sorted(expected - seen)
        if any(q.poll() is not None for q in procs):
            return "exit"
        if not missing:
            print(f"all {len(expected)} fleet nodes are on ROS_DOMAIN_ID={domain} "
                  f"({time.monotonic() - t0:.1f} s)", flush=True)
            return "all"
        if missing != said:
            remote = [m for m in missing if m not in local]
            print("waiting for " + ", ".join(missing) +
                  (f" ({len(remote)} expected from other hosts)" if remote else ""), flush=True)
            said = missing
        if time.monotonic() - t0 > p.startup_timeout_s:
            print(f"{prog}: error: after {p.startup_timeout_s:.0f} s still missing on ROS_DOMAIN_ID="
                  f"{domain}: {', '.join(missing)} (same domain, seed and --discovery on every host?)",
                  file=sys.stderr)
            return "timeout"
        time.sleep(0.1)
    return "signal"
