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
# The transports of the node processes (run_fleet.py --transport).  "shm": what rmw_fastrtps sets
# up, shared memory between the processes of a host and UDP beyond it.  "udp": UDPv4 alone.  Fast
# DDS's shared-memory transport has writers watch each reader's port, and a port whose reader has
# not moved for healthy_check_timeout_ms (1 s; rmw_fastrtps builds the transport itself under the
# localhost range, so no profile can change it) is marked broken and rebuilt: a process stopped or
# starved for longer than that (SIGSTOP, a debugger, a suspended laptop, an overloaded core) can
# come back deaf for good to some of its writers (eProsima/Fast-DDS#5469, #6484).  Seen here as
# a simulator, stopped 5 s, that never again heard one agent and the allocator; UDP has no such
# state, and its reliable samples lost meanwhile are repaired at the next heartbeat.
TRANSPORTS = ("shm", "udp")
UDP_PROFILE_NAME = "fastdds_fleet_udp.xml"      # written into the mission's logs directory
# participant ports probed at 127.0.0.1 by the UDP-only profile under the localhost range: what
# rmw_fastrtps's own localhost transport sets (maxInitialPeersRange)
LOCALHOST_PEER_PORTS = 32


def child_env(discovery: str | None = None, peers: str | None = None, transport: str = "shm",
              profile_dir: Path | None = None) -> dict:
    """The environment of every node process: this one's, with the discovery range and static
    peers asked for (DDS stays on this machine unless told otherwise), the project on
    PYTHONPATH, unbuffered logs and one BLAS thread per process.

    ``transport`` "udp" (TRANSPORTS) writes the fleet's profile with UDPv4 alone into
    ``profile_dir`` (UDP_PROFILE_NAME) and names it.  Under the localhost range the children then
    run under the subnet one, since rmw_fastrtps adds its own shared-memory transport to any
    profile under localhost; the profile keeps them on 127.0.0.1 instead (udp_profile).
    ValueError for what that cannot serve: a profile of the user's, or static peers under the
    localhost range (they are off the loopback interface)."""
    env = dict(os.environ)
    if discovery is not None:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery.upper()
    keep_dds_local(env)
    check_transport(transport, env["ROS_AUTOMATIC_DISCOVERY_RANGE"], env, peers)
    if peers:
        # rmw's own variable: unicast discovery of these hosts, whatever the range
        env["ROS_STATIC_PEERS"] = ";".join(x.strip() for x in peers.split(",") if x.strip())
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    if transport == "udp":
        loopback = env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        if profile_dir is None:
            raise ValueError("--transport udp needs a directory for its Fast DDS profile")
        path = Path(profile_dir) / UDP_PROFILE_NAME
        path.write_text(udp_profile(FASTDDS_PROFILE.read_text(), loopback))
        env[PROFILE_ENVS[0]] = str(path)
        if loopback:
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    elif not any(env.get(k) for k in PROFILE_ENVS):   # a profile the user named wins
        env[PROFILE_ENVS[0]] = str(FASTDDS_PROFILE)
    env["PYTHONUNBUFFERED"] = "1"
    single_threaded_blas(env)
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


def _default_participant(xml_text: str):
    """``xml_text`` parsed (ElementTree, the profiles namespace kept as the default one) and its
    default participant profile: (root, participant); ValueError if it has none."""
    import xml.etree.ElementTree as ET
    ET.register_namespace("", _PROFILES_NS)
    root = ET.fromstring(xml_text)
    participant = next((e for e in root.iter(_q("participant")) if e.get("is_default_profile") == "true"), None)
    if participant is None:
        raise ValueError("no default participant profile")
    return root, participant


def _q(tag: str) -> str:
    """A tag of the Fast DDS profiles namespace, as ElementTree names it."""
    return f"{{{_PROFILES_NS}}}{tag}"


def _child(parent, tag: str):
    """``parent``'s ``tag`` element, made (last) if it has none."""
    import xml.etree.ElementTree as ET
    found = parent.find(_q(tag))
    return found if found is not None else ET.SubElement(parent, _q(tag))


def _profiles_text(root) -> str:
    import xml.etree.ElementTree as ET
    return ET.tostring(root, encoding="unicode")


def announcing_profile(xml_text: str, period_s: float) -> str:
    """A Fast DDS profiles document like ``xml_text`` whose default participant profile
    announces itself every ``period_s`` (``rtps/builtin/discovery_config/leaseAnnouncement``);
    the rest is unchanged.  ValueError if it has no default participant profile."""
    root, participant = _default_participant(xml_text)
    lease = _child(_child(_child(_child(participant, "rtps"), "builtin"), "discovery_config"), "leaseAnnouncement")
    sec, nsec = divmod(round(period_s * 1e9), 1_000_000_000)
    _child(lease, "sec").text, _child(lease, "nanosec").text = str(sec), str(nsec)
    return _profiles_text(root)


def check_transport(transport: str, discovery: str, environ, peers: str | None = None) -> None:
    """ValueError (one line) unless ``transport`` (TRANSPORTS) can serve the discovery range
    ``discovery`` with the environment ``environ`` and the static peers (``peers``, or
    ``$ROS_STATIC_PEERS``): "udp" writes a profile of its own, so none of the user's may be named,
    and keeps the localhost range on 127.0.0.1, where no static peer is."""
    if transport not in TRANSPORTS:
        raise ValueError(f"--transport {transport}: expected one of {', '.join(TRANSPORTS)}")
    if transport != "udp":
        return
    # the fleet's own profile (what the test suite names for its own participants) is not yours
    named = [f"${k}" for k in PROFILE_ENVS if environ.get(k) and environ[k] != str(FASTDDS_PROFILE)]
    if named:
        raise ValueError(f"--transport udp writes a Fast DDS profile of its own, and {named[0]} names "
                         f"yours: unset it, or set the transports in your profile")
    if discovery.upper() == "LOCALHOST" and (peers or environ.get("ROS_STATIC_PEERS")):
        raise ValueError("--transport udp keeps the localhost discovery range on 127.0.0.1, where "
                         "static peers are not: use --discovery subnet with --peers")


