"""ros2: the stock ros2cli's inspection verbs on rclpy, for a running fleet (``scripts/ros2``, or
the ``fleet-ros2`` command).

    scripts/ros2 topic list [-t] [-c] [-v] [--include-hidden-topics]
    scripts/ros2 topic info TOPIC [-v]
    scripts/ros2 topic type TOPIC
    scripts/ros2 topic echo TOPIC [TYPE] [--once] [--timeout S] [--field F] [-l N | -f]
                                  [--no-arr] [--no-str] [--flow-style] [--qos-reliability R] ...
    scripts/ros2 topic hz TOPIC [--window N] [--count N] [--use-sim-time]
    scripts/ros2 node list [-a] [-c]
    scripts/ros2 param list [NODE]
    scripts/ros2 param get NODE NAME [--hide-type]

The PyPI wheels this project runs on have rclpy but not ros2cli (nor rosidl_runtime_py), so
this script gives the same commands with the same output; where a full ROS 2 install exists,
the stock ``ros2`` works on the fleet too.  Like ros2cli without its daemon, every command
first waits for DDS discovery: listings and counts for ``--spin-time`` (default 3.5 s: Fast DDS
can take one 3 s announcement period to introduce every participant), lookups of one topic
or node until it appears (failing after the spin time).  ROS_DOMAIN_ID is honoured and
ROS_AUTOMATIC_DISCOVERY_RANGE defaults to LOCALHOST, as for the fleet's nodes.

``echo`` and ``hz`` run until Ctrl-C (exit status 130), or ``echo --once`` / ``hz --count N``
(stop after N reports).  Exit status 1 with one line: unknown topic, node or parameter, or no
message within ``echo --timeout``; 2 with one line: bad command line.
"""
from __future__ import annotations

import uav_msgs_py.early_signals  # noqa: F401  first: a Ctrl-C while importing is one line, not a traceback

# isort: split

import os
import signal
import sys
import time

from fleet_cli.args import OneLineParser, non_negative_int, positive_int, positive_seconds
from fleet_cli.ros_env import check_domain, rmw_choice
from uav_msgs_py.types import message_class as _message_class

from . import fmt  # no rclpy here: --help and usage errors stay fast

DEFAULT_SPIN_TIME_S = 3.5
PUBLISHERS_QUIET_S = 0.3     # a topic's publishers are taken once their list has not changed for this long
SERVICE_TIMEOUT_S = 5.0
HZ_REPORT_PERIOD_S = 1.0

_stop = {"sig": None}


class Failure(Exception):
    """A command that cannot do what was asked: one line on stderr, exit status ``code``."""

    def __init__(self, text: str, code: int = 1):
        super().__init__(text)
        self.code = code


class Interrupted(Exception):
    """Ctrl-C or SIGTERM, noticed between two spins."""


