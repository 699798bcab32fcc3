"""QoS profiles, always explicit.

Lockstep means a lost message stalls a tick until a timeout, so every data topic is
RELIABLE; a depth of 50 ticks absorbs a slow subscriber without dropping.  State that a
late joiner must see (exits, the assignment, the map) is LATCHED: RELIABLE +
TRANSIENT_LOCAL with depth 1, as ROS users expect for maps.
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
