"""Mission shape files: the schema, its loader, and the one place that validates user input.

A mission is a TOML file (docs/missions.md is generated from this schema). Every key is typed; an
unknown key, a wrong type, a non-finite number, a number outside its physical bounds, a count that
does not match the vehicle list, a duplicate vehicle, an edge to an unknown vehicle or a
self-loop, a non-positive range, or a graph without a directed spanning tree is refused with
:class:`MissionError`, whose message names the file, the key path and what was expected.

Everything a careless or hostile file could make expensive is bounded before it is used: the
file's size (MAX_FILE_BYTES), how deep its arrays and tables nest (MAX_DEPTH, checked on the text
before the TOML parser recurses into it), every array's length (MAX_VEHICLES), every number (the
bounds of its field), and the cost of the offline study's run (MAX_STEPS RK4 steps and
MAX_RECORD_BYTES of recorded samples). That last bound is the study's, not the mission's: a
mission loaded for a flight (``load_mission(path, study=False)``: ``gcs fly``, the emulator) is
not held to it, since a flight integrates nothing and streams what it records to disk. The
command-line overrides (``with_law``, ``with_adjacency``, ``with_duration``) validate the whole
mission again, for the same purpose.

Frames: every position, offset and velocity here is in the paper's z-up frame (ENU,
gcs.core.frames).
"""

from __future__ import annotations

import datetime as dt
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, TypeAlias, TypeVar, get_args

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    model_validator,
)

from gcs.core import topology

# --- What a mission may cost (see the module's docstring).
MAX_FILE_BYTES = 1 << 20  # a mission file of 254 vehicles is ~40 KiB
MAX_DEPTH = 16  # arrays and tables nested in each other; the schema's deepest is 3
MAX_VEHICLES = 254  # MAVLink system ids 1..254 (255 is the ground station's)
MAX_EDGES = MAX_VEHICLES * (MAX_VEHICLES - 1)  # every ordered pair once
MAX_STEPS = 20_000_000  # RK4 steps of the study's run, run.duration_s / run.step_s
# The study records, per step, its time and five (3, N) arrays (sim.study.lockstep.new_trace: true,
# seen and desired positions, angles, desired angles) and derives three more of the same shape
# from them (sim.study.runner.RunResult: position error as true and as seen, attitude error): 8
# bytes
# x (1 + 24 N) per step, for each run it keeps.
MAX_RECORD_BYTES = 4 << 30
MIN_STEP_S = 1e-5  # and at most run.duration_s
MAX_DURATION_S = 86400.0  # one day
MAX_POSITION_M = 1e5  # every position, offset and geofence corner, per axis
MAX_SPEED_MPS = 100.0  # every velocity, per axis
MAX_ANGLE_RAD = 10.0  # every angle and phase: more than a turn either way
MAX_NAME_CHARS = 48  # the name is part of log directories and figure file names
MAX_DESCRIPTION_CHARS = 4096


def _record_bytes(steps: int, n: int) -> int:
    """What the study's run of ``steps`` samples of ``n`` vehicles records (MAX_RECORD_BYTES)."""
    return 8 * steps * (1 + 24 * n)


VehicleId: TypeAlias = Annotated[int, Field(ge=1, le=255)]


_T = TypeVar("_T")
# A number within bounds is Annotated[float, Field(ge=..., le=...)] (pydantic's ge / gt / le / lt).
_Three: TypeAlias = Annotated[list[_T], Field(min_length=3, max_length=3)]  # one per axis
# One row per vehicle (the count is checked against formation.vehicles).
_Rows: TypeAlias = Annotated[list[_T], Field(max_length=MAX_VEHICLES)]

# per-axis sigmas of an estimate's error (m, m/s)
Sigmas3: TypeAlias = _Three[Annotated[float, Field(ge=0, le=100)]]
Times3: TypeAlias = _Three[Annotated[float, Field(gt=0, le=3600)]]  # correlation times (s)
Angles3: TypeAlias = _Three[Annotated[float, Field(ge=0, le=1)]]  # per-axis angle sigmas (rad)
Position: TypeAlias = Annotated[float, Field(ge=-MAX_POSITION_M, le=MAX_POSITION_M)]
Position3: TypeAlias = _Three[Position]  # ENU (m)
Velocity3: TypeAlias = _Three[Annotated[float, Field(ge=-MAX_SPEED_MPS, le=MAX_SPEED_MPS)]]
Angle: TypeAlias = Annotated[float, Field(ge=-MAX_ANGLE_RAD, le=MAX_ANGLE_RAD)]
EulerAngles3: TypeAlias = _Three[Angle]  # phi, theta, psi (rad)
Gain3: TypeAlias = _Three[Annotated[float, Field(gt=0, le=1000)]]  # the law's gains, per axis
Rate: TypeAlias = Annotated[float, Field(gt=0, le=1000)]  # a bandwidth or gain (rad/s, 1/s)

_NAME = re.compile(rf"[\w .+()-]{{1,{MAX_NAME_CHARS}}}")


def _check_name(name: str) -> str:
    if not _NAME.fullmatch(name):
        raise KeyFault(
            "name",
            f"expected 1 to {MAX_NAME_CHARS} letters, digits, spaces, parentheses or _ . + -, "
            f"got {_shown(name)}",
        )
    return name


