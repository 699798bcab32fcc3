"""The one definition of every mission parameter: name, default, unit, range, meaning.

Defaults are the paper's Table 2 where it gives a value.  Every node declares its ROS
parameters from this table (``ParameterDescriptor`` with the unit and range), and the
orchestrator validates overrides against it before any node starts, so a value is
checked once and spelled once.

Units are SI; angles in radians; the field lies in the ENU ``map`` frame from 0 to
``field_size_m`` on both axes (REP-103).

Choices made where the paper is silent (see READING_NOTES):

* ``dt_s`` = 1 s and the horizons counted in steps (item 7).
* ``exit_ball_radius_m`` = 1.0 m (item 8).  A vehicle cannot hover (v_min = 0.3 m/s); its
  tightest loiter circle has radius v_min / omega_max = 0.6 m, so a 1.0 m ball leaves room
  for a vehicle circling at low speed to stay inside it, while 1.0 m is well under the
  1.5 m end-of-mission tolerance we hold ourselves to.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

from .homing import time_bounds


@dataclass(frozen=True)
class ParamSpec:
    """Metadata of one parameter: its unit, its allowed closed range and a sentence."""

    name: str
    default: Any
    unit: str
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] | None = None

    @property
    def kind(self) -> type:
        return type(self.default)

    def parse(self, text: str) -> Any:
        """Parse a command-line string into this parameter's type, or raise ValueError."""
        if self.kind is bool:
            low = text.strip().lower()
            if low in ("true", "1", "yes"):
                return True
            if low in ("false", "0", "no"):
                return False
            raise ValueError(f"{self.name}={text!r}: expected true or false")
        if self.kind is int:
            try:
                return int(text)
            except ValueError:
                raise ValueError(f"{self.name}={text!r}: expected an integer") from None
        if self.kind is float:
            try:
                return float(text)
            except ValueError:
                raise ValueError(f"{self.name}={text!r}: expected a number ({self.unit})") from None
        return text

    def check(self, value: Any) -> Any:
        """Return ``value`` coerced to this type if it is allowed, else raise ValueError."""
        if self.kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if self.kind is not type(value):
            raise ValueError(f"{self.name}={value!r}: expected {self.kind.__name__}")
        if self.kind in (int, float):
            if not math.isfinite(value):
                raise ValueError(f"{self.name}={value!r}: must be finite")
            if self.min is not None and value < self.min or self.max is not None and value > self.max:
                raise ValueError(f"{self.name}={value!r}: allowed range is "
                                 f"[{self.min}, {self.max}] {self.unit}".rstrip())
        if self.choices is not None and value not in self.choices:
            raise ValueError(f"{self.name}={value!r}: allowed values are {', '.join(self.choices)}")
        return value


def _p(default, unit, description, lo=None, hi=None, choices=None):
    return field(default=default, metadata={"spec": (unit, description, lo, hi, choices)})