def parse_args(argv):
    ap = OneLineParser(prog="ros2", description=__doc__.split("\n\n")[0])
    cmds = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def verb_parser(group, name, help_text):
        p = group.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--spin-time", type=positive_seconds, default=DEFAULT_SPIN_TIME_S, metavar="S",
                       help=f"at most S seconds of discovery before answering (default {DEFAULT_SPIN_TIME_S:g})")
        p.add_argument("--no-daemon", action="store_true", help="accepted for ros2cli compatibility "
                       "(there is no daemon: every command discovers the graph itself)")
        return p

    topic = cmds.add_parser("topic", help="topics: list, info, type, echo, hz").add_subparsers(
        dest="verb", metavar="VERB", required=True)
    p = verb_parser(topic, "list", "Output a list of available topics")
    p.add_argument("-t", "--show-types", action="store_true", help="additionally show the topic type")
    p.add_argument("-c", "--count-topics", action="store_true", help="only display the number of topics")
    p.add_argument("-v", "--verbose", action="store_true", help="list publishers and subscribers with counts")
    p.add_argument("--include-hidden-topics", action="store_true", help="consider hidden topics as well")

    p = verb_parser(topic, "info", "Print information about a topic")
    p.add_argument("topic_name", help="name of the topic (e.g. '/clock')")
    p.add_argument("-v", "--verbose", action="store_true",
                   help="print every publisher and subscription with its node and QoS")

    p = verb_parser(topic, "type", "Print a topic's type")
    p.add_argument("topic_name")

    p = verb_parser(topic, "echo", "Output messages from a topic")
    p.add_argument("topic_name", help="name of the topic (e.g. '/uav_0/odom')")
    p.add_argument("message_type", nargs="?", help="its type (e.g. 'nav_msgs/msg/Odometry'); "
                   "default: the type the graph reports")
    p.add_argument("--once", action="store_true", help="print the first message received, then exit")
    p.add_argument("--timeout", type=positive_seconds, default=None, metavar="S",
                   help="exit with status 1 if no message arrives within S seconds")
    p.add_argument("--field", default=None, metavar="F", help="print only this field (e.g. 'pose.pose.position')")
    p.add_argument("-f", "--full-length", action="store_true", help="never truncate arrays and strings")
    p.add_argument("-l", "--truncate-length", type=non_negative_int, default=fmt.DEFAULT_TRUNCATE_LENGTH,
                   metavar="N", help=f"truncate arrays and strings after N elements (default "
                                     f"{fmt.DEFAULT_TRUNCATE_LENGTH})")
    p.add_argument("--no-arr", action="store_true", help="do not print array fields")
    p.add_argument("--no-str", action="store_true", help="do not print string fields")
    p.add_argument("--flow-style", action="store_true", help="YAML flow style (one line per message)")
    p.add_argument("--qos-reliability", choices=("reliable", "best_effort"), default=None,
                   help="default: reliable if every publisher is")
    p.add_argument("--qos-durability", choices=("transient_local", "volatile"), default=None,
                   help="default: transient_local if every publisher is (latched topics)")
    p.add_argument("--qos-depth", type=positive_int, default=10, metavar="N", help="queue depth (default 10)")

    p = verb_parser(topic, "hz", "Print the average receiving rate to screen")
    p.add_argument("topic_name", help="name of the topic (e.g. '/clock')")
    p.add_argument("-w", "--window", type=positive_int, default=fmt.DEFAULT_WINDOW, metavar="N",
                   help=f"intervals the statistics are taken over (default {fmt.DEFAULT_WINDOW})")
    p.add_argument("--count", type=positive_int, default=None, metavar="N",
                   help="exit after N reports (default: run until Ctrl-C)")
    p.add_argument("-s", "--use-sim-time", action="store_true",
                   help="measure in the simulator's time (/clock) instead of the wall clock")
    p.add_argument("--wall-time", action="store_true", help="measure in wall time (the default)")

    node = cmds.add_parser("node", help="nodes: list").add_subparsers(dest="verb", metavar="VERB", required=True)
    p = verb_parser(node, "list", "Output a list of available nodes")
    p.add_argument("-a", "--all", action="store_true", help="display all nodes, hidden ones too")
    p.add_argument("-c", "--count-nodes", action="store_true", help="only display the number of nodes")

    param = cmds.add_parser("param", help="parameters: list, get").add_subparsers(
        dest="verb", metavar="VERB", required=True)
    p = verb_parser(param, "list", "Output a list of available parameters")
    p.add_argument("node_name", nargs="?", help="name of the node (default: every node)")
    p = verb_parser(param, "get", "Get a parameter")
    p.add_argument("node_name", help="name of the node (e.g. 'fleet_sim')")
    p.add_argument("parameter_name", help="name of the parameter (e.g. 'n_vehicles')")
    p.add_argument("--hide-type", action="store_true", help="print the value only")
    return ap.parse_args(argv)


def out(text: str = "") -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


# -- the graph -----------------------------------------------------------------------------

