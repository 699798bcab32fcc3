"""What the fleet looks like in RViz, as plain data: which marker, where, what colour.

:func:`fleet_markers` turns one tick's view of the fleet (:class:`FleetFrame`) into
:class:`MarkerSpec` records; :class:`FrameAssembler` collects a tick's messages and says when
that view is complete.  No rclpy here: ``fleet_viz.node`` only copies these records into
``visualization_msgs/Marker`` messages, and the tests check them directly.

Every marker has a stable (namespace, id): vehicle i is id i in ``vehicles``, ``paths`` and
``danger``; exit j is id j in ``exits`` and ``labels``.  Each tick re-sends every marker with
ADD (RViz replaces a marker with the same namespace and id), and a vehicle that is not live
gets DELETE in its three namespaces, every tick, so that a viewer that missed a message or
joined late converges to the same picture.

Danger circles have radius ``d_danger / 2``: two vehicles are in danger when they are closer
than d_danger, which is exactly when circles of radius d_danger / 2 around each overlap, so
the picture says "touching circles = danger" without any arithmetic.  A circle turns red when
some other live vehicle is closer than d_danger.

The exit palette is the one the mission figure and the animation use
(:mod:`fleet_core.palette`).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fleet_core.capacity import occupancy
from fleet_core.dynamics import yaw_quaternion
from fleet_core.metrics import distance_matrix
from fleet_core.palette import EXIT_PALETTE, NEUTRAL, exit_colour  # noqa: F401  (the viewer's palette)

DANGER = (1.0, 0.0, 0.0)

NS_VEHICLES, NS_PATHS, NS_DANGER, NS_EXITS, NS_LABELS = "vehicles", "paths", "danger", "exits", "labels"
ADD, DELETE = "add", "delete"
ARROW, LINE_STRIP, CYLINDER, TEXT = "arrow", "line_strip", "cylinder", "text"

# sizes in metres; heights (z) only separate the layers so that nothing hides anything
ARROW_LENGTH_M, ARROW_WIDTH_M = 2.5, 0.8
PATH_WIDTH_M = 0.25
DISC_HEIGHT_M = 0.05
EXIT_HEIGHT_M = 0.5
EXIT_MIN_RADIUS_M = 0.25       # an exit with a 0 m reference ball must still show
LABEL_HEIGHT_M, LABEL_Z_M = 1.5, 2.5
Z_DANGER, Z_PATH, Z_VEHICLE = 0.0, 0.1, 0.3
DANGER_ALPHA, SAFE_ALPHA = 0.45, 0.15


@dataclass(frozen=True)
class MarkerSpec:
    """One marker: ``kind`` is ARROW, LINE_STRIP, CYLINDER or TEXT; ``scale`` as in
    visualization_msgs/Marker (arrow: length, width, height; cylinder: diameters and height;
    line strip: width in x; text: letter height in z); ``points`` (k, 3) for a line strip."""

    ns: str
    id: int
    action: str = ADD
    kind: str = ""
    position: tuple = (0.0, 0.0, 0.0)
    orientation: tuple = (0.0, 0.0, 0.0, 1.0)
    scale: tuple = (1.0, 1.0, 1.0)
    rgba: tuple = (1.0, 1.0, 1.0, 1.0)
    points: np.ndarray | None = None
    text: str = ""


@dataclass
class FleetFrame:
    """The fleet at one tick, as the visualisation needs it.

    ``states`` maps each live vehicle to (x, y, v, psi, omega); ``paths`` maps a live vehicle
    to its predicted positions (k, 2) from this tick on (absent: no plan known); ``exit_of``
    is every vehicle's exit (-1: none); ``exits`` (m, 2) and ``capacities`` (m,).
    """

    tick: int
    n_vehicles: int
    live: list[int]
    states: dict[int, np.ndarray]
    exit_of: np.ndarray
    exits: np.ndarray
    capacities: np.ndarray
    paths: dict[int, np.ndarray] = field(default_factory=dict)


def in_danger(positions: np.ndarray, d_danger: float) -> np.ndarray:
    """For each of ``positions`` (k, 2): whether some other one is closer than ``d_danger``
    (strictly, as the mission's danger metric counts it)."""
    d = distance_matrix(np.asarray(positions, dtype=float).reshape(-1, 2))
    np.fill_diagonal(d, np.inf)
    return np.any(d < d_danger, axis=1)


def occupancy_of(frame: FleetFrame) -> np.ndarray:
    """Live vehicles assigned to each exit (a lost vehicle shelters nowhere)."""
    m = len(frame.exits)
    ex = np.asarray([frame.exit_of[i] for i in frame.live], dtype=np.int64)
    return occupancy(ex[ex < m], m)


def fleet_markers(frame: FleetFrame, d_danger: float, exit_ball_radius: float) -> list[MarkerSpec]:
    """Every marker of ``frame``: per vehicle an arrow, a predicted path and a danger circle
    (DELETE for each of them if the vehicle is not live, or for the path if none is known),
    per exit a cylinder the size of its reference ball and a label."""
    out: list[MarkerSpec] = []
    live = [i for i in frame.live if i in frame.states]
    pos = np.array([frame.states[i][:2] for i in live]).reshape(-1, 2)
    danger = dict(zip(live, in_danger(pos, d_danger)))
    for i in range(frame.n_vehicles):
        if i not in danger:
            out += [MarkerSpec(ns, i, DELETE) for ns in (NS_VEHICLES, NS_PATHS, NS_DANGER)]
            continue
        x, y, _, psi, _ = (float(v) for v in frame.states[i])
        rgb = exit_colour(frame.exit_of[i])
        # the arrow's pivot is its tail: it starts at the vehicle and points where it flies
        out.append(MarkerSpec(NS_VEHICLES, i, ADD, ARROW, (x, y, Z_VEHICLE), yaw_quaternion(psi),
                              (ARROW_LENGTH_M, ARROW_WIDTH_M, ARROW_WIDTH_M), (*rgb, 1.0)))
        path = frame.paths.get(i)
        if path is not None and len(path) >= 2:
            pts = np.column_stack([np.asarray(path, dtype=float), np.full(len(path), Z_PATH)])
            out.append(MarkerSpec(NS_PATHS, i, ADD, LINE_STRIP, scale=(PATH_WIDTH_M, 0.0, 0.0),
                                  rgba=(*rgb, 1.0), points=pts))
        else:
            out.append(MarkerSpec(NS_PATHS, i, DELETE))
        red = bool(danger[i])
        out.append(MarkerSpec(NS_DANGER, i, ADD, CYLINDER, (x, y, Z_DANGER),
                              scale=(d_danger, d_danger, DISC_HEIGHT_M),      # diameter d_danger
                              rgba=(*DANGER, DANGER_ALPHA) if red else (*NEUTRAL, SAFE_ALPHA)))
    occ = occupancy_of(frame)
    r = max(float(exit_ball_radius), EXIT_MIN_RADIUS_M)
    for j, ((x, y), cap) in enumerate(zip(frame.exits, frame.capacities)):
        rgb = exit_colour(j) if occ[j] > 0 else NEUTRAL
        out.append(MarkerSpec(NS_EXITS, j, ADD, CYLINDER, (float(x), float(y), 0.5 * EXIT_HEIGHT_M),
                              scale=(2.0 * r, 2.0 * r, EXIT_HEIGHT_M), rgba=(*rgb, 0.8)))
        out.append(MarkerSpec(NS_LABELS, j, ADD, TEXT, (float(x), float(y), LABEL_Z_M),
                              scale=(0.0, 0.0, LABEL_HEIGHT_M), rgba=(1.0, 1.0, 1.0, 1.0),
                              text=f"exit {j} ({int(occ[j])}/{int(cap)})"))
    return out


class FrameAssembler:
    """Collects one tick's messages and says when its markers can go out.

    Tick k is *complete* once its status (which vehicles are live), the odometry of tick k of
    every live vehicle, and the exits are in.  It is *fresh* when, besides, the assignment of
    the tick's allocation round (``round_of(k)``) and every live vehicle's plan of tick k - 1
    (the one it flies from k - 1 to k) are in.  A fresh tick goes out at once; a complete one
    that is not fresh after ``wait_s`` of wall time (a dead agent, a silent allocator) goes
    out with the latest of each it has.  Ticks go out in order; a complete tick releases the
    older complete ones at once, and older incomplete ones (a viewer that joined late) are
    dropped.

    Why the plan of k - 1: the plan of tick k comes only after the agents have solved tick k,
    and there is none at the final tick; the plan of k - 1, cut to the ticks from k on, is
    always there, holds ``hp_steps`` positions and begins where the vehicle now is.  Why wait
    for the round's assignment: it is decided only after the round's odometry went out, and
    the simulator records tick k with it (the ``exit`` column of trajectories.csv), so the
    colours agree with the recorded mission.
    """

    def __init__(self, n_vehicles: int, hp_steps: int, round_of: Callable[[int], int], wait_s: float):
        self.n, self.hp, self.round_of, self.wait_s = n_vehicles, hp_steps, round_of, wait_s
        self.exits: np.ndarray | None = None
        self.capacities: np.ndarray | None = None
        self.assignments: dict[int, np.ndarray] = {}     # round -> exit of every vehicle
        self.odom: dict[int, dict[int, np.ndarray]] = {}  # tick -> vehicle -> state
        self.status: dict[int, list[int]] = {}           # tick -> live ids
        self.plans: dict[int, dict[int, np.ndarray]] = {}  # vehicle -> tick -> xy (hp + 1, 2)
        self.last = -1                                  # last tick that went out
        self.end_tick: int | None = None
        self._complete_since: dict[int, float] = {}
        self._end_since: float | None = None

    # -- inputs ---------------------------------------------------------------------------
    def set_exits(self, exits: np.ndarray, capacities: np.ndarray) -> None:
        self.exits, self.capacities = np.asarray(exits, float), np.asarray(capacities, np.int64)

    def add_assignment(self, rnd: int, exit_of: np.ndarray) -> None:
        # a later message of the same round replaces it (the allocator frees a lost vehicle's exit)
        self.assignments[rnd] = np.asarray(exit_of, dtype=np.int64)

    def add_odom(self, vehicle: int, tick: int, state: np.ndarray) -> None:
        if tick > self.last:
            self.odom.setdefault(tick, {})[vehicle] = np.asarray(state, dtype=float)

    def add_plan(self, vehicle: int, tick: int, xy: np.ndarray) -> None:
        if tick >= self.last:
            self.plans.setdefault(vehicle, {})[tick] = np.asarray(xy, dtype=float)

    def add_status(self, tick: int, running: bool, live: list[int], now: float) -> None:
        if not running and self.end_tick is None:
            self.end_tick, self._end_since = tick, now
        if tick > self.last:
            self.status[tick] = sorted(live)

    @property
    def max_status_tick(self) -> int:
        return max(self.status, default=self.last)

    # -- decisions ------------------------------------------------------------------------
    def _complete(self, k: int) -> bool:
        return self.exits is not None and k in self.status and \
            all(i in self.odom.get(k, {}) for i in self.status[k])

    def _fresh(self, k: int) -> bool:
        if self.round_of(k) not in self.assignments:
            return False
        return k == 0 or all(k - 1 in self.plans.get(i, {}) for i in self.status[k])

    def _assignment(self, k: int) -> np.ndarray:
        rnd = self.round_of(k)
        if rnd in self.assignments:
            return self.assignments[rnd]
        older = [r for r in self.assignments if r <= k]
        return self.assignments[max(older)] if older else np.full(self.n, -1, dtype=np.int64)

    def _path(self, vehicle: int, k: int) -> np.ndarray | None:
        """The vehicle's newest plan made before tick k, from tick k on (None if none covers k)."""
        made = [t for t in self.plans.get(vehicle, {}) if t < k]
        if not made:
            return None
        s = max(made)
        xy = self.plans[vehicle][s][k - s:]
        return xy if len(xy) >= 2 else None

    def _frame(self, k: int) -> FleetFrame:
        live = self.status[k]
        return FleetFrame(tick=k, n_vehicles=self.n, live=live,
                          states={i: self.odom[k][i] for i in live}, exit_of=self._assignment(k),
                          exits=self.exits, capacities=self.capacities,
                          paths={i: p for i in live if (p := self._path(i, k)) is not None})

    def due(self, now: float) -> list[FleetFrame]:
        """The frames to publish now, oldest first (each tick at most once)."""
        ready = sorted(k for k in self.status if k > self.last and self._complete(k))
        out = []
        for n, k in enumerate(ready):
            since = self._complete_since.setdefault(k, now)
            newer = n + 1 < len(ready)
            if not (newer or self._fresh(k) or now - since >= self.wait_s):
                break
            out.append(self._frame(k))
            self.last = k
        if out:
            self._prune()
        return out

    def over(self, now: float) -> bool:
        """Whether the mission has ended and its last tick went out (or never will)."""
        if self.end_tick is None:
            return False
        return self.last >= self.end_tick or now - self._end_since >= self.wait_s

    def _prune(self) -> None:
        k = self.last
        for store in (self.odom, self.status, self._complete_since):
            for t in [t for t in store if t <= k]:
                del store[t]
        for plans in self.plans.values():
            newest = max(plans)
            for t in [t for t in plans if t < k and t != newest]:
                del plans[t]
        for r in [r for r in self.assignments if r < self.round_of(k)]:
            del self.assignments[r]