@dataclass(frozen=True)
class MissionParams:
    """All parameters of a mission.  Field defaults are the single source of truth."""

    # --- mission / scenario -------------------------------------------------------------
    n_vehicles: int = _p(4, "", "number of UAVs n_v", 1, 256)
    n_exits: int = _p(0, "", "number of exits n_t (0: one per vehicle)", 0, 256)
    exit_capacity: int = _p(1, "", "vehicles each exit can shelter (n_max)", 1, 256)
    exit_capacities: str = _p("", "", "per-exit capacities, comma-separated (overrides exit_capacity; "
                              "'' uses exit_capacity for every exit)")
    field_size_m: float = _p(78.0, "m", "side of the square field, from 0 to this on x and y", 10.0, 2000.0)
    duration_s: float = _p(300.0, "s", "mission time T_end", 1.0, 36000.0)
    seed: int = _p(1, "", "scenario seed (starts, headings, exits)", 0, 2**31 - 1)
    scenario: str = _p("random", "", "random: the paper's protocol; crossing: Fig. 4, vehicles on a "
                       "circle swap to the opposite side (exits fixed)", choices=("random", "crossing"))
    allocation: str = _p("hungarian", "", "hungarian: optimal assignment of eq. 10 rows; fixed: "
                         "vehicle i to exit i mod n_t (the paper's §7.1-7.2 illustrations)",
                         choices=("hungarian", "fixed"))
    config: str = _p("C", "", "A: no exploration, B: constant weights, C: dynamic weights (Alg. 1), "
                     "D: C with dynamic reallocation; E: ours, D with the e_* changes (cruise, reciprocal avoidance, "
                     "turn-aware homing, comfortable reallocation); "
                     "L: the lawnmower peer (uav_agent.lawnmower); G: E tracking a time-budgeted coverage plan "
                     "(fleet_core.coverage)", choices=("A", "B", "C", "D", "E", "L", "G"))
    dt_s: float = _p(1.0, "s", "sampling time of the MPC and of the lockstep simulator", 0.05, 10.0)
    # --- vehicle model, eq. 3 --------------------------------------------------------------
    v_min: float = _p(0.3, "m/s", "minimum speed", 0.0, 100.0)
    v_opt: float = _p(0.7, "m/s", "preferred speed", 0.0, 100.0)
    v_max: float = _p(1.0, "m/s", "maximum speed", 0.0, 100.0)
    omega_max: float = _p(0.5, "rad/s", "maximum turn rate", 0.0, 10.0)
    dv_max: float = _p(0.1, "m/s^2", "maximum longitudinal acceleration |u_v|", 0.0, 100.0)
    domega_max: float = _p(0.1, "rad/s^2", "maximum rotational acceleration |u_omega|", 0.0, 100.0)
    # --- collision avoidance, eq. 5 --------------------------------------------------------
    d_danger: float = _p(4.0, "m", "distance under which two vehicles are in danger", 0.0, 1000.0)
    d_safe: float = _p(8.0, "m", "distance beyond which vehicles ignore each other", 0.0, 1000.0)
    w_coll: float = _p(5.0, "", "weight w_coll of the collision cost", 0.0, 1e6)
    # --- exploration, eq. 6-7 --------------------------------------------------------------
    r_max: float = _p(5.0, "m", "sensor footprint radius r_max", 0.01, 1000.0)
    d_grid: float = _p(2.5, "m", "exploration grid spacing d_grid", 0.01, 1000.0)
    w_expl: float = _p(2.0, "", "weight w_expl of the exploration cost", 0.0, 1e6)
    # --- exit rejoining, eq. 8-9 -----------------------------------------------------------
    w_mv: float = _p(0.3, "", "weight w_mv of the speed term", 0.0, 1e6)
    w_momega: float = _p(0.2, "", "weight w_momega of the turn-rate term", 0.0, 1e6)
    w_mt: float = _p(2.0, "", "weight w_mt of the reference-trajectory term", 0.0, 1e6)
    w_mf: float = _p(1.0, "", "weight w_mf of the terminal reference-ball term", 0.0, 1e6)
    exit_ball_radius_m: float = _p(1.0, "m", "radius of the reference ball B around an exit", 0.0, 100.0)
    # --- readings of the paper where it is silent (PRESETS["paper"] picks the literal ones) -
    ref_speed: str = _p("timed", "", "speed of eq. 9's reference trajectory: timed (ours: reaches the exit "
                        "at T_end) or v_opt (the paper's)", choices=("timed", "v_opt"))
    k_mf_norm: str = _p("horizon", "", "normalisation of Phi_mf: horizon (ours: 1 / (v_max Hp dt)) or "
                        "diagonal (1 / the field's diagonal, the literal worst case)",
                        choices=("horizon", "diagonal"))
    k_coll_norm: str = _p("neighbour", "", "normalisation of eq. 5: neighbour (ours: 1 / Hp) or fleet "
                          "(1 / (Hp (n_vehicles - 1)), the literal worst case)", choices=("neighbour", "fleet"))
    scenario_draw: str = _p("separated", "", "the random scenario: separated (ours: starts d_safe apart, "
                            "exits apart, r_max from the border) or uniform (starts only d_danger apart, "
                            "exits anywhere)", choices=("separated", "uniform"))
    # --- allocation, eq. 10-11 -------------------------------------------------------------
    w_d: float = _p(2.0, "", "weight w_d of the distance term of eq. 10", 0.0, 1e6)
    w_u: float = _p(0.5, "", "weight w_u of the input term of eq. 10", 0.0, 1e6)
    allocation_method: str = _p("exact", "", "exact: optimal capacitated assignment (repeated columns); "
                                "wishlist: the paper's §5.2 heuristic", choices=("exact", "wishlist"))
    realloc_period_s: float = _p(10.0, "s", "period of the reallocation rounds (configuration D)", 0.0, 36000.0)
    realloc_hysteresis: float = _p(0.05, "", "a new assignment must lower the total cost of R' by this "
                                   "fraction of the current one's to replace it", 0.0, 10.0)
    slot_spacing_m: float = _p(6.2, "m", "spacing of the loiter points of vehicles sharing an exit "
                               "(fleet_core.slots)", 0.0, 1000.0)
    slot_ball_m: float = _p(0.5, "m", "reference ball radius around a loiter point of a shared exit",
                            0.0, 100.0)
    slot_pull: float = _p(5.0, "", "factor on Phi_mf for a vehicle sharing an exit (holds its loiter "
                          "point against its partners' collision penalty)", 1.0, 100.0)
    slot_settle_s: float = _p(20.0, "s", "vehicles sharing an exit plan to reach their ring this long "
                              "before the end", 0.0, 3600.0)
    # --- configuration E, ours: D plus this (uav_agent.costs.speed_reference) -------------
    e_cruise_speed: float = _p(1.0, "m/s", "E: reference speed of phi_mv while exploring (blended "
                               "back to v_opt as C_expl falls)", 0.0, 100.0)
    e_comfortable_only: bool = _p(True, "", "E: reallocation moves a vehicle only to exits it can reach "
                                  "within T_safe (exit_allocator.assignment.reallocate)")
    e_timed_homing: bool = _p(True, "", "E: homing blends phi_mv's reference speed back to the speed that "
                              "reaches the exit at the end, not v_opt (uav_agent.costs.speed_reference)")
    e_turn_aware: bool = _p(True, "", "E: Algorithm 1 counts the time to turn towards the exit "
                            "(uav_agent.weighting.homing_distance)")
    e_reciprocity: float = _p(0.5, "", "E: share of this vehicle's deviation from its published plan that "
                              "it expects each neighbour to make in the opposite direction (uav_agent."
                              "costs.effective_path)", 0.0, 1.0)
    e_barrier_m: float = _p(5.0, "m", "E: predicted distance to a neighbour under which the quadratic "
                            "barrier of uav_agent.costs.barrier_penalty acts", 0.0, 1000.0)
    e_barrier_weight: float = _p(10.0, "1/m^2", "E: curvature of that barrier, per step, in units of "
                                 "eq. 5's maximum", 0.0, 1e6)
    # --- configuration G: E tracking a coverage plan (fleet_core.coverage) ----------------
    g_track_weight: float = _p(1.0, "", "G: weight of the plan-tracking term (uav_agent.costs.evaluate), "
                               "in units of its worst case over the horizon", 0.0, 1000.0)
    g_spacing_min_m: float = _p(6.0, "m", "G: smallest lane spacing tried (the fastest half turn at 1 m/s "
                                "shifts the vehicle about 5 m; the MPC widens it)", 1.0, 1000.0)
    g_spacing_max_m: float = _p(9.0, "m", "G: largest lane spacing tried", 1.0, 1000.0)
    g_reserve_s: float = _p(2.5, "s", "G: time a plan keeps in reserve for its final approach (sized to end "
                            "this long before T_end, flown to end at T_end)", 0.0, 36000.0)
    g_plan_speed_factor: float = _p(1.0, "", "G: the plan's speed as a share of e_cruise_speed (turns are "
                                    "flown slower)", 0.1, 1.0)
    # --- lawnmower peer, configuration L (uav_agent.lawnmower) ---------------------------
    lawnmower_spacing_m: float = _p(5.0, "m", "lane spacing of the lawnmower peer (about r_max: the "
                                    "swath of a straight pass)", 0.1, 1000.0)
    lawnmower_lookahead_m: float = _p(5.0, "m", "pure-pursuit look-ahead of the lawnmower peer", 0.1, 100.0)
    # --- dynamic weighting, Algorithm 1 ----------------------------------------------------
    f_safe: float = _p(1.1, "", "T_safe = f_safe T_danger + T_margin", 1.0, 100.0)
    t_margin_s: float = _p(15.0, "s", "T_margin of Algorithm 1 and eq. 11", 0.0, 36000.0)
    c_min: float = _p(0.2, "", "C_min, exit-term weight while time is plentiful", 0.0, 1.0)
    # --- MPC ------------------------------------------------------------------------------
    hc_steps: int = _p(2, "steps", "control horizon H_c (inputs are 0 after it)", 1, 4)
    hp_steps: int = _p(21, "steps", "prediction horizon H_p", 2, 200)
    mpc_refine: bool = _p(True, "", "refine the best candidate with a CasADi local solve")
    mpc_levels_v: int = _p(3, "", "candidate levels per step for u_v in the coarse search", 1, 15)
    mpc_levels_omega: int = _p(5, "", "candidate levels per step for u_omega in the coarse search", 1, 15)
    # --- lockstep / infrastructure ---------------------------------------------------------
    partition_timeout_s: float = _p(30.0, "s", "wall time a silent node is waited for when no exit of "
                                    "its process was reported: past it a vehicle is declared lost; a "
                                    "peer's update or a round's assignment is waited for half of it", 0.05, 3600.0)
    startup_timeout_s: float = _p(60.0, "s", "wall time the simulator waits for every node "
                                  "before tick 0", 1.0, 3600.0)
    peer_timeout_s: float = _p(2.0, "s", "wall time an agent waits at tick 0 for the simulator and its "
                               "peers to be matched before it publishes anyway", 0.01, 600.0)
    sim_timeout_s: float = _p(45.0, "s", "wall time without a tick after which agents and allocator "
                              "take the simulator for gone and leave (an exit of its process, when "
                              "reported, is acted on at once)", 0.5, 3600.0)
    realtime: bool = _p(False, "", "pace the simulator to the wall clock")

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, spec(f.name).check(getattr(self, f.name)))
        problems = []
        if not self.v_min < self.v_opt <= self.v_max:
            problems.append(f"need v_min < v_opt <= v_max, got {self.v_min}, {self.v_opt}, {self.v_max}")
        if not self.d_danger < self.d_safe:
            problems.append(f"need d_danger < d_safe, got {self.d_danger}, {self.d_safe}")
        if not self.g_spacing_min_m <= self.g_spacing_max_m:
            problems.append(f"need g_spacing_min_m <= g_spacing_max_m, got {self.g_spacing_min_m}, "
                            f"{self.g_spacing_max_m}")
        if self.hc_steps > self.hp_steps:
            problems.append(f"need hc_steps <= hp_steps, got {self.hc_steps}, {self.hp_steps}")
        try:
            caps = self.capacities
        except ValueError as exc:
            problems.append(str(exc))
        else:
            if sum(caps) < self.n_vehicles:
                problems.append(f"{self.exits_count} exits with capacities {','.join(map(str, caps))} "
                                f"(total {sum(caps)}) cannot shelter {self.n_vehicles} vehicles")
        if self.sim_timeout_s <= self.partition_timeout_s:
            problems.append(f"sim_timeout_s={self.sim_timeout_s} must exceed partition_timeout_s="
                            f"{self.partition_timeout_s} (a tick may legally wait that long for a silent agent)")
        if self.reallocates and self.realloc_period_s < self.dt_s:
            problems.append(f"realloc_period_s={self.realloc_period_s} must be at least dt_s={self.dt_s}")
        if problems:
            raise ValueError("; ".join(problems))

    @property
    def agent_wait_s(self) -> float:
        """How long an agent waits for a live peer's cooperation update of the tick before, or for
        a round's assignment, before it plans without (the peer's last prediction, the last
        assignment): half of ``partition_timeout_s`` (wall s).

        Why not all of it: the simulator declares lost every vehicle whose command has not come
        within partition_timeout_s of the tick going out.  A vehicle waiting for a peer whose
        command got through but whose update did not, or for an allocator that fell silent at a
        round, sends no command either; with both waits equal, those agents were declared lost
        together with the one really silent, or every one of them with the allocator (measured:
        the allocator stopped 5 s at a round with partition_timeout_s = 3 ended the mission,
        "no live vehicle left").  With half, they have answered by then."""
        return 0.5 * self.partition_timeout_s

    @property
    def exits_count(self) -> int:
        """n_t: the number of exits actually placed."""
        return self.n_exits or self.n_vehicles

    @property
    def fixed_assignment(self) -> bool:
        """The crossing scenario only means something with its exits fixed (Fig. 4)."""
        return self.allocation == "fixed" or self.scenario == "crossing"

    @property
    def capacities(self) -> list[int]:
        """n_max of each exit: ``exit_capacities`` if given, else ``exit_capacity`` for all."""
        if not self.exit_capacities.strip():
            return [self.exit_capacity] * self.exits_count
        try:
            caps = [int(c) for c in self.exit_capacities.split(",")]
        except ValueError:
            raise ValueError(f"exit_capacities={self.exit_capacities!r}: expected whole numbers "
                             f"separated by commas") from None
        if len(caps) != self.exits_count or min(caps) < 1:
            raise ValueError(f"exit_capacities={self.exit_capacities!r}: expected {self.exits_count} "
                             f"whole numbers >= 1, one per exit")
        return caps

    @property
    def total_capacity(self) -> int:
        return sum(self.capacities)

    @property
    def reallocates(self) -> bool:
        """Whether the configuration reallocates exits during the mission (D and E; not G, whose
        coverage plans end at the exits of the initial round: eq. 10's rows know nothing of them,
        and swapping exits under the plans cost 13 points of Expl on seed 1, measured)."""
        return self.config in ("D", "E")

    @property
    def reciprocity(self) -> float:
        """The neighbour's expected share of an avoidance manoeuvre (configuration E only)."""
        return self.e_reciprocity if self.config in ("E", "G") else 0.0

    @property
    def realloc_comfortable_only(self) -> bool:
        """Whether reallocation may only move vehicles to exits within T_safe (E only)."""
        return self.config in ("E", "G") and self.e_comfortable_only

    @property
    def turn_aware(self) -> bool:
        """Whether Algorithm 1's T_danger includes the turn towards the exit (E only)."""
        return self.config in ("E", "G") and self.e_turn_aware

    @property
    def timed_homing(self) -> bool:
        """Whether homing slows to phi_mt's reference speed instead of v_opt (E only)."""
        return self.config in ("E", "G") and self.e_timed_homing

    @property
    def barrier_weight(self) -> float:
        """Weight of the collision barrier below e_barrier_m (configuration E only)."""
        return self.e_barrier_weight if self.config in ("E", "G") else 0.0

    def time_bounds(self, distance):
        """Algorithm 1's (T_danger, T_safe) for ``distance`` m (:func:`fleet_core.homing.time_bounds`)."""
        return time_bounds(distance, self.v_opt, self.f_safe, self.t_margin_s)

    @property
    def weighting(self) -> str:
        """How the balancing coefficients are set (§6.2): ``none`` (A: no exploration term, the
        exit terms at full weight), ``constant`` (B: every coefficient 1) or ``algorithm1``."""
        return {"A": "none", "B": "constant"}.get(self.config, "algorithm1")

    @property
    def cruises(self) -> bool:
        """Whether exploring flies at e_cruise_speed instead of v_opt (configurations E and G)."""
        return self.config in ("E", "G")

    @property
    def tracks_plan(self) -> bool:
        """Whether the MPC tracks a coverage plan while exploring (configuration G only)."""
        return self.config == "G"

    @property
    def flies_pattern(self) -> bool:
        """Whether vehicles fly a lawnmower strip until Algorithm 1 sends them home (L only)."""
        return self.config == "L"

    @property
    def round_ticks(self) -> int:
        """Ticks between allocation rounds (0: only the initial round)."""
        if not self.reallocates or self.fixed_assignment:
            return 0
        return max(int(round(self.realloc_period_s / self.dt_s)), 1)

    def is_round(self, tick: int) -> bool:
        """Whether an allocation round happens at ``tick`` (tick 0 always; D every period).

        Every node uses this one rule: at a round tick the agents send their rows and wait
        for that round's assignment before solving, so the new exits apply from that very
        tick and the outcome does not depend on message timing.
        """
        if tick == 0:
            return True
        r = self.round_ticks
        return r > 0 and tick % r == 0 and tick < self.n_ticks

    def round_of(self, tick: int) -> int:
        """The allocation round in force at ``tick``."""
        r = self.round_ticks
        return 0 if r == 0 else (min(tick, self.n_ticks - 1) // r) * r

    @property
    def n_ticks(self) -> int:
        """Number of simulation steps; states exist at ticks 0 .. n_ticks."""
        return int(round(self.duration_s / self.dt_s))

    def replace(self, **changes: Any) -> "MissionParams":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


_SPECS: dict[str, ParamSpec] = {}
for _f in fields(MissionParams):
    _unit, _desc, _lo, _hi, _choices = _f.metadata["spec"]
    _SPECS[_f.name] = ParamSpec(_f.name, _f.default, _unit, _desc, _lo, _hi, _choices)


# Named sets of parameter values, applied before a parameter file and --set (``--preset``).
# "paper": the literal reading of every place where we chose otherwise (README, "Readings").
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {
        "ref_speed": "v_opt",          # eq. 9's p-hat at v_opt
        "k_mf_norm": "diagonal",       # k_mf over the field diagonal
        "k_coll_norm": "fleet",        # k_coll as the worst case over Hp (n_v - 1) terms
        "exit_ball_radius_m": 4.2,     # the paper's A row ends 4.2 m from the exits
        "scenario_draw": "uniform",    # starts only d_danger apart, exits anywhere
    },
}


