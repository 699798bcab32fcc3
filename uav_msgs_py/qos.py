"""QoS profiles, always explicit.

Lockstep means a lost message stalls a tick until a timeout, so every data topic is
RELIABLE; a depth of 50 ticks absorbs a slow subscriber without dropping.  State that a
late joiner must see (exits, the assignment, the map) is LATCHED: RELIABLE +
TRANSIENT_LOCAL with depth 1, as ROS users expect for maps.
"""
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

def fleet_reliable(n_vehicles: int) -> QoSProfile:
    """RELIABLE for a topic every vehicle publishes on once a tick (``/fleet/coop_update``).

    KEEP_LAST depth is per reader across all writers of a keyless topic, so it must hold a
    few ticks of the whole fleet's messages, or a reader busy solving would lose the oldest.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(50, 4 * n_vehicles),
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


# Departures: every one a late joiner must still hear (a writer announces a few at most)
DEPARTURES = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=64,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)

# diagnostics: the ROS convention (what rqt_robot_monitor and the aggregator subscribe with)
DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# Readers of latched topics: transient local too (to get the latest on joining), but with a
# deep queue, so that a burst on the topic (a stranger flooding it) cannot push the one
# message that matters out before it is read (measured: a depth-1 reader lost the agents'
# cost rows under a 100 Hz flood and the mission never started).
LATCHED_READER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)


# No QoS event handlers on the fleet's publishers and subscriptions.  rclpy gives each one, by
# default, handlers for the incompatible-QoS and incompatible-type events (they log a warning), and
# the EventsExecutor registers a middleware callback for each.  In rmw_fastrtps 8.4.3 (these Jazzy
# wheels) registering one holds the event's mutex while it reads the DataReader's (DataWriter's)
# status, and a Fast DDS thread reporting a status change (a peer matched or lost) holds the
# reader's mutex and waits for the event's: an AB-BA deadlock, with the GIL held on our side
# (ros2/rmw_fastrtps#890, fixed upstream in June 2026).  A hung agent's stack, caught by
# fleet_cli.teardown's watchdog as it left beside a dying simulator, ended in rclpy's
# EventHandler.__exit__ as the EventsExecutor let go of the handler.  The fleet's topics all take
# their QoS from this module, so the handlers had nothing to report; a user's tool with a
# mismatched QoS still warns on its side.  uav_msgs_py.fleet_node.NoQosEventsNode applies these.
NO_PUBLISHER_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
NO_SUBSCRIPTION_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)
