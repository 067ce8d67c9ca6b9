"""The emulator measured the way PX4 SITL's own flights were (docs/px4-conformance.md, "Dynamics").

Both sides go through the same fits (:mod:`sim.study.fit`), so a figure of the emulator sits beside
the
same figure of PX4 SIH:

* :func:`replay_response`: the acceleration-only setpoints of the ``offboard_acceleration``
  capture replayed open loop into one emulated vehicle (its default, SIH-like airframe), in the
  air, and :func:`sim.study.fit.response_fit` on its truth sampled as SIH's display link samples it
  (25 Hz), over the same windows as PX4's: gain, lag and drag of the acceleration response;
* :func:`estimator_figures`: estimate minus truth of emulated vehicles, cut into records as long
  as the PX4 flights' formation phases (short records bias a 1/e time low: the same cut on both
  sides keeps the comparison fair), pooled per axis group as :func:`px4_estimator_figures` pools
  the seven flights.

``python -m sim.study.conformance`` prints both tables.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gcs.core import frames
from gcs.mavlink import px4
from gcs.mavlink.px4 import AckResult
from sim.emulator.fleet import EmulatedFleet, FleetOptions
from sim.study import fit

TRUTH_RATE_HZ = 25.0  # SIH's HIL_STATE_QUATERNION
RECORD_S = 25.0  # about a PX4 flight's formation window (20-40 s)
HOLD_HEIGHT_M = 5.0


@dataclass(frozen=True)
class ErrorFigures:
    """Pooled estimate-minus-truth figures: RMS and 1/e time per axis group."""

    pos_rms_h: float  # m, N and E pooled
    pos_rms_v: float
    vel_rms_h: float  # m/s
    vel_rms_v: float
    pos_tau_h: float  # s
    pos_tau_v: float
    vel_tau_h: float
    vel_tau_v: float
    records: int

    def rows(self) -> list[tuple[str, float]]:
        return [
            ("position error RMS, horizontal (m)", self.pos_rms_h),
            ("position error RMS, vertical (m)", self.pos_rms_v),
            ("velocity error RMS, horizontal (m/s)", self.vel_rms_h),
            ("velocity error RMS, vertical (m/s)", self.vel_rms_v),
            ("position error 1/e time, horizontal (s)", self.pos_tau_h),
            ("position error 1/e time, vertical (s)", self.pos_tau_v),
            ("velocity error 1/e time, horizontal (s)", self.vel_tau_h),
            ("velocity error 1/e time, vertical (s)", self.vel_tau_v),
        ]


def _pool(groups: dict[str, list[np.ndarray]], records: int) -> ErrorFigures:
    def rms(rs: list[np.ndarray]) -> float:
        return float(np.sqrt(np.mean(np.concatenate(rs) ** 2)))

    def tau(rs: list[np.ndarray]) -> float:
        return fit.pooled_spectrum(rs, TRUTH_RATE_HZ)[1]

    g = groups
    return ErrorFigures(
        rms(g["pos_h"]),
        rms(g["pos_v"]),
        rms(g["vel_h"]),
        rms(g["vel_v"]),
        tau(g["pos_h"]),
        tau(g["pos_v"]),
        tau(g["vel_h"]),
        tau(g["vel_v"]),
        records,
    )


def _add(groups: dict[str, list[np.ndarray]], e: np.ndarray) -> None:
    """One record of errors (n, 6: position, velocity NED) into the axis groups."""
    groups["pos_h"] += [e[:, 0], e[:, 1]]
    groups["pos_v"] += [e[:, 2]]
    groups["vel_h"] += [e[:, 3], e[:, 4]]
    groups["vel_v"] += [e[:, 5]]


def _groups() -> dict[str, list[np.ndarray]]:
    return {"pos_h": [], "pos_v": [], "vel_h": [], "vel_v": []}


def px4_estimator_figures() -> ErrorFigures:
    """PX4 SIH's LOCAL_POSITION_NED against its truth over every captured flight's formation
    phase while airborne (:func:`sim.study.fit.fit_window`), one record per vehicle and flight."""
    groups = _groups()
    count = 0
    for name in fit.FLIGHTS:
        f = fit.load_flight(name)
        for v in f.vehicles:
            lo, hi = fit.fit_window(f, v)[0]
            grid = np.arange(lo, hi, 1.0 / TRUTH_RATE_HZ)
            e = fit.interp_rows(v.lpn_t, v.lpn, grid) - fit.interp_rows(v.truth_t, v.truth, grid)
            _add(groups, e)
            count += 1
    return _pool(groups, count)


def _fleet(n: int, seed: int, ideal: bool = False) -> EmulatedFleet:
    positions = np.zeros((n, 3))
    positions[:, 0] = 5.0 * np.arange(n)
    options = FleetOptions(seed=seed)
    if ideal:
        options = options.idealised()
    fleet = EmulatedFleet(positions, [px4.system_id(i) for i in range(n)], options, 0.0)
    for face in fleet.faces:  # no streams: read the fleet directly
        face.stop_streams()
    return fleet


def _run(fleet: EmulatedFleet, seconds: float, each: object = None) -> None:
    for _ in range(round(seconds / fleet.options.control_dt)):
        if callable(each):
            each()
        fleet.tick()


def _hold(fleet: EmulatedFleet, z: float) -> None:
    """A position setpoint at height ``z`` (NED) to every vehicle."""
    for ap in fleet.autopilots:
        ap.position_target(
            fleet.t,
            px4.MAV_FRAME_LOCAL_NED,
            px4.TYPEMASK_POSITION_VELOCITY,
            np.array([0.0, 0.0, z]),
            np.zeros(3),
            np.zeros(3),
            0.0,
            0.0,
        )


def _airborne(fleet: EmulatedFleet, height: float = HOLD_HEIGHT_M) -> None:
    """Boot, OFFBOARD with a position setpoint stream, armed, climbed to ``height``."""
    _run(fleet, px4.BOOT_UNTIL_READY_S + 0.1)
    for ap in fleet.autopilots:
        assert ap.set_mode(fleet.t, 6, 0)[0] == AckResult.ACCEPTED
    _run(fleet, 0.3, lambda: _hold(fleet, -height))
    for ap in fleet.autopilots:
        assert ap.arm(fleet.t, True)[0] == AckResult.ACCEPTED
    _run(fleet, 12.0, lambda: _hold(fleet, -height))


def estimator_figures(vehicles: int = 4, records: int = 7, seed: int = 0) -> ErrorFigures:
    """The emulator's estimate minus its truth, hovering vehicles, ``records`` records of
    :data:`RECORD_S` each per vehicle, sampled at 25 Hz like SIH's truth."""
    fleet = _fleet(vehicles, seed)
    _airborne(fleet)
    groups = _groups()
    every = round(1.0 / (TRUTH_RATE_HZ * fleet.options.control_dt))
    samples = round(RECORD_S * TRUTH_RATE_HZ)
    for _ in range(records):
        rows = []
        for _ in range(samples):
            _run(fleet, every * fleet.options.control_dt, lambda: _hold(fleet, -HOLD_HEIGHT_M))
            truth = np.hstack(
                [frames.enu_ned(fleet.x[0:3].T - fleet.origins), frames.enu_ned(fleet.x[3:6].T)]
            )
            rows.append(np.hstack([fleet.tel.pos, fleet.tel.vel]) - truth)
        e = np.array(rows)  # (samples, vehicles, 6)
        for i in range(vehicles):
            _add(groups, e[:, i, :])
    return _pool(groups, records * vehicles)