class Session:
    """One hidden node on its own context, spun in the calling thread."""

    def __init__(self, spin_time: float, use_sim_time: bool = False):
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        try:
            check_domain(os.environ.get("ROS_DOMAIN_ID"))    # else Fast DDS ends the process from C++
            rmw_choice()                                     # else rcl does, as rclpy loads
        except ValueError as exc:
            raise Failure(str(exc), code=2) from None
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions
        self.rclpy = rclpy
        self.spin_time = spin_time
        self.ctx = Context()
        try:
            rclpy.init(context=self.ctx, signal_handler_options=SignalHandlerOptions.NO)
            # a plain Node, unlike the fleet's (uav_msgs_py.fleet_node.NoQosEventsNode): rclpy's
            # incompatible-QoS warning is what a user echoing with the wrong QoS needs, and the
            # SingleThreadedExecutor spun here never registers the callbacks that deadlocked
            self.node = Node(f"_ros2cli_{os.getpid()}", context=self.ctx, start_parameter_services=False,
                             enable_rosout=False,
                             parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
        except Exception as exc:             # a bad ROS_DOMAIN_ID, mostly: rcl says which
            rclpy.try_shutdown(context=self.ctx)
            text = " ".join(str(exc).split(", at ")[0].split())
            raise Failure(f"cannot join the ROS graph (ROS_DOMAIN_ID="
                          f"{os.environ.get('ROS_DOMAIN_ID', '')!r}): {text}", code=2) from None
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.t0 = time.monotonic()

    def close(self) -> None:
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown(context=self.ctx)

    def spin_once(self, timeout: float = 0.05) -> None:
        if _stop["sig"] is not None:
            raise Interrupted()
        self.executor.spin_once(timeout_sec=timeout)

    def wait_until(self, pred, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while True:
            if pred():
                return True
            if time.monotonic() >= deadline:
                return False
            self.spin_once(0.05)

    def discovered(self, probe):
        """``probe()`` after the full spin time.

        DDS discovery has no end signal, and Fast DDS may take one announcement period (3 s)
        to introduce a participant that missed our first announcements (measured here: a
        complete graph of 7 nodes after 0.8 to 3.4 s), so a listing waits the whole spin time,
        as ros2cli does without its daemon."""
        self.wait_until(lambda: False, max(0.0, self.t0 + self.spin_time - time.monotonic()))
        return probe()

    def settled(self, probe, quiet: float, until: float):
        """``probe()`` once it has not changed for ``quiet`` seconds (at most until ``until``)."""
        last, since = probe(), time.monotonic()
        while True:
            now = time.monotonic()
            if now >= until or now - since >= quiet:
                return last
            self.spin_once(0.05)
            cur = probe()
            if cur != last:
                last, since = cur, time.monotonic()

    # views
    def topics(self) -> list[tuple[str, list[str]]]:
        return sorted((n, list(t)) for n, t in self.node.get_topic_names_and_types())

    def node_names(self) -> list[str]:
        return sorted(full_node_name(n, ns) for n, ns in self.node.get_node_names_and_namespaces())

    def find_topic(self, name: str) -> list[str]:
        """The types of topic ``name``, waiting up to the spin time for it to appear."""
        found = {}

        def present():
            found.update(dict(self.topics()))
            return name in found
        if not self.wait_until(present, max(0.0, self.t0 + self.spin_time - time.monotonic())):
            raise Failure(f"Unknown topic '{name}' (not seen in {self.spin_time:g} s of discovery on "
                          f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})")
        return found[name]

    def find_node(self, name: str) -> str:
        full = absolute_name(name)
        if not self.wait_until(lambda: full in self.node_names(),
                               max(0.0, self.t0 + self.spin_time - time.monotonic())):
            raise Failure(f"Node not found: '{full}' (not seen in {self.spin_time:g} s of discovery on "
                          f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})")
        return full

    def call(self, srv_type, service: str, request):
        client = self.node.create_client(srv_type, service)
        try:
            if not self.wait_until(client.service_is_ready, SERVICE_TIMEOUT_S):
                raise Failure(f"service '{service}' did not answer within {SERVICE_TIMEOUT_S:g} s")
            future = client.call_async(request)
            if not self.wait_until(future.done, SERVICE_TIMEOUT_S):
                raise Failure(f"service '{service}' did not reply within {SERVICE_TIMEOUT_S:g} s")
            if future.exception() is not None:
                raise Failure(f"service '{service}' failed: {future.exception()}")
            return future.result()
        finally:
            self.node.destroy_client(client)


def absolute_name(name: str) -> str:
    return name if name.startswith("/") else "/" + name


def full_node_name(name: str, ns: str) -> str:
    return ns.rstrip("/") + "/" + name