# The readings of the law (docs/laws.md), the one list of them.
LawName = Literal["paper", "literal", "improved"]
LAWS: tuple[str, ...] = get_args(LawName)


class MissionError(ValueError):
    """A mission file that cannot be flown; the message is meant for the user as it is."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class Estimator(_Strict):
    """The vehicle's state estimate as the emulator reports it: truth plus a per-axis error
    that wanders (a first-order Gauss-Markov bias, sigma and correlation time) plus white noise,
    position and velocity errors independent (PX4's EKF2 velocity is not the derivative of its
    position to within 0.2 m/s). Defaults: fitted to PX4 SITL's LOCAL_POSITION_NED against SIH's
    ground truth (docs/px4-conformance.md, "Dynamics"). Axes are north, east, down; roll,
    pitch, yaw."""

    position_sigma_m: Sigmas3 = Field(
        [0.13, 0.10, 0.30], description="wandering position error, sigma per axis (m)"
    )
    position_tau_s: Times3 = Field(
        [2.0, 2.0, 14.0], description="correlation time of the position error, per axis (s)"
    )
    velocity_sigma_mps: Sigmas3 = Field(
        [0.22, 0.18, 0.17], description="wandering velocity error, sigma per axis (m/s)"
    )
    velocity_tau_s: Times3 = Field(
        [1.8, 1.8, 7.0], description="correlation time of the velocity error, per axis (s)"
    )
    white_position_m: Annotated[float, Field(ge=0, le=100)] = Field(
        0.002, description="white noise on each reported position (m)"
    )
    white_velocity_mps: Annotated[float, Field(ge=0, le=100)] = Field(
        0.02, description="white noise on each reported velocity (m/s)"
    )
    attitude_sigma_rad: Angles3 = Field(
        [0.016, 0.016, 0.08],
        description="wandering roll, pitch, yaw error, sigma (rad); the vehicle holds its "
        "estimated attitude, so its true attitude is off by as much",
    )
    attitude_bias_rad: Angles3 = Field(
        [0.014, 0.014, 0.09],
        description="constant part of the attitude error, drawn per vehicle at boot, sigma "
        "(rad): PX4 SIH's ATTITUDE sits 0.5-1.5 deg (roll, pitch) and 2-12 deg (yaw) off the "
        "truth on average over a flight",
    )
    attitude_offset_rad: _Three[Annotated[float, Field(ge=-1, le=1)]] = Field(
        [0.002, 0.012, 0.03],
        description="the attitude error every vehicle shares (rad): over the 28 vehicle-flights "
        "captured, PX4 SIH's ATTITUDE is 0.1 deg (roll), 0.7 deg (pitch), 1.7 deg (yaw) off "
        "the truth on average",
    )
    attitude_tau_s: Times3 = Field(
        [3.0, 3.0, 30.0], description="correlation time of the attitude error, per axis (s)"
    )


class VehicleModel(_Strict):
    """The quadrotor of Eq. 4 (Table 1, J_r from Section 5), and what the emulator adds to it to
    fly like PX4 SITL's SIH quadrotor (drag, damping, thrust lag and ceiling, the estimate):
    the offline study ignores those unless asked (``--conditions px4``)."""

    mass_kg: Annotated[float, Field(ge=1e-3, le=1e4)] = Field(
        0.5, description="m, vehicle mass (kg)"
    )
    arm_length_m: Annotated[float, Field(ge=0.01, le=10)] = Field(
        0.2, description="l, rotor arm length (m)"
    )
    gravity_mps2: Annotated[float, Field(ge=0.1, le=100)] = Field(9.81, description="g (m/s^2)")
    inertia_kgm2: _Three[Annotated[float, Field(ge=1e-7, le=1e4)]] = Field(
        [4.85e-3, 4.85e-3, 8.81e-3], description="I_x, I_y, I_z (kg m^2)"
    )
    rotor_inertia_kgm2: Annotated[float, Field(ge=0, le=1)] = Field(
        3.357e-5, description="J_r, rotor moment of inertia (kg m^2)"
    )
    drag_per_s: Annotated[float, Field(ge=0, le=100)] = Field(
        1.0,
        description="linear drag, deceleration per m/s of airspeed (1/s); SIH: "
        "SIH_KDV / SIH_MASS = 1 N/(m/s) / 1 kg",
    )
    angular_drag_per_s: Annotated[float, Field(ge=0, le=1000)] = Field(
        1.0, description="angular damping, deceleration per rad/s (1/s); SIH: SIH_KDW / SIH_IXX"
    )
    thrust_time_constant_s: Annotated[float, Field(ge=0, le=10)] = Field(
        0.05, description="first-order lag of the collective thrust (s); SIH_T_TAU"
    )
    hover_thrust: Annotated[float, Field(gt=0.05, lt=1)] = Field(
        0.49,
        description="normalised thrust that holds the weight (1 is the ceiling); SIH: "
        "SIH_MASS g / (4 SIH_T_MAX)",
    )
    estimator: Estimator = Field(default_factory=Estimator)


class ImprovedGains(_Strict):
    """Extra gains of the ``improved`` law (docs/laws.md); the other laws ignore them."""

    reaching_gain: Rate = Field(1.5, description="proportional reaching gain (1/s)")
    boundary_layer_mps: Annotated[float, Field(ge=1e-6, le=MAX_SPEED_MPS)] = Field(
        1.0, description="boundary layer width of sat() replacing sgn() (m/s)"
    )
    accel_budget_mps2: Annotated[float, Field(ge=1e-3, le=1000)] = Field(
        4.0, description="deceleration the sqrt-shaped sliding surface plans with (m/s^2)"
    )
    attitude_bandwidth_radps: Rate = Field(
        25.0, description="natural frequency of the attitude error dynamics (rad/s)"
    )
    attitude_damping: Annotated[float, Field(gt=0, le=100)] = Field(
        1.0, description="damping of the attitude loop"
    )
    attitude_boundary_radps: Annotated[float, Field(ge=1e-6, le=100)] = Field(
        0.05, description="boundary layer of the attitude law's switching term (rad/s)"
    )
    reference_bandwidth_radps: Rate = Field(
        50.0, description="bandwidth of the desired-angle command filter (rad/s)"
    )
    position_bandwidth_radps: Rate = Field(
        2.2,
        description="lambda: the position part (1 + k1) e + sum a_ij (e_i - e_j) is scaled by "
        "lambda / (1 + k1 + d_i), d_i the vehicle's in-degree, so a formation error closes at "
        "lambda (rad/s); with normalise_coupling = false, by lambda alone (earlier versions: 1)",
    )
    normalise_coupling: bool = Field(
        True, description="divide the position part by 1 + k1 + d_i (see position_bandwidth)"
    )
    velocity_blend_radps: Annotated[float, Field(ge=0, le=100)] = Field(
        10.0,
        description="k_b: below this frequency the law's velocity is the derivative of the "
        "reported position, above it the reported velocity (0: the reported velocity)",
    )
    disturbance_bandwidth_radps: Annotated[float, Field(ge=0, le=100)] = Field(
        4.0,
        description="L: bandwidth of the disturbance observer (drag, wind, thrust error) "
        "whose estimate the law subtracts (0: none)",
    )
    response_lag_s: Annotated[float, Field(ge=0, le=5)] = Field(
        0.3,
        description="tau: the vehicle's lag from commanded to achieved acceleration, "
        "as the disturbance observer models it, first order (PX4 SIH: a fitted pure delay of "
        "0.2 s; a first-order model needs 0.3 s to match its phase at the loop's crossover)",
    )
    disturbance_max_mps2: Annotated[float, Field(gt=0, le=1000)] = Field(
        4.0, description="bound on the disturbance estimate, per axis (m/s^2)"
    )


class ReadingChoices(_Strict):
    """How the ``paper`` law reads each equation the text gets wrong (docs/paper.md); the defaults
    are the readings the paper's proof supports, ``law = "literal"`` takes every printed one."""

    eq11: Literal["signed", "absolute"] = Field(
        "signed",
        description="e_d_ij = (z_i - z_j) - delta_ij, or |z_i - z_j| - delta_ij as printed",
    )
    eq18_19_switch: Literal["e_hat", "e_dot"] = Field(
        "e_hat", description="Eqs. 18-19 switch on sgn(e_hat) like Eq. 13, or sgn(e_dot) as printed"
    )
    eq22_23_input: Literal["position_law", "velocity_error", "virtual_velocity_error"] = Field(
        "position_law",
        description="U_ex, U_ey are the U_x, U_y of Eqs. 18-19; or the printed velocity error, "
        "x_d_dot read as the desired velocity; or x_d_dot read as the virtual velocity of Eq. 9",
    )
    eq21: Literal["atan2", "printed"] = Field(
        "atan2", description="theta_d by the thrust-vector inversion, or Eq. 21's asin / cos(psi)"
    )


