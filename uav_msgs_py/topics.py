"""Topic and frame names (the single definition; nodes and tools import these).

Per vehicle ``i`` (namespace ``/uav_<i>``):

=========================  ================================  ============  =============
topic                      type                              publisher     QoS
=========================  ================================  ============  =============
/uav_<i>/odom              nav_msgs/Odometry                 fleet_sim     RELIABLE
/uav_<i>/cmd_accel         geometry_msgs/AccelStamped        uav_agent     RELIABLE
/uav_<i>/predicted_path    nav_msgs/Path                     uav_agent     RELIABLE
/uav_<i>/exit_costs        std_msgs/Float64MultiArray        uav_agent     LATCHED
=========================  ================================  ============  =============

Fleet-wide:

=========================  ================================  ============  =============
/clock                     rosgraph_msgs/Clock               fleet_sim     RELIABLE
/fleet/status              std_msgs/Int32MultiArray          fleet_sim     RELIABLE
/fleet/exits               std_msgs/Float64MultiArray        fleet_sim     LATCHED
/fleet/initial_states      std_msgs/Float64MultiArray        fleet_sim     LATCHED
/fleet/coop_update         std_msgs/Float64MultiArray        uav_agent     qos.fleet_reliable(n)
/fleet/map                 nav_msgs/OccupancyGrid            fleet_sim     LATCHED
/fleet/assignment          std_msgs/Int32MultiArray          exit_allocator LATCHED
/fleet/simulator           std_msgs/String                   fleet_sim     LATCHED
/fleet/markers             visualization_msgs/MarkerArray    fleet_viz     RELIABLE
=========================  ================================  ============  =============
"""
from __future__ import annotations

MAP_FRAME = "map"
CLOCK = "/clock"
STATUS = "/fleet/status"
EXITS = "/fleet/exits"
INITIAL_STATES = "/fleet/initial_states"
# every agent's tick share, on one topic: each agent then holds one subscription for all its
# peers instead of n - 1, so what an agent's executor waits on does not grow with the fleet
COOP = "/fleet/coop_update"
MAP = "/fleet/map"
ASSIGNMENT = "/fleet/assignment"
# who left the mission and how: the orchestrator of the host that ran a node when it sees the
# process exit, or the node itself when it leaves cleanly (codec.encode_departure)
DEPARTURES = "/fleet/departures"
# each simulator's identity (codec.encode_simulator): a mission is one simulator's, and two on
# one domain would mix their topics, so each that hears another ends its mission (fleet_sim.node)
SIMULATOR = "/fleet/simulator"
DIAGNOSTICS = "/diagnostics"        # diagnostic_msgs/DiagnosticArray, about 1 Hz (wall) per node
MARKERS = "/fleet/markers"          # RViz view of the fleet (fleet_viz.node), one array per tick

SIM_NODE = "fleet_sim"
ALLOCATOR_NODE = "exit_allocator"
RECORDER_NODE = "fleet_recorder"
VIZ_NODE = "fleet_viz"


def vehicle_ns(i: int) -> str:
    return f"/uav_{i}"


def agent_node_name(i: int) -> str:
    return f"uav_agent_{i}"


def base_frame(i: int) -> str:
    return f"uav_{i}/base_link"


def odom(i: int) -> str:
    return f"{vehicle_ns(i)}/odom"


def cmd_accel(i: int) -> str:
    return f"{vehicle_ns(i)}/cmd_accel"


def predicted_path(i: int) -> str:
    return f"{vehicle_ns(i)}/predicted_path"


def exit_costs(i: int) -> str:
    return f"{vehicle_ns(i)}/exit_costs"
