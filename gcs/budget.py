"""What a slow link carries, and the control rate a formation can fly at over it.

A 57.6 kbit/s telemetry radio carries 5760 bytes/s (8N1: ten bits a byte). At 50 Hz a vehicle's
state (LOCAL_POSITION_NED + ATTITUDE) is 4 kB/s and its setpoints 3 kB/s, and PX4's default
streams are 15 kB/s more: four vehicles at 50 Hz would need five radios' worth, and a queue
that grows until every state is stale. Given the link's capacity (``--link-bps``, or a serial
URL's baud rate), :func:`plan` picks the highest control rate up to the one asked for at which
the state streams, the setpoints and the vehicles' health messages fit in
:data:`UTILISATION` of it, with PX4's other streams turned off (``minimal``: see
:mod:`gcs.vehicle`), or refuses with one line saying what the link carries and what the
formation needs. The capacity is taken as shared by every vehicle, each way (one radio for the
fleet, the usual set-up; with a radio per vehicle, pass one vehicle's share times N).

Packet sizes are MAVLink 2's upper bounds (header 10 + payload + CRC 2, + 13 signed), so the
plan errs on the safe side of MAVLink 2's trailing-zero truncation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

# Share of the capacity the plan fills: the rest is for command traffic, retries and bursts.
UTILISATION = 0.8
# The lowest control rate the formation is flown at: the improved law closes its loop at
# 2.2 rad/s behind a 0.3 s vehicle lag; below 10 Hz its sampling starts to cost phase.
MIN_RATE_HZ = 10.0
BITS_PER_BYTE = 10  # 8N1 serial framing, what telemetry radios are rated in
HEADER_CRC_BYTES = 12
SIGNATURE_BYTES = 13

# Messages each vehicle sends per second besides its state: HEARTBEAT, SYS_STATUS and
# EXTENDED_SYS_STATE at 1 Hz (the minimal stream set), and one more packet's worth for
# COMMAND_ACKs, STATUSTEXTs and PARAM_VALUEs.
HEALTH_PER_S = ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "STATUSTEXT")
STATE = ("LOCAL_POSITION_NED", "ATTITUDE")
SETPOINT = {
    "acceleration": "SET_POSITION_TARGET_LOCAL_NED",
    "velocity": "SET_POSITION_TARGET_LOCAL_NED",
    "attitude": "SET_ATTITUDE_TARGET",
}


class BudgetError(ValueError):
    """A link too slow for the formation; the message is for the user as it is."""


def packet_bytes(name: str, signed: bool = False) -> int:
    """Largest MAVLink 2 packet of message ``name`` (payload with extensions)."""
    cls = getattr(mavlink, f"MAVLink_{name.lower()}_message")
    payload = cls.unpacker.size
    return HEADER_CRC_BYTES + payload + (SIGNATURE_BYTES if signed else 0)


@dataclass(frozen=True)
class Plan:
    """The rate a formation flies at over a link of ``capacity_bps`` and what it needs."""

    capacity_bps: float
    rate_hz: float
    down_bytes_per_s: float  # vehicles -> station at rate_hz
    up_bytes_per_s: float  # station -> vehicles at rate_hz

    def __str__(self) -> str:
        cap = self.capacity_bps / BITS_PER_BYTE
        return (
            f"link of {self.capacity_bps:g} bit/s ({cap:.0f} B/s each way): control at "
            f"{self.rate_hz:g} Hz, {self.down_bytes_per_s:.0f} B/s down, "
            f"{self.up_bytes_per_s:.0f} B/s up"
        )


def _needs(n: int, rate_hz: float, command: str, signed: bool) -> tuple[float, float]:
    """(down, up) bytes per second of ``n`` vehicles flown at ``rate_hz``."""
    state = sum(packet_bytes(m, signed) for m in STATE)
    health = sum(packet_bytes(m, signed) for m in HEALTH_PER_S)
    setpoint = packet_bytes(SETPOINT[command], signed)
    gcs_heartbeat = packet_bytes("HEARTBEAT", signed)
    return n * (state * rate_hz + health), n * (setpoint * rate_hz + gcs_heartbeat)


def plan(n: int, capacity_bps: float, rate_hz: float, command: str, signed: bool) -> Plan:
    """The highest rate up to ``rate_hz`` (whole Hz) at which ``n`` vehicles fit in
    :data:`UTILISATION` of ``capacity_bps``; :class:`BudgetError` below :data:`MIN_RATE_HZ`."""
    budget = UTILISATION * capacity_bps / BITS_PER_BYTE
    down_0, up_0 = _needs(n, 0.0, command, signed)
    down_1, up_1 = _needs(n, 1.0, command, signed)
    fits = min((budget - down_0) / (down_1 - down_0), (budget - up_0) / (up_1 - up_0))
    rate = min(rate_hz, math.floor(fits))
    if rate < min(MIN_RATE_HZ, rate_hz):
        floor_rate = min(MIN_RATE_HZ, rate_hz)
        down, up = _needs(n, floor_rate, command, signed)
        raise BudgetError(
            f"this link carries {capacity_bps:g} bit/s ({capacity_bps / BITS_PER_BYTE:.0f} B/s "
            f"each way); the formation needs {max(down, up) / UTILISATION:.0f} B/s "
            f"({n} vehicles at {floor_rate:g} Hz, the lowest rate it flies at, with "
            f"{1 - UTILISATION:.0%} kept free)"
        )
    down, up = _needs(n, rate, command, signed)
    return Plan(capacity_bps, float(rate), down, up)