def preset(name: str | None) -> dict[str, Any]:
    """The values of preset ``name`` (a copy; {} for None); ValueError for an unknown one."""
    if name is None:
        return {}
    if name not in PRESETS:
        raise ValueError(f"--preset {name!r}: known presets: {', '.join(PRESETS)}")
    return dict(PRESETS[name])


def spec(name: str) -> ParamSpec:
    """The spec of parameter ``name``; ValueError if it does not exist (:func:`unknown`)."""
    try:
        return _SPECS[name]
    except KeyError:
        raise ValueError(unknown(name)) from None


def unknown(name: str) -> str:
    """The one line for a parameter name that does not exist: the closest known names, not all
    of them (the 70-odd names made a line of some 900 characters)."""
    close = difflib.get_close_matches(name, _SPECS, n=3, cutoff=0.6)
    hint = (f"did you mean {' or '.join(repr(c) for c in close)}?" if close
            else f"no known name is close; run_fleet.py --list-params prints all {len(_SPECS)}")
    return f"unknown parameter {name!r} ({hint})"


def all_specs() -> Mapping[str, ParamSpec]:
    return dict(_SPECS)


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """Parse ``name=value`` strings (CLI ``--set``) into checked typed values."""
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"override {item!r}: expected name=value")
        s = spec(name.strip())
        out[s.name] = s.check(s.parse(text))
    return out


def ros_params_yaml(values: Mapping[str, Any] | None = None) -> str:
    """A ROS 2 parameter file (``/**: ros__parameters:``) of every mission parameter.

    ``values`` default to the defaults; ``config/paper_table2.yaml`` is this text, and a test
    keeps it so.
    """
    vals = {name: s.default for name, s in _SPECS.items()}
    vals.update(values or {})
    lines = ["# The paper's Table 2 and the project's defaults, as a ROS 2 parameter file.",
             "# Generated by `python scripts/run_fleet.py --dump-params` from fleet_core/params.py.",
             "# Use: python scripts/run_fleet.py --params-file config/paper_table2.yaml",
             "/**:", "  ros__parameters:"]
    for name, s in _SPECS.items():
        v = vals[name]
        if isinstance(v, bool):
            text = "true" if v else "false"
        elif isinstance(v, str):
            text = "'" + v.replace("'", "''") + "'"
        else:
            text = repr(v)
        lines.append(f"    {name}: {text}    # {s.description}" + (f" [{s.unit}]" if s.unit else ""))
    return "\n".join(lines) + "\n"