class Control(_Strict):
    """The law and its gains (Section 5: all k = 2 but the attitude switching gains 0.001)."""

    law: LawName = Field(
        "improved",
        description="which reading of the law (docs/laws.md); improved flies real PX4 best, "
        "paper is the paper's as its proof reads it",
    )
    desired_yaw_rad: Angle = Field(0.7854, description="constant desired yaw psi_d (rad, ENU)")
    k1: Gain3 = Field([2.0, 2.0, 2.0], description="k_x1, k_y1, k_z1 (Eq. 9)")
    k2: Gain3 = Field([2.0, 2.0, 2.0], description="k_x2, k_y2, k_z2 (Eqs. 13, 18, 19)")
    attitude_k1: Gain3 = Field([2.0, 2.0, 2.0], description="k_phi1, k_theta1, k_psi1 (Eq. 27)")
    attitude_k2: Gain3 = Field(
        [0.001, 0.001, 0.001], description="k_phi2, k_theta2, k_psi2 (Eqs. 30, 35, 36)"
    )
    readings: ReadingChoices = Field(default_factory=ReadingChoices)
    improved: ImprovedGains = Field(default_factory=ImprovedGains)


class Limits(_Strict):
    """Safety limits: the improved law enforces tilt and thrust; the GCS enforces all of them."""

    max_tilt_deg: Annotated[float, Field(gt=0, lt=90)] = Field(
        35.0, description="largest tilt from level the law commands (deg)"
    )
    min_thrust_to_weight: Annotated[float, Field(ge=0, le=20)] = Field(
        0.1, description="lowest commanded thrust as a multiple of the weight m g (-)"
    )
    max_thrust_to_weight: Annotated[float, Field(gt=0, le=20)] = Field(
        2.0, description="highest commanded thrust as a multiple of the weight m g (-)"
    )
    geofence_min_m: Position3 = Field(
        [-200.0, -200.0, -1.0], description="lower corner of the geofence box, ENU (m)"
    )
    geofence_max_m: Position3 = Field(
        [200.0, 200.0, 100.0], description="upper corner of the geofence box, ENU (m)"
    )
    min_separation_m: Annotated[float, Field(ge=0, le=1000)] = Field(
        0.5, description="alarm below this distance between two vehicles (m)"
    )
    hold_on_separation: bool = Field(
        False, description="also hold position (velocity 0) while the separation is violated"
    )

    @model_validator(mode="after")
    def _ranges(self) -> Limits:
        if self.min_thrust_to_weight >= self.max_thrust_to_weight:
            raise KeyFault(
                "limits.max_thrust_to_weight",
                f"expected a value above limits.min_thrust_to_weight "
                f"({self.min_thrust_to_weight}), got {self.max_thrust_to_weight}",
            )
        for k in range(3):
            if self.geofence_min_m[k] >= self.geofence_max_m[k]:
                raise KeyFault(
                    f"limits.geofence_min_m[{k}]",
                    f"expected a value below limits.geofence_max_m[{k}] "
                    f"({self.geofence_max_m[k]}), got {self.geofence_min_m[k]}",
                )
        return self


