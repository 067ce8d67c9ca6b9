"""Mission shape files: the schema, its loader, and the one place that validates user input.

A mission is a TOML file (docs/missions.md is generated from this schema). Every key is typed; an
unknown key, a wrong type, a non-finite number, a count that does not match the vehicle list, a
duplicate vehicle, an edge to an unknown vehicle or a self-loop, a non-positive range, or a graph
without a directed spanning tree is refused with :class:`MissionError`, whose message names the
file, the key path and what was expected.

Frames: every position, offset and velocity here is in the paper's z-up frame (ENU, gcs.frames).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from gcs import topology

PositiveFloat = Annotated[float, Field(gt=0)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
PositiveVec3 = Annotated[list[PositiveFloat], Field(min_length=3, max_length=3)]
VehicleId = Annotated[int, Field(ge=1, le=255)]


def _axes(**bounds: float) -> Any:
    """Three numbers, one per axis, each within ``bounds`` (pydantic's ge / gt / le)."""
    return Annotated[list[Annotated[float, Field(**bounds)]], Field(min_length=3, max_length=3)]


Sigmas3 = _axes(ge=0, le=100)  # per-axis sigmas of an estimate's error (m, m/s)
Times3 = _axes(gt=0, le=3600)  # per-axis correlation times (s)
Angles3 = _axes(ge=0, le=1)  # per-axis angle sigmas (rad)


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
    attitude_offset_rad: Vec3 = Field(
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

    mass_kg: PositiveFloat = Field(0.5, description="m, vehicle mass (kg)")
    arm_length_m: PositiveFloat = Field(0.2, description="l, rotor arm length (m)")
    gravity_mps2: PositiveFloat = Field(9.81, description="g (m/s^2)")
    inertia_kgm2: PositiveVec3 = Field(
        [4.85e-3, 4.85e-3, 8.81e-3], description="I_x, I_y, I_z (kg m^2)"
    )
    rotor_inertia_kgm2: Annotated[float, Field(ge=0)] = Field(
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

    reaching_gain: PositiveFloat = Field(1.5, description="proportional reaching gain (1/s)")
    boundary_layer_mps: PositiveFloat = Field(
        1.0, description="boundary layer width of sat() replacing sgn() (m/s)"
    )
    accel_budget_mps2: PositiveFloat = Field(
        4.0, description="deceleration the sqrt-shaped sliding surface plans with (m/s^2)"
    )
    attitude_bandwidth_radps: PositiveFloat = Field(
        25.0, description="natural frequency of the attitude error dynamics (rad/s)"
    )
    attitude_damping: PositiveFloat = Field(1.0, description="damping of the attitude loop")
    attitude_boundary_radps: PositiveFloat = Field(
        0.05, description="boundary layer of the attitude law's switching term (rad/s)"
    )
    reference_bandwidth_radps: PositiveFloat = Field(
        50.0, description="bandwidth of the desired-angle command filter (rad/s)"
    )
    position_bandwidth_radps: PositiveFloat = Field(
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
    disturbance_max_mps2: PositiveFloat = Field(
        4.0, description="bound on the disturbance estimate, per axis (m/s^2)"
    )


class Readings(_Strict):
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

    law: Literal["paper", "literal", "improved"] = Field(
        "improved",
        description="which reading of the law (docs/laws.md); improved flies real PX4 best, "
        "paper is the paper's as its proof reads it",
    )
    desired_yaw_rad: float = Field(0.7854, description="constant desired yaw psi_d (rad, ENU)")
    k1: PositiveVec3 = Field([2.0, 2.0, 2.0], description="k_x1, k_y1, k_z1 (Eq. 9)")
    k2: PositiveVec3 = Field([2.0, 2.0, 2.0], description="k_x2, k_y2, k_z2 (Eqs. 13, 18, 19)")
    attitude_k1: PositiveVec3 = Field(
        [2.0, 2.0, 2.0], description="k_phi1, k_theta1, k_psi1 (Eq. 27)"
    )
    attitude_k2: PositiveVec3 = Field(
        [0.001, 0.001, 0.001], description="k_phi2, k_theta2, k_psi2 (Eqs. 30, 35, 36)"
    )
    readings: Readings = Field(default_factory=Readings)
    improved: ImprovedGains = Field(default_factory=ImprovedGains)


class Limits(_Strict):
    """Safety limits: the improved law enforces tilt and thrust; the GCS enforces all of them."""

    max_tilt_deg: Annotated[float, Field(gt=0, lt=90)] = Field(
        35.0, description="largest tilt from level the law commands (deg)"
    )
    min_thrust_to_weight: Annotated[float, Field(ge=0)] = Field(
        0.1, description="lowest commanded thrust as a multiple of the weight m g (-)"
    )
    max_thrust_to_weight: PositiveFloat = Field(
        2.0, description="highest commanded thrust as a multiple of the weight m g (-)"
    )
    geofence_min_m: Vec3 = Field(
        [-200.0, -200.0, -1.0], description="lower corner of the geofence box, ENU (m)"
    )
    geofence_max_m: Vec3 = Field(
        [200.0, 200.0, 100.0], description="upper corner of the geofence box, ENU (m)"
    )
    min_separation_m: Annotated[float, Field(ge=0)] = Field(
        0.5, description="alarm below this distance between two vehicles (m)"
    )
    hold_on_separation: bool = Field(
        False, description="also hold position (velocity 0) while the separation is violated"
    )

    @model_validator(mode="after")
    def _ranges(self) -> Limits:
        if self.min_thrust_to_weight >= self.max_thrust_to_weight:
            raise _KeyError(
                "limits.max_thrust_to_weight",
                f"expected a value above limits.min_thrust_to_weight "
                f"({self.min_thrust_to_weight}), got {self.max_thrust_to_weight}",
            )
        for k in range(3):
            if self.geofence_min_m[k] >= self.geofence_max_m[k]:
                raise _KeyError(
                    f"limits.geofence_min_m[{k}]",
                    f"expected a value below limits.geofence_max_m[{k}] "
                    f"({self.geofence_max_m[k]}), got {self.geofence_min_m[k]}",
                )
        return self


class Graph(_Strict):
    """The directed communication graph (Section 2.1)."""

    range_m: PositiveFloat = Field(description="R: an edge carries information while in range (m)")
    adjacency: Literal["constant", "weighted"] = Field(
        "constant", description="a_ij = 1, or Eq. 37: exp(-eta ||p_i - p_j|| / R)"
    )
    eta: PositiveFloat = Field(5.0, description="eta of Eq. 37")
    edges: list[Annotated[list[VehicleId], Field(min_length=2, max_length=2)]] = Field(
        description="directed edges [from, to]: information flows from -> to (a_to,from > 0)"
    )


class Formation(_Strict):
    """The shape: vehicle ids and each one's desired offset from the target (Table 2)."""

    vehicles: Annotated[list[VehicleId], Field(min_length=1)] = Field(
        description="vehicle ids in slot order"
    )
    offsets_m: list[Vec3] = Field(description="desired position minus target, per vehicle (m)")


class Initial(_Strict):
    """Initial positions and Euler angles (Tables 3-5)."""

    positions_m: list[Vec3] = Field(description="per vehicle, ENU (m)")
    attitudes_rad: list[Vec3] = Field(description="per vehicle phi, theta, psi (rad)")


class HelixTarget(_Strict):
    """x = cx + r sin(w t + phase), y = cy + r cos(w t + phase), z = z0 + climb t."""

    type: Literal["helix"] = Field(description="selects this trajectory")
    center_m: Annotated[list[float], Field(min_length=2, max_length=2)] = Field(
        [0.0, 0.0], description="cx, cy: centre of the circle seen from above (m)"
    )
    radius_m: Annotated[float, Field(ge=0)] = Field(20.0, description="r (m)")
    angular_rate_radps: float = Field(0.1, description="w (rad/s)")
    phase_rad: float = Field(0.0, description="phase at t = 0 (rad)")
    z0_m: float = Field(4.0, description="height at t = 0 (m)")
    climb_mps: float = Field(0.2, description="climb rate (m/s)")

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
    start_m: Vec3 = Field(description="position at t = 0, ENU (m)")
    velocity_mps: Vec3 = Field(description="constant velocity, ENU (m/s)")

    def pack(self) -> np.ndarray:
        return np.array([*self.start_m, *self.velocity_mps])


class HoverTarget(_Strict):
    """p = position."""

    type: Literal["hover"] = Field(description="selects this trajectory")
    position_m: Vec3 = Field(description="the fixed point, ENU (m)")

    def pack(self) -> np.ndarray:
        return np.array([*self.position_m, 0.0, 0.0, 0.0])


Target = Annotated[HelixTarget | LineTarget | HoverTarget, Field(discriminator="type")]


class Run(_Strict):
    """Duration and integration step of a run."""

    duration_s: PositiveFloat = Field(25.0, description="formation phase length (s)")
    step_s: PositiveFloat = Field(0.001, description="RK4 step of the offline study (s)")


class GroundStation(_Strict):
    """How the ground station maps and commands the vehicles."""

    sysids: list[Annotated[int, Field(ge=1, le=254)]] | None = Field(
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

    name: str = Field(description="short name used in reports")
    description: str = Field("", description="free text")
    vehicle: VehicleModel = Field(default_factory=VehicleModel)
    control: Control = Field(default_factory=Control)
    limits: Limits = Field(default_factory=Limits)
    graph: Graph
    formation: Formation
    initial: Initial
    target: Target
    run: Run = Field(default_factory=Run)
    gcs: GroundStation = Field(default_factory=GroundStation)

    @model_validator(mode="after")
    def _consistent(self) -> Mission:
        ids = self.formation.vehicles
        n = len(ids)
        seen: set[int] = set()
        for k, vid in enumerate(ids):
            if vid in seen:
                raise _KeyError(f"formation.vehicles[{k}]", f"vehicle {vid} is listed twice")
            seen.add(vid)
        for key, rows in (
            ("formation.offsets_m", self.formation.offsets_m),
            ("initial.positions_m", self.initial.positions_m),
            ("initial.attitudes_rad", self.initial.attitudes_rad),
        ):
            if len(rows) != n:
                raise _KeyError(key, f"expected {n} entries (one per vehicle), got {len(rows)}")
        if self.gcs.sysids is None and n > 254:
            raise _KeyError(
                "gcs.sysids",
                f"{n} vehicles need explicit system ids: the default i + 1 ends at 254",
            )
        if self.gcs.sysids is not None:
            if len(self.gcs.sysids) != n:
                raise _KeyError(
                    "gcs.sysids",
                    f"expected {n} entries (one per vehicle), got {len(self.gcs.sysids)}",
                )
            if len(set(self.gcs.sysids)) != n:
                raise _KeyError("gcs.sysids", "expected distinct system ids")
        pairs: set[tuple[int, int]] = set()
        for k, (src, dst) in enumerate(self.graph.edges):
            for end, vid in (("from", src), ("to", dst)):
                if vid not in seen:
                    raise _KeyError(
                        f"graph.edges[{k}]",
                        f"{end} vehicle {vid} is not in formation.vehicles {ids}",
                    )
            if src == dst:
                raise _KeyError(f"graph.edges[{k}]", f"self-loop {src} -> {dst}")
            if (src, dst) in pairs:
                raise _KeyError(f"graph.edges[{k}]", f"edge {src} -> {dst} is listed twice")
            pairs.add((src, dst))
        links = self.links()
        if not topology.has_spanning_tree(links):
            raise _KeyError(
                "graph.edges",
                "expected a directed spanning tree (some vehicle "
                "whose information reaches every other); this graph has none",
            )
        in_range = topology.adjacency(
            self.offsets().T, links, self.graph.range_m, 0, 1.0, np.ones(n, dtype=np.bool_)
        )
        if not topology.has_spanning_tree(in_range):
            raise _KeyError(
                "graph.range_m",
                f"at the formation's own distances, the edges within "
                f"R = {self.graph.range_m} m have no directed spanning tree",
            )
        self._check_geometry()
        if self.run.step_s > self.run.duration_s:
            raise _KeyError("run.step_s", "expected a step shorter than run.duration_s")
        return self

    def _check_geometry(self) -> None:
        """Initial positions inside the geofence; no two desired or initial positions closer
        than the separation limit (the law has no collision avoidance)."""
        lo, hi = np.array(self.limits.geofence_min_m), np.array(self.limits.geofence_max_m)
        for k, pos in enumerate(self.initial_positions):
            if np.any(pos < lo) or np.any(pos > hi):
                raise _KeyError(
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
                raise _KeyError(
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
        """This mission with ``control.law`` replaced (command-line override)."""
        if law is None:
            return self
        return self.model_copy(update={"control": self.control.model_copy(update={"law": law})})

    def with_adjacency(self, adjacency: str | None) -> Mission:
        """This mission with ``graph.adjacency`` replaced."""
        if adjacency is None:
            return self
        graph = self.graph.model_copy(update={"adjacency": adjacency})
        return self.model_copy(update={"graph": graph})

    def with_duration(self, duration_s: float | None) -> Mission:
        """This mission with ``run.duration_s`` replaced."""
        if duration_s is None:
            return self
        return self.model_copy(
            update={"run": self.run.model_copy(update={"duration_s": duration_s})}
        )


class _KeyError(ValueError):
    """A cross-field error tied to a key path (turned into a MissionError line)."""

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
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _shown(value: Any) -> str:
    """A value as the user wrote it in TOML (true, not True)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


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


def parse_mission(data: dict[str, Any], source: str) -> Mission:
    """Validate a decoded TOML document; ``source`` names it in messages."""
    try:
        return Mission.model_validate(data)
    except ValidationError as exc:
        lines = []
        for error in exc.errors():
            ctx = error.get("ctx") or {}
            inner = ctx.get("error")
            if isinstance(inner, _KeyError):
                lines.append(f"{source}: {inner.key}: {inner.message}")
            elif error["type"] in ("union_tag_invalid", "union_tag_not_found"):
                lines.append(f"{source}: {_key_path(error['loc'])}.type: {_describe(error)}")
            else:
                lines.append(f"{source}: {_key_path(error['loc'])}: {_describe(error)}")
        raise MissionError("\n".join(lines)) from None


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file; raises MissionError with a message for the user."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(f"{path}: no such mission file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"{path}: cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{path}: not valid TOML: {exc}") from None
    return parse_mission(data, str(path))
