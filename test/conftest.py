import itertools
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# DDS stays on this machine unless the user asked otherwise
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

_counter = itertools.count()


@pytest.fixture
def ros_domain() -> int:
    """A ROS domain of this test alone (valid ids are 0..232 for Fast DDS)."""
    return 1 + (os.getpid() * 13 + next(_counter) * 7) % 200


@pytest.fixture
def params():
    from fleet_core.params import MissionParams
    return MissionParams()