def resolve_topic(name: str) -> str:
    name = absolute_name(name)
    if name != "/" and name.endswith("/"):
        name = name.rstrip("/")
    return name


def message_class(type_name: str):
    """'nav_msgs/msg/Odometry' (or 'nav_msgs/Odometry') -> the class, imported now."""
    try:
        return _message_class(type_name)
    except ValueError as exc:
        raise Failure(str(exc), code=2) from None
    except LookupError as exc:
        raise Failure(str(exc)) from None


def one_type(topic: str, types: list[str]) -> str:
    if len(types) != 1:
        raise Failure(f"Cannot use topic '{topic}': it has more than one type: [{', '.join(types)}]")
    return types[0]


def reader_qos(session: Session, topic: str, a):
    """The QoS of a reader that hears every publisher: looked up from their QoS like ros2cli.

    A topic can be discovered through its subscribers before its publisher (each participant
    introduces itself in its own time), and a reader chosen with no publisher known would
    be best effort and volatile, missing a latched message: so wait for one publisher (up to
    the spin time), then for the list to settle."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    def pubs():
        return sorted((i.qos_profile.reliability.name, i.qos_profile.durability.name)
                      for i in session.node.get_publishers_info_by_topic(topic))
    session.wait_until(lambda: bool(pubs()), max(0.0, session.t0 + session.spin_time - time.monotonic()))
    found = session.settled(pubs, PUBLISHERS_QUIET_S, until=time.monotonic() + 3 * PUBLISHERS_QUIET_S)
    rel, dur = fmt.choose_qos(found)
    if getattr(a, "qos_reliability", None):
        rel = a.qos_reliability.upper()
    if getattr(a, "qos_durability", None):
        dur = a.qos_durability.upper()
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=getattr(a, "qos_depth", 10),
                      reliability=ReliabilityPolicy[rel], durability=DurabilityPolicy[dur])


# -- verbs -----------------------------------------------------------------------------------

def topic_list(s: Session, a) -> int:
    topics = s.discovered(s.topics)
    if not a.include_hidden_topics:
        topics = [(n, t) for n, t in topics if not fmt.is_hidden_name(n)]
    if a.count_topics:
        out(str(len(topics)))
    elif a.verbose:
        for title, count, word in (("Published topics:", s.node.count_publishers, "publisher"),
                                   ("Subscribed topics:", s.node.count_subscribers, "subscriber")):
            out(title)
            for n, t in topics:
                k = count(n)
                if k:
                    out(f" * {n} [{', '.join(t)}] {k} {word}{'s' if k > 1 else ''}")
            out()
    else:
        for line in fmt.format_topic_list(topics, show_types=a.show_types):
            out(line)
    return 0


def topic_info(s: Session, a) -> int:
    name = resolve_topic(a.topic_name)
    types = s.find_topic(name)
    pubs, subs = s.discovered(lambda: (s.node.get_publishers_info_by_topic(name),
                                       s.node.get_subscriptions_info_by_topic(name)))
    if not a.verbose:
        out(f"Type: {', '.join(types)}")
        out(f"Publisher count: {len(pubs)}")
        out(f"Subscription count: {len(subs)}")
        return 0
    out(f"Type: {', '.join(types)}")
    out()
    for title, infos in (("Publisher count", pubs), ("Subscription count", subs)):
        out(f"{title}: {len(infos)}")
        out()
        for info in infos:
            out(str(info))
            out()
    return 0


def topic_type(s: Session, a) -> int:
    for t in s.find_topic(resolve_topic(a.topic_name)):
        out(t)
    return 0


def topic_echo(s: Session, a) -> int:
    name = resolve_topic(a.topic_name)
    if a.message_type:
        cls = message_class(a.message_type)
        s.wait_until(lambda: name in dict(s.topics()), max(0.0, s.t0 + s.spin_time - time.monotonic()))
    else:
        cls = message_class(one_type(name, s.find_topic(name)))
    if a.field:
        try:
            fmt.get_field(cls(), a.field)
        except ValueError as exc:
            raise Failure(str(exc), code=2) from None
    opts = dict(truncate_length=None if a.full_length else a.truncate_length, no_arr=a.no_arr,
                no_str=a.no_str, flow_style=a.flow_style)
    got = []

    def on_msg(msg):
        if a.once and got:
            return
        got.append(True)
        out(fmt.echo_text(fmt.get_field(msg, a.field) if a.field else msg, **opts).rstrip("\n"))
    s.node.create_subscription(cls, name, on_msg, reader_qos(s, name, a))
    t_sub = time.monotonic()
    while not (a.once and got):
        if a.timeout is not None and not got and time.monotonic() - t_sub > a.timeout:
            raise Failure(f"no message on '{name}' within {a.timeout:g} s")
        s.spin_once(0.05)
    return 0


def topic_hz(s: Session, a) -> int:
    name = resolve_topic(a.topic_name)
    cls = message_class(one_type(name, s.find_topic(name)))
    win = fmt.RateWindow(a.window)
    clock = s.node.get_clock()

    def on_msg(_raw):
        if a.use_sim_time:
            t = clock.now().nanoseconds
            if t == 0:            # no /clock heard yet
                return
            win.add(t * 1e-9)
        else:
            win.add(time.monotonic())
    # raw: the rate needs arrivals, not contents, so nothing is deserialised
    s.node.create_subscription(cls, name, on_msg, reader_qos(s, name, a), raw=True)
    reports = 0
    last = time.monotonic()
    while a.count is None or reports < a.count:
        s.spin_once(0.05)
        now = time.monotonic()
        if now - last >= HZ_REPORT_PERIOD_S:
            st = win.report()
            if st is not None:
                out(fmt.format_rate(st))
                reports += 1
                last = now
    return 0


def node_list(s: Session, a) -> int:
    names = s.discovered(s.node_names)
    if not a.all:
        names = [n for n in names if not fmt.is_hidden_name(n)]
    if a.count_nodes:
        out(str(len(names)))
    else:
        for n in names:
            out(n)
    return 0


def _param_names(s: Session, full: str) -> list[str]:
    from rcl_interfaces.srv import ListParameters
    req = ListParameters.Request()
    req.depth = ListParameters.Request.DEPTH_RECURSIVE
    return sorted(s.call(ListParameters, f"{full}/list_parameters", req).result.names)


def param_list(s: Session, a) -> int:
    if a.node_name:
        for n in _param_names(s, s.find_node(a.node_name)):
            out(f"  {n}")
        return 0
    code = 0
    for full in [n for n in s.discovered(s.node_names) if not fmt.is_hidden_name(n)]:
        try:
            names = _param_names(s, full)
        except Failure as exc:
            print(f"{full}: {exc}", file=sys.stderr)
            code = 1
            continue
        out(f"{full}:")
        for n in names:
            out(f"  {n}")
    return code


def param_get(s: Session, a) -> int:
    from rcl_interfaces.srv import GetParameters
    full = s.find_node(a.node_name)
    res = s.call(GetParameters, f"{full}/get_parameters", GetParameters.Request(names=[a.parameter_name]))
    text = fmt.format_param_value(res.values[0], a.hide_type) if res.values else None
    if text is None:
        raise Failure(f"{fmt.PARAM_NOT_SET} ('{a.parameter_name}' on {full})")
    out(text)
    return 0


VERBS = {("topic", "list"): topic_list, ("topic", "info"): topic_info, ("topic", "type"): topic_type,
         ("topic", "echo"): topic_echo, ("topic", "hz"): topic_hz, ("node", "list"): node_list,
         ("param", "list"): param_list, ("param", "get"): param_get}


def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)

    def on_signal(signum, _frame):
        _stop["sig"] = signum
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    session = None
    try:
        session = Session(a.spin_time, use_sim_time=getattr(a, "use_sim_time", False))
        return VERBS[(a.command, a.verb)](session, a)
    except Failure as exc:
        print(f"ros2 {a.command} {a.verb}: {exc}", file=sys.stderr)
        return exc.code
    except Interrupted:
        return 128 + int(_stop["sig"])
    except BrokenPipeError:
        # a reader such as `head` left: stop quietly (and keep Python from complaining at exit)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        if session is not None:
            session.close()


if __name__ == "__main__":
    raise SystemExit(main())