def mean_replay_response(seeds: range = range(5), ideal: bool = False) -> fit.ResponseFit:
    """:func:`replay_response` averaged over ``seeds``: one 36 s replay's fit moves with the
    estimate errors the vehicle meets (drag 0.58-0.87 over five seeds); PX4's is one draw."""
    fits = [replay_response(seed, ideal) for seed in seeds]
    return fit.ResponseFit(
        gain=float(np.mean([f.gain for f in fits])),
        lag_s=float(np.mean([f.lag_s for f in fits])),
        drag_per_s=float(np.mean([f.drag_per_s for f in fits])),
        r2=float(np.mean([f.r2 for f in fits])),
        n=sum(f.n for f in fits),
    )


def replay_response(seed: int = 0, ideal: bool = False) -> fit.ResponseFit:
    """:func:`sim.study.fit.response_fit` of the emulator's truth under the
    ``offboard_acceleration``
    capture's acceleration-only setpoints replayed open loop, in the air.

    The capture's spans of acceleration-only setpoints (type_mask 2111) are replayed in order,
    each from the moment the PX4 vehicle was airborne in it, at the captured times; between
    spans (PX4 flew position setpoints there) the vehicle holds its position at 5 m. The fit
    windows are the spans from 0.5 s after their replay start, as for PX4's own fit.
    ``ideal``: the idealised vehicle of ``sim serve --ideal`` instead."""
    capture = fit.load_flight("offboard_acceleration")
    v = capture.vehicles[0]
    airborne = fit.intersect(
        [(a, b) for a, b in capture.meta["acc_spans"]], v.airborne(min_height_m=1.0)
    )
    fleet = _fleet(1, seed, ideal)
    _airborne(fleet)
    ap = fleet.autopilots[0]
    t_truth: list[float] = []
    vel: list[np.ndarray] = []
    t_cmd: list[float] = []
    a_cmd: list[np.ndarray] = []
    windows = []
    every = round(1.0 / (TRUTH_RATE_HZ * fleet.options.control_dt))
    for lo, hi in airborne:
        take = (v.spt_t >= lo) & (v.spt_t <= hi) & (v.spt_mask == px4.TYPEMASK_ACCEL_ONLY)
        times, accels, yaws = v.spt_t[take], v.spt_acc[take], v.spt_yaw[take]
        start = fleet.t
        windows.append((start + 0.5, start + (hi - lo)))
        k = 0
        ticks = 0
        while fleet.t - start <= hi - lo:
            while k + 1 < len(times) and times[k + 1] - lo <= fleet.t - start:
                k += 1
            due = k < len(times) and times[k] - lo <= fleet.t - start
            if due and (not t_cmd or t_cmd[-1] != start + times[k] - lo):
                t_cmd.append(start + times[k] - lo)
                a_cmd.append(accels[k])
                nan3 = np.full(3, np.nan)
                ap.position_target(
                    fleet.t, 1, px4.TYPEMASK_ACCEL_ONLY, nan3, nan3, accels[k], yaws[k], 0.0
                )
            fleet.tick()
            ticks += 1
            if ticks % every == 0:
                t_truth.append(fleet.t)
                vel.append(frames.enu_ned(fleet.x[3:6, 0]))
        _run(fleet, 5.0, lambda: _hold(fleet, -HOLD_HEIGHT_M))
    return fit.response_fit(
        np.array(t_truth), np.array(a_cmd), np.array(vel), t_cmd=np.array(t_cmd), windows=windows
    )


def main() -> None:
    """Print the emulator's figures beside PX4's."""
    t0 = time.monotonic()
    px4_fit = fit.offboard_acceleration_fit()
    emu_fit = mean_replay_response()
    print("Acceleration response (offboard_acceleration, open loop), PX4 SIH | emulator (mean of")
    print("five seeds):")
    for label, a, b in (
        ("gain", px4_fit.gain, emu_fit.gain),
        ("lag (s)", px4_fit.lag_s, emu_fit.lag_s),
        ("drag (1/s)", px4_fit.drag_per_s, emu_fit.drag_per_s),
    ):
        print(f"  {label:40s} {a:7.3f} | {b:7.3f}  ({b / a - 1:+.0%})")
    print("Estimate minus truth, pooled, PX4 SIH | emulator:")
    ref, emu = px4_estimator_figures(), estimator_figures()
    for (label, a), (_, b) in zip(ref.rows(), emu.rows(), strict=True):
        print(f"  {label:40s} {a:7.3f} | {b:7.3f}  ({b / a - 1:+.0%})")
    took = time.monotonic() - t0
    print(f"({ref.records} PX4 records, {emu.records} emulator records; {took:.0f} s)")


if __name__ == "__main__":
    main()
