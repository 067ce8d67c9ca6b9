"""The vehicle's attitude loop: which attitude law runs under the position law, and how its
desired-angle derivatives are made. One definition for the offline study (:mod:`sim.study.lockstep`)
and the emulator (:mod:`sim.model.plant`), so the study's ``--attitude-loop px4`` is the loop the
emulator flies.

Two loops, both Eqs. 24-36 (:mod:`sim.model.attitude`):

* ``mission``: the loop the mission's law is studied with. For ``paper`` and ``literal``, the
  paper's gains (``attitude_k1``, ``attitude_k2``, k0 = 1, sgn) on backward-differenced desired
  angles; for ``improved``, ``[control.improved]``'s bandwidth, damping and boundary layer on a
  command filter. The study's default.
* ``px4``: what a PX4 autopilot's attitude controller amounts to for the position law, and what
  the emulator's vehicles fly: PX4's attitude loop is a P of MC_ROLL_P = 4 /s on the angle
  error into a rate loop, with no feed-forward of the setpoint's rate, so the tilt follows its
  setpoint with a lag of 1 / MC_ROLL_P = 0.25 s. Here the desired angles go through a critically
  damped command filter of that lag (2 / omega = 1 / MC_ROLL_P) and Eqs. 24-36 at 20 rad/s track
  the filter; with the rotors' 0.05 s (SIH_T_TAU) the acceleration follows its setpoint as PX4
  SIH's does: fitted gain, lag and drag within 10 % (docs/px4-conformance.md, "Response").
* ``ideal``: the idealised loop of earlier versions (20 rad/s on a 25 rad/s filter, about 0.1 s
  of lag), flown by ``sim serve --ideal``.

The position law never sees which loop runs; the transient does. A run starts every vehicle at
its Table 3 attitude with the reference on the law's first command: the paper's gains (k0 = 1,
k1 = 2, about 1 rad/s) take seconds to close that attitude error, a PX4-like loop 0.2 s, so the
same position law gives another position RMSE (docs/study.md, "The attitude loop"). The ground
station's end-to-end tests compare their flights with the study under ``px4``.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np

from gcs.core.jit import jit
from gcs.core.mission import Mission
from gcs.mavlink import px4
from sim.model import reference
from sim.model.attitude import AttitudeGains, bandwidth_attitude_gains

AttitudeLoopKind = Literal["mission", "px4", "ideal"]
ATTITUDE_LOOPS: tuple[AttitudeLoopKind, ...] = ("mission", "px4", "ideal")

DIFFERENCE = 0
FILTER = 1

PX4_BANDWIDTH_RADPS = 20.0
IDEAL_REFERENCE_RADPS = 25.0
# PX4's attitude P gain (MC_ROLL_P = MC_PITCH_P): the tilt's lag is its inverse.
PX4_REFERENCE_RADPS = 2.0 * px4.PARAM_DEFAULTS["MC_ROLL_P"][1]


class InnerLoop(NamedTuple):
    """The attitude side: gains and how its desired-angle derivatives are made."""

    gains: AttitudeGains
    reference_mode: int  # DIFFERENCE or FILTER
    reference_omega: float
    reference_zeta: float


def paper_loop(k1: np.ndarray, k2: np.ndarray) -> InnerLoop:
    """Eqs. 24-36 with the given gains, k0 = 1, sgn, and differenced desired angles."""
    return InnerLoop(AttitudeGains(np.ones(3), k1, k2, 0.0), DIFFERENCE, 0.0, 0.0)


def filtered_loop(
    omega: float,
    zeta: float = 1.0,
    k2: float = 0.001,
    boundary: float = 0.05,
    reference_omega: float = IDEAL_REFERENCE_RADPS,
) -> InnerLoop:
    """Eqs. 24-36 at bandwidth ``omega``, boundary layer, command-filtered desired angles."""
    return InnerLoop(
        bandwidth_attitude_gains(omega, zeta, k2, boundary), FILTER, reference_omega, 1.0
    )


def px4_loop() -> InnerLoop:
    """The emulator's default, PX4-like attitude loop."""
    return filtered_loop(PX4_BANDWIDTH_RADPS, reference_omega=PX4_REFERENCE_RADPS)


def ideal_loop() -> InnerLoop:
    """The idealised loop of ``sim serve --ideal``."""
    return filtered_loop(PX4_BANDWIDTH_RADPS)


def for_mission(mission: Mission, kind: AttitudeLoopKind = "mission") -> InnerLoop:
    """The attitude loop ``kind`` for a mission (its own, or the PX4-like one)."""
    if kind == "px4":
        return px4_loop()
    if kind == "ideal":
        return ideal_loop()
    c = mission.control
    if c.law == "improved":
        im = c.improved
        return filtered_loop(
            im.attitude_bandwidth_radps,
            im.attitude_damping,
            c.attitude_k2[0],
            im.attitude_boundary_radps,
            im.reference_bandwidth_radps,
        )
    return paper_loop(np.array(c.attitude_k1), np.array(c.attitude_k2))


@jit
def reference_step(inner: InnerLoop, ref: np.ndarray, eta_cmd: np.ndarray, dt: float) -> np.ndarray:
    """One step of the desired-angle reference (3, 3, N) towards the commanded angles (3, N)."""
    if inner.reference_mode == DIFFERENCE:
        return reference.difference_update(ref, eta_cmd, dt)
    return reference.filter_update(ref, eta_cmd, dt, inner.reference_omega, inner.reference_zeta)