class Graph(_Strict):
    """The directed communication graph (Section 2.1)."""

    range_m: Annotated[float, Field(gt=0, le=1e6)] = Field(
        description="R: an edge carries information while in range (m)"
    )
    adjacency: Literal["constant", "weighted"] = Field(
        "constant", description="a_ij = 1, or Eq. 37: exp(-eta ||p_i - p_j|| / R)"
    )
    eta: Annotated[float, Field(gt=0, le=100)] = Field(5.0, description="eta of Eq. 37")
    edges: Annotated[
        list[Annotated[list[VehicleId], Field(min_length=2, max_length=2)]],
        Field(max_length=MAX_EDGES),
    ] = Field(
        description="directed edges [from, to]: information flows from -> to (a_to,from > 0); "
        "at most N (N - 1) for N vehicles"
    )


class FormationShape(_Strict):
    """The shape: vehicle ids and each one's desired offset from the target (Table 2)."""

    vehicles: Annotated[list[VehicleId], Field(min_length=1, max_length=MAX_VEHICLES)] = Field(
        description=f"vehicle ids in slot order, at most {MAX_VEHICLES}"
    )
    offsets_m: _Rows[Position3] = Field(
        description="desired position minus target, per vehicle (m)"
    )


class Initial(_Strict):
    """Initial positions and Euler angles (Tables 3-5)."""

    positions_m: _Rows[Position3] = Field(description="per vehicle, ENU (m)")
    attitudes_rad: _Rows[EulerAngles3] = Field(description="per vehicle phi, theta, psi (rad)")


class HelixTarget(_Strict):
    """x = cx + r sin(w t + phase), y = cy + r cos(w t + phase), z = z0 + climb t."""

    type: Literal["helix"] = Field(description="selects this trajectory")
    center_m: Annotated[list[Position], Field(min_length=2, max_length=2)] = Field(
        [0.0, 0.0], description="cx, cy: centre of the circle seen from above (m)"
    )
    radius_m: Annotated[float, Field(ge=0, le=MAX_POSITION_M)] = Field(20.0, description="r (m)")
    angular_rate_radps: Annotated[float, Field(ge=-10, le=10)] = Field(0.1, description="w (rad/s)")
    phase_rad: Angle = Field(0.0, description="phase at t = 0 (rad)")
    z0_m: Position = Field(4.0, description="height at t = 0 (m)")
    climb_mps: Annotated[float, Field(ge=-MAX_SPEED_MPS, le=MAX_SPEED_MPS)] = Field(
        0.2, description="climb rate (m/s)"
    )

    def pack(self) -> np.ndarray:
        cx, cy = self.center_m
        return np.array(
            [
                cx,
                cy,
                self.radius_m,
                self.angular_rate_radps,
                self.phase_rad,
                self.z0_m,
                self.climb_mps,
            ]
        )


class LineTarget(_Strict):
    """p = start + velocity t."""

    type: Literal["line"] = Field(description="selects this trajectory")
    start_m: Position3 = Field(description="position at t = 0, ENU (m)")
    velocity_mps: Velocity3 = Field(description="constant velocity, ENU (m/s)")

    def pack(self) -> np.ndarray:
        return np.array([*self.start_m, *self.velocity_mps])


class HoverTarget(_Strict):
    """p = position."""

    type: Literal["hover"] = Field(description="selects this trajectory")
    position_m: Position3 = Field(description="the fixed point, ENU (m)")

    def pack(self) -> np.ndarray:
        return np.array([*self.position_m, 0.0, 0.0, 0.0])


Target: TypeAlias = Annotated[HelixTarget | LineTarget | HoverTarget, Field(discriminator="type")]


class Run(_Strict):
    """Duration and integration step of a run. The offline study's run must stay affordable: at
    most 20 million RK4 steps (run.duration_s / run.step_s), and at most 4 GiB of recorded
    samples, 8 (1 + 24 N) bytes per step for N vehicles (254 vehicles: some 88 000 steps, 88 s
    at the default step). A flight (``gcs fly``) is bound by duration_s's range alone."""

    duration_s: Annotated[float, Field(gt=0, le=MAX_DURATION_S)] = Field(
        25.0, description="formation phase length (s)"
    )
    step_s: Annotated[float, Field(ge=MIN_STEP_S, le=MAX_DURATION_S)] = Field(
        0.001, description="RK4 step of the offline study, shorter than duration_s (s)"
    )


