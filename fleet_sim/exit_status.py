"""The simulator process's own exit statuses (beside 0, 1 for a failure in a callback, 2 for bad
parameters and 128 + n for signal n), and what ``run_fleet.py`` says of each."""
from __future__ import annotations

START_UP_FAILED = 3       # a fleet node missing or gone during start-up, or no first assignment
NO_VEHICLE_LEFT = 5       # every vehicle lost: the mission ends at once
ANOTHER_SIMULATOR = 6     # another simulator on the ROS domain (topics.SIMULATOR)

REASONS = {
    START_UP_FAILED: "the fleet did not come up",
    NO_VEHICLE_LEFT: "no live vehicle was left",
    ANOTHER_SIMULATOR: "another mission's simulator is on the same ROS_DOMAIN_ID",
}