def udp_profile(xml_text: str, loopback: bool) -> str:
    """A Fast DDS profiles document like ``xml_text`` whose default participant has one transport,
    UDPv4, and no built-in ones (so no shared memory: TRANSPORTS); the rest is unchanged.
    ``loopback``: what rmw_fastrtps sets up for the localhost discovery range, less its
    shared-memory transport: the transport bound to 127.0.0.1 alone, 127.0.0.1 as the initial
    peer, LOCALHOST_PEER_PORTS participants probed there (and no multicast leaves the host).
    ValueError if it has no default participant profile or already names transports."""
    import xml.etree.ElementTree as ET
    root, participant = _default_participant(xml_text)
    if root.find(_q("transport_descriptors")) is not None or \
            participant.find(f"{_q('rtps')}/{_q('userTransports')}") is not None:
        raise ValueError("the profile already names its transports")

    def element(tag, text=None, parent=None):
        e = ET.Element(_q(tag)) if parent is None else ET.SubElement(parent, _q(tag))
        e.text = text
        return e
    descriptors = element("transport_descriptors")
    root.insert(0, descriptors)
    udp = element("transport_descriptor", parent=descriptors)
    element("transport_id", "fleet_udp", udp)
    element("type", "UDPv4", udp)
    if loopback:
        element("address", "127.0.0.1", element("interfaceWhiteList", parent=udp))
        element("maxInitialPeersRange", str(LOCALHOST_PEER_PORTS), udp)
    rtps = _child(participant, "rtps")
    # first, where a reader of the profile looks (the schema leaves the order free: xs:all)
    rtps.insert(0, element("useBuiltinTransports", "false"))
    transports = element("userTransports")
    element("transport_id", "fleet_udp", transports)
    rtps.insert(0, transports)
    if loopback:
        peers = element("initialPeersList")
        element("address", "127.0.0.1", element("udpv4", parent=element("locator", parent=peers)))
        _child(rtps, "builtin").insert(0, peers)
    return _profiles_text(root)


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
    domain.  It publishes and reads the graph only, so it needs no executor.  ``mission_id``: the
    mission of this host's simulator (run_fleet.py draws it), which its departures are stamped
    with (codec.encode_departure); without the simulator here they go unstamped."""

    def __init__(self, env: dict, mission_id: str | None = None):
        import rclpy
        from rclpy.context import Context
        from std_msgs.msg import Int32MultiArray

        from uav_msgs_py import qos
        from uav_msgs_py.fleet_node import NoQosEventsNode
        self.rclpy = rclpy
        self.mission_id = mission_id
        # what rmw reads as the participant is made, for the making only: a later mission in this
        # process (another transport, say) starts from the user's environment again
        graph = {k: env[k] for k in GRAPH_ENVS if k in env}
        self.domain = int(env.get("ROS_DOMAIN_ID", "0") or 0)
        self.ctx = Context()
        # with the fleet's own profile (not one the user named): announce faster (LAUNCHER_ANNOUNCE_S).
        # Fast DDS reads the profiles file once, when this process's first participant is made
        named = env.get(PROFILE_ENVS[0])
        ours = named is not None and not env.get(PROFILE_ENVS[1]) and \
            (named == str(FASTDDS_PROFILE) or Path(named).name == UDP_PROFILE_NAME)
        with tempfile.TemporaryDirectory() as tmp:
            profile = Path(tmp) / "fastdds_launcher.xml"
            if ours:
                profile.write_text(announcing_profile(Path(named).read_text(), LAUNCHER_ANNOUNCE_S))
            with environ_set({**graph, **({PROFILE_ENVS[0]: str(profile)} if ours else {})}):
                rclpy.init(context=self.ctx, domain_id=self.domain)
                self.node = NoQosEventsNode(f"fleet_launcher_{os.getpid()}", context=self.ctx,
                                            start_parameter_services=False, enable_rosout=False)
        self.pub = self.node.create_publisher(Int32MultiArray, topics.DEPARTURES, qos.DEPARTURES)
        self._unflushed = False

    def announce(self, proc: subprocess.Popen) -> None:
        """Say, once, that the nodes of ``proc`` exited, with its exit status."""
        if proc.announced or proc.poll() is None:
            return
        from uav_msgs_py import codec
        proc.announced = True
        for role in proc.roles:
            self.pub.publish(codec.encode_departure(*role, exit_status(proc.returncode), self.mission_id))
            self._unflushed = True

    def node_names(self) -> set[str]:
        return set(self.node.get_node_names())

    def flush(self) -> None:
        """Wait (at most 1 s) until what was announced since the last flush is delivered.

        Once only: a reader that did not acknowledge within the second is most often a killed
        process's, whose participant stays on the graph until its lease runs out (Fast DDS's
        default, 20 s), and waiting for it again only held up run_fleet.py's exit by another
        second after a simulator crash."""
        from rclpy.duration import Duration
        if self._unflushed:
            self._unflushed = False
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