class GroundStation(_Strict):
    """How the ground station maps and commands the vehicles."""

    sysids: _Rows[Annotated[int, Field(ge=1, le=254)]] | None = Field(
        None,
        description="MAVLink system id per slot (1-254; 255 is the ground station's); "
        "default slot i -> i + 1",
    )
    assign: Literal["sysid", "discovery"] = Field(
        "sysid", description="map slots to sysids as listed, or in order of discovery"
    )
    rate_hz: Annotated[float, Field(gt=0, le=500)] = Field(50.0, description="control rate (Hz)")
    command: Literal["attitude", "acceleration", "velocity"] = Field(
        "acceleration", description="setpoint type streamed to the vehicles"
    )


class Mission(_Strict):
    """A formation mission: everything one run needs."""

    name: Annotated[str, AfterValidator(_check_name)] = Field(
        description="short name used in reports, log directories and figure file names: 1 to "
        f"{MAX_NAME_CHARS} letters, digits, spaces, parentheses or _ . + -"
    )
    description: Annotated[str, Field(max_length=MAX_DESCRIPTION_CHARS)] = Field(
        "", description=f"free text, at most {MAX_DESCRIPTION_CHARS} characters"
    )
    vehicle: VehicleModel = Field(default_factory=VehicleModel)
    control: Control = Field(default_factory=Control)
    limits: Limits = Field(default_factory=Limits)
    graph: Graph
    formation: FormationShape
    initial: Initial
    target: Target
    run: Run = Field(default_factory=Run)
    gcs: GroundStation = Field(default_factory=GroundStation)

    _source: str = PrivateAttr("mission")  # what messages name: the file, once loaded
    _study: bool = PrivateAttr(True)  # held to the offline study's cost (the module's docstring)

    @model_validator(mode="after")
    def _consistent(self, info: ValidationInfo) -> Mission:
        ids = self.formation.vehicles
        n = len(ids)
        seen: set[int] = set()
        for k, vid in enumerate(ids):
            if vid in seen:
                raise KeyFault(f"formation.vehicles[{k}]", f"vehicle {vid} is listed twice")
            seen.add(vid)
        for key, rows in (
            ("formation.offsets_m", self.formation.offsets_m),
            ("initial.positions_m", self.initial.positions_m),
            ("initial.attitudes_rad", self.initial.attitudes_rad),
        ):
            if len(rows) != n:
                raise KeyFault(key, f"expected {n} entries (one per vehicle), got {len(rows)}")
        if self.gcs.sysids is not None:
            if len(self.gcs.sysids) != n:
                raise KeyFault(
                    "gcs.sysids",
                    f"expected {n} entries (one per vehicle), got {len(self.gcs.sysids)}",
                )
            if len(set(self.gcs.sysids)) != n:
                raise KeyFault("gcs.sysids", "expected distinct system ids")
        if len(self.graph.edges) > n * (n - 1):
            raise KeyFault(
                "graph.edges",
                f"expected at most {n * (n - 1)} edges (N (N - 1) for N = {n} vehicles), "
                f"got {len(self.graph.edges)}",
            )
        pairs: set[tuple[int, int]] = set()
        for k, (src, dst) in enumerate(self.graph.edges):
            for end, vid in (("from", src), ("to", dst)):
                if vid not in seen:
                    raise KeyFault(
                        f"graph.edges[{k}]",
                        f"{end} vehicle {vid} is not in formation.vehicles {ids}",
                    )
            if src == dst:
                raise KeyFault(f"graph.edges[{k}]", f"self-loop {src} -> {dst}")
            if (src, dst) in pairs:
                raise KeyFault(f"graph.edges[{k}]", f"edge {src} -> {dst} is listed twice")
            pairs.add((src, dst))
        links = self.links()
        if not topology.has_spanning_tree(links):
            raise KeyFault(
                "graph.edges",
                "expected a directed spanning tree (some vehicle "
                "whose information reaches every other); this graph has none",
            )
        in_range = topology.adjacency(
            self.offsets().T, links, self.graph.range_m, 0, 1.0, np.ones(n, dtype=np.bool_)
        )
        if not topology.has_spanning_tree(in_range):
            raise KeyFault(
                "graph.range_m",
                f"at the formation's own distances, the edges within "
                f"R = {self.graph.range_m} m have no directed spanning tree",
            )
        self._check_geometry()
        if self.run.step_s > self.run.duration_s:
            raise KeyFault("run.step_s", "expected a step shorter than run.duration_s")
        fault = self.study_cost_fault() if (info.context or {}).get("study", True) else None
        if fault is not None:
            raise fault
        return self

    def study_max_duration_s(self) -> float:
        """The longest run.duration_s the offline study affords at this run.step_s and size."""
        steps = min(MAX_STEPS, MAX_RECORD_BYTES // _record_bytes(1, self.n) - 1)
        return steps * self.run.step_s

    def study_cost_fault(self) -> KeyFault | None:
        """Why the offline study's run of this mission is not affordable, or None: at most
        MAX_STEPS RK4 steps, and MAX_RECORD_BYTES of samples (sim.study.lockstep.new_trace and
        sim.study.runner.RunResult)."""
        step, duration = self.run.step_s, self.run.duration_s
        steps = duration / step
        if steps > MAX_STEPS:
            return KeyFault(
                "run.duration_s",
                f"expected at most {MAX_STEPS:,} RK4 steps of run.step_s = {step:g} s (a run of "
                f"at most {MAX_STEPS * step:g} s), got {steps:,.0f} steps ({duration:g} s)",
            )
        record = _record_bytes(round(steps) + 1, self.n)
        if record > MAX_RECORD_BYTES:
            most = (MAX_RECORD_BYTES // _record_bytes(1, self.n) - 1) * step
            return KeyFault(
                "run.duration_s",
                f"expected a run whose study records at most {MAX_RECORD_BYTES / 2**30:g} GiB "
                f"(8 (1 + 24 N) bytes per step; {self.n} vehicles at run.step_s = {step:g} s: "
                f"at most {most:g} s), got {record / 2**30:.3g} GiB ({duration:g} s)",
            )
        return None

    def _check_geometry(self) -> None:
        """Initial positions inside the geofence; no two desired or initial positions closer
        than the separation limit (the law has no collision avoidance)."""
        lo, hi = np.array(self.limits.geofence_min_m), np.array(self.limits.geofence_max_m)
        for k, pos in enumerate(self.initial_positions):
            if np.any(pos < lo) or np.any(pos > hi):
                raise KeyFault(
                    f"initial.positions_m[{k}]",
                    f"{pos.tolist()} is outside the geofence {lo.tolist()} .. {hi.tolist()} "
                    f"(limits.geofence_min_m, limits.geofence_max_m)",
                )
        ids = self.formation.vehicles
        limit = self.limits.min_separation_m
        for key, points in (
            ("formation.offsets_m", self.offsets()),
            ("initial.positions_m", self.initial_positions),
        ):
            gaps = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
            gaps[np.diag_indices(len(ids))] = np.inf
            i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
            if gaps[i, j] < limit:
                raise KeyFault(
                    key,
                    f"vehicles {ids[i]} and {ids[j]} are {gaps[i, j]:.3g} m apart, below "
                    f"limits.min_separation_m = {limit} m",
                )

    # --- Views the core uses (arrays, ENU).
    @property
    def n(self) -> int:
        return len(self.formation.vehicles)

    @property
    def vehicle_ids(self) -> list[int]:
        return list(self.formation.vehicles)

    @property
    def duration_s(self) -> float:
        return self.run.duration_s

    @property
    def initial_positions(self) -> np.ndarray:
        return np.array(self.initial.positions_m, dtype=float)

    @property
    def initial_attitudes(self) -> np.ndarray:
        return np.array(self.initial.attitudes_rad, dtype=float)

    def offsets(self) -> np.ndarray:
        """(N, 3) desired offsets from the target."""
        return np.array(self.formation.offsets_m, dtype=float)

    def links(self) -> np.ndarray:
        """(N, N) 0/1 matrix, links[i, j] = 1 when the edge j -> i is declared."""
        index = {vid: k for k, vid in enumerate(self.formation.vehicles)}
        links = np.zeros((self.n, self.n))
        for src, dst in self.graph.edges:
            links[index[dst], index[src]] = 1.0
        return links

    def sysids(self) -> list[int]:
        """MAVLink system id per slot."""
        return list(self.gcs.sysids) if self.gcs.sysids else [k + 1 for k in range(self.n)]

    def with_law(self, law: str | None) -> Mission:
        """This mission with ``control.law`` replaced (command-line override ``--law``)."""
        return self._override("--law", "control.law", law)

    def with_adjacency(self, adjacency: str | None) -> Mission:
        """This mission with ``graph.adjacency`` replaced (``--adjacency``)."""
        return self._override("--adjacency", "graph.adjacency", adjacency)

    def with_duration(self, duration_s: float | None) -> Mission:
        """This mission with ``run.duration_s`` replaced (``--duration``)."""
        return self._override("--duration", "run.duration_s", duration_s)

    def _override(self, option: str, key: str, value: Any) -> Mission:
        """This mission with ``key`` (section.field) set to ``value`` and validated again as a
        whole; None keeps it as it is. A refusal names the file and the option: ``FILE:
        --duration: expected ...``."""
        if value is None:
            return self
        data = self.model_dump()
        section, field = key.split(".")
        data[section][field] = value
        return _validate(data, self._source, (option, key), self._study)


class KeyFault(ValueError):
    """A cross-field error tied to a key path (turned into a MissionError line); sweep files
    (sim.sweep.spec) raise it too, so their lines read like a mission's."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(message)
        self.key = key
        self.message = message


_TARGET_TAGS = ("helix", "line", "hover")


def _key_path(loc: tuple[Any, ...]) -> str:
    out = ""
    for k, part in enumerate(loc):
        if isinstance(part, int):
            out += f"[{part}]"
        elif k > 0 and loc[k - 1] == "target" and part in _TARGET_TAGS:
            continue  # the discriminated union's tag is not a key the user wrote
        else:
            out += ("." if out else "") + _key_part(str(part))
    return out or "(top level)"


_SHOWN_CHARS = 40  # a longer key or value is cut in messages, so each stays one readable line
_BARE_KEY = re.compile(rf"[A-Za-z0-9_-]{{1,{_SHOWN_CHARS}}}")


def _key_part(key: str) -> str:
    """A key as TOML writes it: bare, or quoted with every unusual character escaped (so a key
    holding a newline cannot split a message line) and cut to a readable length."""
    if _BARE_KEY.fullmatch(key):
        return key
    cut = key[:_SHOWN_CHARS]
    return json.dumps(cut) + ("..." if len(key) > len(cut) else "")


def _shown(value: Any) -> str:
    """A value as the user wrote it in TOML (true, not True), cut to a readable length."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int) and abs(value) >= 10**18:
        digits = math.floor(math.log10(abs(value))) + 1  # str() refuses over 4300 digits
        return f"an integer of {digits} digits"
    if isinstance(value, dt.date | dt.time):
        return value.isoformat()
    if isinstance(value, str) and len(value) > _SHOWN_CHARS:
        return f"{value[:_SHOWN_CHARS]!r}... ({len(value)} characters)"
    text = repr(value)
    return text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS] + "..."


def _describe(error: Any) -> str:
    kind = error["type"]
    ctx = error.get("ctx") or {}
    got = error.get("input")
    shown = "" if isinstance(got, dict | list) else f", got {_shown(got)}"
    tags = ", ".join(repr(t) for t in _TARGET_TAGS)
    if kind == "extra_forbidden":
        return "unknown key (see docs/missions.md for the keys this section takes)"
    if kind == "missing":
        return "missing required key"
    if kind == "finite_number":
        return f"expected a finite number, got {_shown(got)}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"expected a table of keys{shown}"
    if kind == "too_short":
        if ctx.get("min_length") == 1:
            return "expected at least one entry, got none"
        return f"expected at least {ctx.get('min_length')} items, got {ctx.get('actual_length')}"
    if kind == "too_long":
        return f"expected at most {ctx.get('max_length')} items, got {ctx.get('actual_length')}"
    if kind == "string_too_long":
        return f"expected at most {ctx.get('max_length')} characters, got {len(got)}"
    if kind == "union_tag_invalid":
        return f"expected one of {tags}, got {_shown(ctx.get('tag'))}"
    if kind == "union_tag_not_found":
        return f"missing required key (one of {tags})"
    msg = str(error["msg"])
    if msg.startswith("Input should be "):
        rest = msg[len("Input should be ") :]
        msg = "expected " + ("a value " if rest.startswith(("greater", "less")) else "") + rest
    else:
        msg = msg[0].lower() + msg[1:]
    return f"{msg}{shown}"


def validation_faults(exc: ValidationError) -> list[tuple[str, str]]:
    """(key path, message) per fault of a failed validation (of a mission, or of a sweep file)."""
    faults = []
    for error in exc.errors():
        ctx = error.get("ctx") or {}
        inner = ctx.get("error")
        if isinstance(inner, KeyFault):
            faults.append((inner.key, inner.message))
        elif error["type"] in ("union_tag_invalid", "union_tag_not_found"):
            faults.append((f"{_key_path(error['loc'])}.type", _describe(error)))
        else:
            faults.append((_key_path(error["loc"]), _describe(error)))
    return faults


def _too_deep(data: Any) -> str | None:
    """The key path of the first array or table nested deeper than MAX_DEPTH (the document's
    own table not counted), walked without recursion; None when there is none."""
    stack: list[tuple[Any, int, tuple[Any, ...]]] = [(data, 0, ())]
    while stack:
        value, depth, loc = stack.pop()
        if isinstance(value, dict):
            items: Any = value.items()
        elif isinstance(value, list):
            items = enumerate(value)
        else:
            continue
        if depth > MAX_DEPTH:
            return _key_path(loc)
        stack.extend((item, depth + 1, (*loc, key)) for key, item in items)
    return None


def _validate(
    data: Any, source: str, override: tuple[str, str] | None = None, study: bool = True
) -> Mission:
    """Validate a decoded document; a refusal names ``source``, and with ``override`` =
    (option, key) the command-line option that set ``key``; ``study``: held to the offline
    study's cost too."""

    def line(key: str, message: str) -> str:
        if override is None:
            return f"{source}: {key}: {message}"
        option, overridden = override
        if key == overridden:
            return f"{source}: {option}: {message}"
        return f"{source}: {option}: {key}: {message}"

    deep = _too_deep(data)
    if deep is not None:
        raise MissionError(
            line(deep, f"expected arrays and tables nested at most {MAX_DEPTH} deep, got more")
        )
    try:
        mission = Mission.model_validate(data, context={"study": study})
    except ValidationError as exc:
        raise MissionError("\n".join(line(k, m) for k, m in validation_faults(exc))) from None
    mission._source, mission._study = source, study
    return mission


def parse_mission(data: dict[str, Any], source: str, study: bool = True) -> Mission:
    """Validate a decoded TOML document; ``source`` names it in messages; ``study``: held to
    the offline study's cost (MAX_STEPS, MAX_RECORD_BYTES) too, as a mission to fly is not."""
    return _validate(data, source, study=study)


# Where the nesting scan stops: in a key, at quotes, brackets, braces, '=', ',', '#', a newline
# and the dots of a dotted key; in a value, at the same but dots (numbers have them).
_KEY_STOP = re.compile(r"'{3}|\"{3}|[\"'\[\]{},=#\n.]")
_VALUE_STOP = re.compile(r"'{3}|\"{3}|[\"'\[\]{},=#\n]")
_BASIC_STRING = re.compile(r'(?:[^"\\\n]|\\.)*')
_MULTILINE_BASIC = re.compile(r'(?:[^"\\]|\\.|"(?!""))*', re.DOTALL)


def _deep_line(text: str) -> int | None:
    """The line where the TOML ``text``'s arrays and tables (headers, dotted keys, inline
    tables and arrays) first nest deeper than MAX_DEPTH, or None: a scan of the text in one
    pass, so that a deep file never reaches the recursive parser. It only counts; a file it
    misreads is the parser's to refuse, and what it misses, :func:`_too_deep` finds after."""
    line, i, end = 1, 0, len(text)
    mode = "key"  # "key", "header" (inside [a.b] or [[a.b]]) or "value"
    header_extra = 0  # 1 in an [[array of tables]]: its entries are one level deeper
    level = 0  # depth of the keys of the current [table]
    parts = 1  # parts of the dotted key being read
    depth = 0  # depth of the value being read: a container opened here is one deeper
    stack: list[tuple[str, int]] = []  # open arrays and inline tables, with their depth
    while i < end:
        m = (_VALUE_STOP if mode == "value" else _KEY_STOP).search(text, i)
        if m is None:
            break
        tok, i = m.group(), m.end()
        if tok == "\n":
            line += 1
            if not stack:
                mode, parts = "key", 1
        elif tok == "#":
            i = _line_end(text, i)
        elif tok == '"':
            i = _match_end(_BASIC_STRING, text, i)
            i += i < end and text[i] == '"'  # past the closing quote; not past a newline
        elif tok == "'":
            close = text.find("'", i, _line_end(text, i))
            i = close + 1 if close >= 0 else _line_end(text, i)
        elif tok in ('"""', "'''"):
            if tok == '"""':
                close = _match_end(_MULTILINE_BASIC, text, i)
            else:
                close = text.find(tok, i)
                close = close if close >= 0 else end
            line += text.count("\n", i, close)
            i = close + 3
            for _ in range(2):  # the last three of up to five quotes close the string
                i += i < end and text[i] == tok[0]
        elif tok == ".":
            parts += 1
        elif tok == "=":
            if mode == "key":
                depth = (stack[-1][1] if stack else level) + parts - 1
                if depth > MAX_DEPTH:
                    return line
                mode = "value"
        elif tok == "[" and mode == "key" and not stack:
            header_extra = int(text.startswith("[", i))
            i += header_extra
            mode, parts = "header", 1
        elif tok == "]" and mode == "header":
            level = parts + header_extra
            if level > MAX_DEPTH:
                return line
            i += header_extra
            mode = "value"  # only a comment may follow, up to the newline
        elif tok in "[{" and mode == "value":
            depth += 1
            if depth > MAX_DEPTH:
                return line
            stack.append((tok, depth))
            if tok == "{":
                mode, parts = "key", 1
        elif tok in "]}":
            if stack:
                stack.pop()
            mode = "value"
            depth = stack[-1][1] if stack else depth
        elif tok == "," and stack:
            if stack[-1][0] == "{":
                mode, parts = "key", 1
            else:
                mode, depth = "value", stack[-1][1]
    return None


def _match_end(pattern: re.Pattern[str], text: str, i: int) -> int:
    """Where ``pattern``, one that matches the empty string too, stops matching from ``i``."""
    m = pattern.match(text, i)
    assert m is not None  # a pattern that matches the empty string matches everywhere
    return m.end()


def _line_end(text: str, i: int) -> int:
    """Where the line holding ``i`` ends: its newline, or the end of the text."""
    j = text.find("\n", i)
    return j if j >= 0 else len(text)


def _size(size: int) -> str:
    return f"{size / 2**20:.3g} MiB" if size >= 2**20 else f"{size} bytes"


def load_mission(path: str | Path, study: bool = True) -> Mission:
    """Read and validate a mission file; raises MissionError with a message for the user.
    ``study``: held to the offline study's cost too; False for a mission to fly."""
    path = Path(path)
    try:
        with path.open("rb") as file:
            raw = file.read(MAX_FILE_BYTES + 1)
            if len(raw) > MAX_FILE_BYTES:
                size = path.stat().st_size if path.is_file() else 0
                got = _size(size) if size > MAX_FILE_BYTES else "more"
                raise MissionError(
                    f"{path}: expected a mission file of at most {_size(MAX_FILE_BYTES)}, got {got}"
                )
        text = raw.decode("utf-8")
    except FileNotFoundError:
        raise MissionError(f"{path}: no such mission file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"{path}: cannot read: {exc}") from None
    deep = _deep_line(text)
    if deep is not None:
        raise MissionError(
            f"{path}: line {deep}: expected arrays and tables nested at most {MAX_DEPTH} deep, "
            "got more"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{path}: not valid TOML: {exc}") from None
    except ValueError:  # an integer of more digits than Python converts (sys.int_info)
        raise MissionError(f"{path}: not valid TOML: an integer too long to read") from None
    except RecursionError:  # pragma: no cover - the scan above keeps deep files out
        raise MissionError(f"{path}: not valid TOML: nested too deeply") from None
    return _validate(data, str(path), study=study)
