"""N emulated PX4 vehicles on one clock: autopilots, vectorised control and physics, faces.

Sans-I/O: :meth:`EmulatedFleet.receive` takes a decoded message for vehicle ``i`` from one of its
links, :meth:`EmulatedFleet.tick` advances everything by one control period and returns the
datagrams to send on each link, each tagged with its vehicle. The links are the API link (where
the ground station under test flies the vehicles; the faults of :mod:`sim.emulator.faults` act
on it) and, with ``FleetOptions.gcs_link``, PX4 SITL's GCS link (QGroundControl's, never
impaired). One tick is

1. each autopilot's commander / navigator step (:mod:`sim.emulator.autopilot`) on its estimate;
2. PX4's position control for all vehicles at once (:mod:`sim.emulator.control`), thrust vector to
   roll / pitch through the paper's Eqs. 20-21 (``gcs.core.law.thrust_to_attitude``), or the
   offboard attitude with thrust normalised by MPC_THR_HOVER (0.5 holds altitude);
3. ``control_dt / physics_dt`` RK4 steps of Eq. 4 with the attitude law inside
   (:mod:`sim.model.plant`);
4. the new estimates (:mod:`sim.emulator.telemetry`) and every stream message due
   (:mod:`sim.emulator.mavface`).

Vehicle i is placed at its mission position on the ground; its home (lat, lon, alt) is the
geodetic position of that point from the fleet reference (PX4's default SITL home unless given),
and it reports LOCAL_POSITION_NED from its own origin there, like separate PX4 instances.

By default the airframe is PX4 SITL's SIH quadrotor as shipped (linear drag, angular damping, a
lagging thrust with a ceiling, a hover thrust PX4 only approximates with MPC_THR_HOVER), the
attitude loop responds like PX4's (:func:`sim.model.inner.px4_loop`) and every stream reports an
EKF-like estimate (:mod:`sim.model.disturbances`), not the truth; the truth goes out as SIH's
HIL_STATE_QUATERNION (:meth:`EmulatedFleet.truth`). :meth:`FleetOptions.ideal` is the idealised
vehicle
of Eq. 4 that earlier versions flew, for teaching and debugging.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mav

from gcs.core import frames
from gcs.core.law import thrust_to_attitude
from gcs.mavlink import fastcodec, packer, px4
from sim.emulator.autopilot import (
    Autopilot,
    DemandKind,
    Kinematics,
    Text,
    trajectory_setpoints,
)
from sim.emulator.control import gains_from_params, position_control
from sim.emulator.faults import Faults
from sim.emulator.mavface import API, BATCHED, GCS, MavFace, state_rows
from sim.emulator.params import Params
from sim.emulator.telemetry import Telemetry, estimate
from sim.model.disturbances import ErrorModel, EstimateErrors, Gusts
from sim.model.dynamics import Airframe, initial_state, real_airframe
from sim.model.inner import InnerLoop, ideal_loop, px4_loop
from sim.model.plant import advance
from sim.model.reference import new_reference

TRUTH_RATE_HZ = 25.0  # SIH's HIL_STATE_QUATERNION on its display link
Datagrams = list[tuple[int, bytes]]  # (vehicle index, one packet) to send on one link


@dataclass(frozen=True)
class FleetOptions:
    """Emulator parameters (defaults documented in docs/emulator.md)."""

    reference: tuple[float, float, float] = px4.DEFAULT_HOME
    seed: int = 0
    wind_mps2: float = 0.0  # gusts: sigma of the external acceleration (m/s^2)
    physics_dt: float = 0.001
    control_dt: float = 0.01  # PX4's position control runs at ~100 Hz too
    inner: InnerLoop = field(default_factory=px4_loop)  # the vehicles' attitude loop
    airframe: Airframe = field(default_factory=real_airframe)
    errors: ErrorModel = field(default_factory=ErrorModel.px4)  # the estimate's errors
    command_delay_s: float = 0.0  # from the attitude / thrust setpoint to the rotors (s)
    # PX4 SITL's second MAVLink instance per vehicle, with these stream rates (sim serve: on)
    gcs_link: dict[str, float] | None = None
    # Each vehicle starts its streams this long after the one before (s, modulo 1 s), as PX4
    # SITL instances launched one after another do; 0: all in the same tick.
    stream_stagger_s: float = 0.01

    def idealised(self) -> FleetOptions:
        """The same options on the ideal vehicle: Eq. 4 without drag, damping or thrust lag,
        the fast attitude loop, the truth as the estimate (``sim serve --ideal``)."""
        af = self.airframe
        paper = Airframe(af.m, af.l, af.g, af.ix, af.iy, af.iz, af.jr)
        return replace(
            self,
            airframe=paper,
            inner=ideal_loop(),
            errors=ErrorModel.ideal(),
            command_delay_s=0.0,
        )


def stream_phase(i: int, stagger_s: float) -> float:
    """When vehicle ``i`` starts its streams (s after boot): ``stagger_s`` after vehicle i - 1,
    modulo a second (the period of the slowest common streams). ../shared/px4's four_vehicles
    capture: four SITL instances launched together, their 1 Hz HEARTBEATs 0.773, 0.782, 0.786
    and 0.810 s into each second, SYS_STATUS within 66 ms: one instance every 10-20 ms."""
    return (i * stagger_s) % 1.0


class EmulatedFleet:
    """All emulated vehicles; ``sysids[i]`` is vehicle i's MAVLink system id."""

    def __init__(
        self,
        positions_enu: np.ndarray,
        sysids: list[int],
        options: FleetOptions,
        unix_boot_s: float,
    ) -> None:
        n = positions_enu.shape[0]
        if len(sysids) != n or not all(1 <= s <= 255 for s in sysids):
            raise ValueError("one MAVLink system id (1..255) per vehicle is needed")
        self.n = n
        self.sysids = sysids
        self.options = options
        self.t = 0.0
        self.origins = np.array(positions_enu, dtype=float).reshape(n, 3)
        self.origins[:, 2] = 0.0  # everyone boots on the ground
        # Level and facing north (NED yaw 0), like a fresh SITL boot.
        attitudes = frames.euler_enu_ned(np.zeros((n, 3)))
        self.x = initial_state(self.origins, attitudes)
        self.ref = new_reference(self.x[6:9].copy())
        self.eta_cmd = self.x[6:9].copy()
        self.u1 = np.zeros(n)  # commanded collective thrust (N)
        delay = round(options.command_delay_s / options.control_dt)
        self._pipeline: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=delay + 1)
        self.thrust = np.zeros(n)  # the thrust the rotors give, lagging u1 (N)
        self.vel_int = np.zeros((3, n))
        self.contact = np.ones(n, dtype=bool)
        self._vel_prev = np.zeros((3, n))
        self._accel = np.zeros((3, n))
        self._rng = np.random.default_rng(options.seed)
        self._errors = EstimateErrors(options.errors, n, self._rng)
        self._gusts = Gusts(options.wind_mps2, n, self._rng)
        self._truth_due = 0.0
        self._gains_version = -1  # MPC_* gains, rebuilt when vehicle 1's parameters change
        self._gains = gains_from_params(Params(1))
        lat, lon, alt = frames.ned_to_geodetic(frames.enu_ned(self.origins), options.reference)
        gcs = options.gcs_link
        self.links = 1 if gcs is None else 2  # API, then GCS: the lists tick() returns
        self.params = [Params(s) for s in sysids]
        self.autopilots = [Autopilot(s, p) for s, p in zip(sysids, self.params, strict=True)]
        self.faces = [
            MavFace(
                s,
                i,
                ap,
                p,
                (float(lat[i]), float(lon[i]), float(alt[i])),
                unix_boot_s,
                gcs,
                stream_phase(i, options.stream_stagger_s),
            )
            for i, (s, ap, p) in enumerate(zip(sysids, self.autopilots, self.params, strict=True))
        ]
        self.faults = Faults(sysids, options.seed)
        self.tel = self._estimate(self._accel)

    def close_gcs_link(self) -> None:
        """The API link only from now on (the GCS link's ports were taken)."""
        self.links = 1
        for face in self.faces:
            face.drop_gcs_link()

    @property
    def hover_thrust(self) -> np.ndarray:
        """(N,) the normalised thrust that really holds each vehicle's weight: the airframe's,
        which PX4's MPC_THR_HOVER only approximates (the ideal vehicle: MPC_THR_HOVER)."""
        af = self.options.airframe
        if np.isfinite(af.thrust_max):
            return np.full(self.n, af.m * af.g / af.thrust_max)
        return np.array([p["MPC_THR_HOVER"] for p in self.params])

    def warm_up(self) -> None:
        """Compile the numba kernels (seconds on a cold cache) before the clock starts, so the
        first ticks are not late; the state is left untouched."""
        opts = self.options
        self._advance(self.x.copy(), self.ref.copy(), self.thrust.copy(), 0, self._gusts.current)
        # The first tick's control step as it will run (idle demands at boot change nothing a
        # tick would not), so its kernels compile on the arrays they will really get.
        self._control(self.tel)
        thrust_to_attitude(np.ones((3, self.n)), np.zeros(self.n))
        zero = np.zeros((3, self.n))
        position_control(zero, zero, zero, zero, zero, zero, zero, opts.control_dt, self._gains)

    def _advance(
        self, x: np.ndarray, ref: np.ndarray, thrust: np.ndarray, steps: int, accel_ext: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``steps`` physics steps of every vehicle (sim.model.plant.advance) from ``x``, ``ref``
        and
        the rotors' ``thrust``."""
        opts = self.options
        return advance(
            x,
            ref,
            thrust,
            self.eta_cmd,
            self.u1,
            opts.airframe,
            opts.inner,
            opts.physics_dt,
            steps,
            accel_ext,
        )

    # ------------------------------------------------------------------ input
    def receive(self, i: int, msg: Any, link: int = API) -> Datagrams:
        """A decoded message from a ground station for vehicle ``i`` on ``link``; returns the
        replies to send back on that link."""
        if link == GCS:
            return [(i, p) for p in self.faces[i].handle(self.t, msg, GCS)]
        held = self.faults.pass_through(self.t, self.sysids[i], "up", (i, msg))
        if held is None:
            return []
        return self._outgoing(i, self.faces[i].handle(self.t, msg))

    def receive_position_targets(self, vehicles: list[int], rows: np.ndarray) -> Datagrams:
        """SET_POSITION_TARGET_LOCAL_NED on the API link for ``vehicles`` (one
        :func:`gcs.mavlink.fastcodec.payloads` row each, in arrival order), as :meth:`receive`
        takes each: decoded at once (:func:`trajectory_setpoints`), each valid one taken by its
        autopilot; one PX4 refuses, or one for a vehicle under faults, goes through
        :meth:`receive` as a message. Returns the replies."""
        aps = self.autopilots
        sp = trajectory_setpoints(
            rows["coordinate_frame"],
            rows["type_mask"],
            np.stack([rows["x"], rows["y"], rows["z"]], 1).astype(float),
            np.stack([rows["vx"], rows["vy"], rows["vz"]], 1).astype(float),
            np.stack([rows["afx"], rows["afy"], rows["afz"]], 1).astype(float),
            rows["yaw"].astype(float),
            rows["yaw_rate"].astype(float),
            np.array([aps[i].heading for i in vehicles]),
        )
        yaw, yaw_rate = sp.yaw.tolist(), sp.yaw_rate.tolist()
        faulty = self.faults.faulty
        out: Datagrams = []
        for k, i in enumerate(vehicles):
            if sp.text[k] is not None or self.sysids[i] in faulty:
                out += self.receive(
                    i, fastcodec.message(mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, rows[k])
                )
            else:
                aps[i].take_trajectory(self.t, sp.pos[k], sp.vel[k], sp.acc[k], yaw[k], yaw_rate[k])
        return out

    def _collect(self, out: list[Datagrams], i: int, per_link: list[list[bytes]]) -> None:
        """Vehicle ``i``'s packets of each link into ``out``, the API link's through the
        faults."""
        out[API] += self._outgoing(i, per_link[API])
        for link in range(1, len(per_link)):
            out[link] += [(i, p) for p in per_link[link]]

    def _outgoing(self, i: int, packets: list[bytes]) -> Datagrams:
        if self.sysids[i] not in self.faults.faulty:
            return [(i, p) for p in packets]
        out = []
        for p in packets:
            kept = self.faults.pass_through(self.t, self.sysids[i], "down", (i, p))
            if kept is not None:
                out.append(kept)
        return out

    # ------------------------------------------------------------------ the clock
    def tick(self) -> list[Datagrams]:
        """Advance all vehicles by one control period; returns the datagrams to send on each
        link (``self.links`` lists: API, then GCS)."""
        opts = self.options
        out: list[Datagrams] = [[] for _ in range(self.links)]
        for item in self.faults.due(self.t):  # what the faults held, all of the API link
            i, payload = item
            if isinstance(payload, bytes):
                out[API].append(item)
            else:
                out[API] += self._outgoing(i, self.faces[i].handle(self.t, payload))
        tel = self.tel
        for i, ap in enumerate(self.autopilots):
            kin = Kinematics(tel.pos[i], tel.vel[i], float(tel.euler[i, 2]), bool(tel.ground[i]))
            texts: list[Text] = ap.update(self.t, kin)
            if texts:
                self._collect(out, i, self.faces[i].statustexts(texts))
        self._control(tel)
        steps = round(opts.control_dt / opts.physics_dt)
        self.x, self.ref, self.thrust, self.contact = self._advance(
            self.x, self.ref, self.thrust, steps, self._gusts.step(opts.control_dt)
        )
        self.t = round(self.t + opts.control_dt, 9)
        self._accel = (self.x[3:6] - self._vel_prev) / opts.control_dt
        self._vel_prev = self.x[3:6].copy()
        self._errors.step(opts.control_dt)
        self.tel = self._estimate(self._accel)
        batched: list[tuple[int, int, int]] = []
        for i, face in enumerate(self.faces):
            self._collect(out, i, face.poll(self.t, self.tel, batched))
        self._frame_batched(out, batched)
        return out

    def _frame_batched(self, out: list[Datagrams], due: list[tuple[int, int, int]]) -> None:
        """The streams the vehicles left to the fleet this tick ((message id, vehicle, link)):
        one batch of rows per message (:func:`state_rows`), framed at once, each with its
        link's sequence number; the API link's through the faults."""
        for msgid in BATCHED:
            rows = [(i, link) for m, i, link in due if m == msgid]
            if not rows:
                continue
            vehicles = [i for i, _ in rows]
            batch = state_rows(msgid, self.t, self.tel, vehicles)
            seqs = [self.faces[i].channels[link].codec.take_seq() for i, link in rows]
            sysids = [self.sysids[i] for i in vehicles]
            packets = packer.packets(batch, seqs, sysids, px4.MAV_COMP_ID_AUTOPILOT1)
            for (i, link), packet in zip(rows, packets, strict=True):
                if link == API:
                    out[API] += self._outgoing(i, [packet])
                else:
                    out[link].append((i, packet))

    def _estimate(self, accel_enu: np.ndarray, truth: bool = False) -> Telemetry:
        """What the estimators report (``truth``: the ground truth instead)."""
        force = accel_enu.copy()
        force[2] += self.options.airframe.g
        errors = None if truth else self._errors.current
        return estimate(self.x, self.origins, self.options.reference, force, self.contact, errors)

    def truth(self) -> Datagrams:
        """SIH's ground truth when due (HIL_STATE_QUATERNION at 25 Hz, per vehicle, for its
        display link); empty otherwise."""
        if self.t + 1e-9 < self._truth_due:
            return []
        self._truth_due = max(self._truth_due + 1.0 / TRUTH_RATE_HZ, self.t)
        tel = self._estimate(self._accel, truth=True)
        return [(i, face.hil_state(self.t, tel)) for i, face in enumerate(self.faces)]

    def _control(self, tel: Telemetry) -> None:
        """Demands -> commanded ENU Euler angles and thrust U1 for every vehicle."""
        af = self.options.airframe
        demands = [ap.demand() for ap in self.autopilots]
        kind = np.array([d.kind for d in demands])
        hover = self.hover_thrust
        if self._gains_version != self.params[0].version:
            self._gains = gains_from_params(self.params[0])
            self._gains_version = self.params[0].version
        gains = self._gains
        traj = kind == DemandKind.TRAJECTORY
        yaw_ned = np.array([d.yaw for d in demands])
        thr, vel_int = position_control(
            tel.pos.T,
            tel.vel.T,
            frames.enu_ned(self._accel.T).T,
            np.stack([d.pos for d in demands], axis=1),
            np.stack([d.vel for d in demands], axis=1),
            np.stack([d.acc for d in demands], axis=1),
            self.vel_int,
            self.options.control_dt,
            gains,
        )
        self.vel_int = np.where(traj, vel_int, 0.0)
        # Thrust vector (NED, normalised) -> specific force ENU -> roll / pitch at the yaw.
        force = frames.enu_ned(thr.T).T * (af.g / hover)
        euler_yaw = frames.euler_enu_ned(np.stack([np.zeros(self.n), np.zeros(self.n), yaw_ned], 1))
        psi = euler_yaw[:, 2]
        phi, theta = thrust_to_attitude(force, psi)
        eta = np.stack([phi, theta, psi])
        u1 = af.m * np.linalg.norm(force, axis=0)
        thrust_norm = np.linalg.norm(thr, axis=0)
        # Offboard attitude: quaternion FRD-in-NED -> ENU Euler, thrust / hover = weight.
        att = kind == DemandKind.ATTITUDE
        if att.any():
            q = np.stack([d.q for d in demands])
            eta_att = frames.euler_enu_ned(frames.quaternion_to_euler(q)).T
            thrust_sp = np.array([d.thrust for d in demands])
            eta = np.where(att, eta_att, eta)
            u1 = np.where(att, thrust_sp / hover * af.m * af.g, u1)
            thrust_norm = np.where(att, thrust_sp, thrust_norm)
        # PX4 holds its estimated attitude: the true one is off by the estimate's error.
        error = tel_error_enu(tel, self.x)
        eta = eta - error.T
        idle = kind == DemandKind.IDLE
        level = np.stack([np.zeros(self.n), np.zeros(self.n), self.x[8]])
        # What the rotors get lags the controller by the command delay (PX4's pipeline).
        self._pipeline.append((np.where(idle, level, eta), np.where(idle, 0.0, u1)))
        self.eta_cmd, self.u1 = self._pipeline[0]
        thrust_norm = np.where(idle, 0.0, thrust_norm)
        q_target = frames.euler_to_quaternion(frames.euler_enu_ned(self.eta_cmd.T))
        for i, face in enumerate(self.faces):
            face.target_q = q_target[i]
            face.target_thrust = float(thrust_norm[i])


def tel_error_enu(tel: Telemetry, x: np.ndarray) -> np.ndarray:
    """(N, 3) estimated minus true Euler angles, ENU / FLU, wrapped."""
    return frames.wrap_pi(frames.euler_enu_ned(tel.euler) - x[6:9].T)
