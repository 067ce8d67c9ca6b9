"""The ground station's 50 Hz loop, PX4's default and minimal stream sets, beside MAVSDK's.

``python -m bench gcs [--sizes 8 64 254] [--streams px4 minimal] [--seconds 5] [--json FILE]
[--no-mavsdk] [--state-rate 50] [--recvfrom]`` (or ``python bench/gcs.py ...``);
``--kernels``: only a formation tick's compiled kernels, each timed alone; ``--sends``: only a
tick's setpoints sent to one address, a sendto each beside sendmmsg and segments (UDP GSO,
gcs.mavlink.sendmmsg);
``--parts``: only the station's latency run, the thread CPU of each part of its loop a tick.
``--state-rate HZ``: the vehicles send LOCAL_POSITION_NED and ATTITUDE at that rate, and the
station asks for it, as ``gcs fly --state-rate`` does (default 50; 100 halves how long a state
waits for its tick). ``--recvfrom``: the station's socket reads one datagram a system call, as
before gcs.mavlink.recvmmsg (run with and without it to compare the two).

MAVLink system ids are 1..255 and 255 is this GCS, so 254 vehicles stand in for "256".

For N vehicles on a ring graph (every vehicle in range), all commanded in the formation phase,
and each of two **stream sets** the vehicles send (``--streams``):

* ``minimal``: LOCAL_POSITION_NED and ATTITUDE at 50 Hz (the state rate), HEARTBEAT at 1 Hz
  (what the GCS asks for on a slow link, gcs.vehicle ``streams="minimal"``, less the 1 Hz
  health);
* ``px4``: PX4's default streams on its onboard/offboard link, every stream of
  ``gcs.mavlink.px4.DEFAULT_STREAM_RATES_HZ`` at its rate (~370 messages/s a vehicle) with
  LOCAL_POSITION_NED and ATTITUDE at the 50 Hz the GCS requests: what arrives before PX4 has
  honoured the GCS's SET_MESSAGE_INTERVALs, or from a PX4 that ignores them. Each message is
  packed once per vehicle by pymavlink from plausible fields (PX4 SITL's sensor words, its home,
  identity quaternions, the rest zero). CURRENT_MODE is skipped: pymavlink 2.4.50's common
  dialect has no definition for it.

The emulated vehicles send the same bytes every time (timestamps and sequence numbers do not
change): the GCS reads neither (gcs.vehicle ignores time_boot_ms; gcs.inputs takes a position
equal to the last one), so the emitter spends its CPU on ``send`` alone. It cuts the 20 ms
period into :data:`SLOTS` slots and sends each vehicle's packets in slot ``sysid % SLOTS``
(vehicles are not phase-locked; one burst of everything would overflow the GCS's socket
buffer), and reports its achieved rate: messages sent / messages due; a row whose emitter fell
more than 10 % behind gets a warning line.

Measured per (N, stream set):

1. **tick cost** (sans-I/O, no sockets): ``decode_us``, a full 20 ms period's datagrams of the
   stream set, in batches of up to 512 as the paced station reads them at each tick
   (gcs.mavlink.datagrams), through the link's decoder as the station opens it
   (gcs.mavlink.link: frames split and checked compiled, the hot states decoded compiled,
   the other messages the station reads by pymavlink, the rest dropped unparsed; the station's
   own callbacks, its state table written), the median over one
   2 s schedule cycle (every stream's phase once), beside ``decode_pymavlink_us``, the same
   datagrams all through pymavlink (a link without a wanted set, as before); ``tick_us``, one
   control tick (fleet state, formation law, safety layer, one SET_POSITION_TARGET_LOCAL_NED
   per vehicle framed as MAVLink 2 bytes by gcs.mavlink.packer, as the station frames them);
2. **end-to-end latency** over real UDP on 127.0.0.1: an emitter process sends every vehicle's
   streams through one socket (vehicles told apart by system id, as behind a MAVLink router);
   the GCS, logging as ``gcs fly`` does (its tlog and ticks.csv, in a temporary directory),
   runs its 50 Hz schedule on absolute deadlines, measured from a second after every
   vehicle was first heard (the emitter's imports take a second or two; the warm-up second
   takes the connection's commands and first states); latency is from a LOCAL_POSITION_NED's
   send, as the emitter stamps it in its time_boot_ms (``time.monotonic()`` in 0.1 ms), to the
   send of the setpoint computed from it (p50 / p99: the kernel's queue and the wait for the
   next tick, up to one period since emitter and schedule are not phase-locked, plus the tick;
   MAVSDK's is from its telemetry callback, which excludes its own queues), and the GCS
   process's CPU (``cpu_pct``, % of one core) and the share of the emitted messages it decoded
   (``gcs_rx_ratio``; below 1 the kernel dropped datagrams the GCS did not read in time), and
   ``ticks_missed_pct``, ticks begun a whole period after their deadline;
3. **the same loop the MAVSDK way** (MAVSDK 4.1 in-process: one System per vehicle, telemetry
   callbacks, Offboard.set_acceleration_ned per vehicle, the same formation law), in its own
   process against its own emitter of the same stream set, measured after MAVSDK discovered
   every vehicle and a warm-up second: its CPU (all its threads,
   ``mavsdk_cpu_pct``), the share of it its Python loop takes (the law and the offboard calls,
   the main thread's CPU: ``mavsdk_loop_cpu_pct``) and latency, and ``ratio`` =
   mavsdk_cpu_pct / cpu_pct;
4. **the I/O floor** (:func:`io_floor`): the station's own socket against its own emitter of
   the same stream set, reading every datagram once a tick and sending the tick's setpoints,
   nothing else (``floor_cpu_pct``): the least a Python station spends on that traffic, and
   ``floor_ratio`` = mavsdk_cpu_pct / floor_cpu_pct, the most ``ratio`` could be.

``--json FILE`` writes the rows as a list of objects (``n``, ``streams``, ``decode_us``,
``tick_us``, ``lat_p50_ms``, ``lat_p99_ms``, ``cpu_pct``, ``mavsdk_cpu_pct``, ``ratio``,
``cores``, ``emitter_rate_ratio`` and more; MAVSDK fields are null with ``--no-mavsdk`` or when
MAVSDK did not discover every vehicle). Numbers vary with the load on the machine; quote them
with the core count and the load average the JSON records.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from rich.console import Console

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs import setpoints  # noqa: E402
from gcs.clock import WallClock  # noqa: E402
from gcs.core import law, topology  # noqa: E402
from gcs.core.formation import Formation, desired_states  # noqa: E402
from gcs.core.mission import Mission, load_mission, parse_mission  # noqa: E402
from gcs.mavlink import datagrams, packer, px4, sendmmsg  # noqa: E402
from gcs.mavlink.burst import Burst  # noqa: E402
from gcs.mavlink.codec import GCS_COMPONENT_ID, GCS_SYSTEM_ID, Addr  # noqa: E402
from gcs.mavlink.datagrams import BATCH  # noqa: E402
from gcs.mavlink.fastcodec import HotStates  # noqa: E402
from gcs.mavlink.link import Link  # noqa: E402
from gcs.mavlink.urls import parse_url  # noqa: E402
from gcs.report import Recorder  # noqa: E402
from gcs.sequence import Phase, Sequence  # noqa: E402
from gcs.station import Options, Station  # noqa: E402
from gcs.vehicle import Vehicle  # noqa: E402
from sim.emulator.fleet import FleetOptions, stream_phase  # noqa: E402

RATE_HZ = 50.0
STREAM_SETS = ("px4", "minimal")
SLOTS = 10  # the emitter's 20 ms period in 2 ms slots; a vehicle sends in slot sysid % SLOTS
CYCLE_TICKS = 100  # 2 s: every stream of both sets (0.5 Hz the slowest) comes round once
EMITTER_ADDR = ("127.0.0.1", 14580)  # where the tick-cost decoder pretends the datagrams come from
WARM_UP_S = 1.0  # ticks before the latency run measures
STAMP_PER_S = 1e4  # the emitter's LOCAL_POSITION_NED time_boot_ms: time.monotonic() in 0.1 ms
BEHIND = 0.9  # emitter_rate_ratio below this: a warning row
# LOCAL_POSITION_NED and ATTITUDE, Hz, as the station asks for them (gcs fly --state-rate);
# --state-rate sets it for the run, its subprocesses included.
STATE_RATE_HZ = px4.CONTROL_STREAM_RATES_HZ["LOCAL_POSITION_NED"]


def stream_rates(streams: str) -> dict[str, float]:
    """Message name -> Hz a vehicle sends in stream set ``streams``."""
    state = dict.fromkeys(px4.CONTROL_STREAM_RATES_HZ, STATE_RATE_HZ)
    if streams == "minimal":
        return {"HEARTBEAT": 1.0} | state
    # PX4's defaults, the state at the rate the GCS asks for; CURRENT_MODE is not in pymavlink's
    # common dialect (2.4.50) and is left out.
    rates = px4.DEFAULT_STREAM_RATES_HZ | state
    return {name: hz for name, hz in rates.items() if hasattr(mavlink, f"MAVLINK_MSG_ID_{name}")}


def ring_mission(n: int) -> Mission:
    """The cube mission resized to ``n`` vehicles on a grid, ring graph, everything in range."""
    data = load_mission(ROOT / "missions" / "cube.toml").model_dump()
    side = int(np.ceil(np.sqrt(n)))
    grid = [[4.0 * (k % side), 4.0 * (k // side), 0.0] for k in range(n)]
    data["formation"] = {"vehicles": list(range(1, n + 1)), "offsets_m": grid}
    data["initial"] = {"positions_m": grid, "attitudes_rad": [[0.0, 0.0, 0.0]] * n}
    data["graph"]["edges"] = [[k + 1, (k + 1) % n + 1] for k in range(n)]
    data["graph"]["range_m"] = 1e4
    data["limits"]["geofence_min_m"] = [-1e4, -1e4, -10.0]
    data["limits"]["geofence_max_m"] = [1e4, 1e4, 1e3]
    data["gcs"]["sysids"] = None
    return parse_mission(data, f"ring-{n}", study=False)  # flown, never studied


def enter_formation(seq: Sequence, now: float = 0.0) -> None:
    """Put ``seq`` in the formation phase at ``now``, every vehicle settled and commanded."""
    seq.fleet.place(use_geodetic=False)
    seq.phase, seq.phase_since, seq.formation_t0 = Phase.FORMATION, now, now
    for vehicle in seq.fleet.vehicles:
        settle(vehicle)
        vehicle.commanded = True


def settle(vehicle: Vehicle) -> None:
    """Take ``vehicle`` through what a PX4 answers on connection (its heartbeat: OFFBOARD,
    armed; an ACK for every command, and HOME_POSITION when asked for it; the parameters read),
    so that a tick measures the flight's steady state, not a connection's (commands retried,
    parameters asked again, GLOBAL_POSITION_INT read for an origin until a home comes)."""
    mav = mavlink.MAVLink(None, vehicle.sysid, px4.MAV_COMP_ID_AUTOPILOT1)

    def hear(msg: mavlink.MAVLink_message) -> None:
        vehicle.handle(mav.decode(bytearray(msg.pack(mav))), 0.0)

    hear(plausible_message("HEARTBEAT", 0.0))
    while True:  # the fleet's command budget lets a connection's commands out a tick's worth
        if vehicle.command_budget is not None:
            vehicle.command_budget.refill()
        vehicle.poll(0.0)
        commands = [m for m in vehicle.drain()[0] if m.get_type() == "COMMAND_LONG"]
        if not commands:
            break
        for msg in commands:
            hear(mavlink.MAVLink_command_ack_message(msg.command, 0, 0, 0, GCS_SYSTEM_ID, 0))
            home = mavlink.MAVLINK_MSG_ID_HOME_POSITION
            if msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == home:
                hear(plausible_message("HOME_POSITION", 0.0))  # PX4 answers with the message
    for name, (_, value) in px4.PARAM_DEFAULTS.items():
        if name in px4.READ_PARAMS:
            hear(mavlink.MAVLink_param_value_message(name.encode(), value, 9, 0, 0))
    vehicle.drain()


def plausible_fields(name: str, altitude_m: float) -> dict[str, Any]:
    """Fields of message ``name`` a PX4 quadrotor hovering at ``altitude_m`` over PX4 SITL's
    home would send, where zero is not plausible (the other fields are zero)."""
    lat, lon, alt = px4.DEFAULT_HOME
    lat_e7, lon_e7, alt_mm = int(lat * 1e7), int(lon * 1e7), int((alt + altitude_m) * 1e3)
    unit_q = [1.0, 0.0, 0.0, 0.0]
    return {
        "HEARTBEAT": {
            "type": px4.MAV_TYPE_QUADROTOR,
            "autopilot": px4.MAV_AUTOPILOT_PX4,
            "base_mode": 0x91,  # armed, stabilise, custom mode
            "custom_mode": int(px4.Px4Mode.OFFBOARD),
            "system_status": int(px4.SystemStatus.ACTIVE),
            "mavlink_version": 3,
        },
        "LOCAL_POSITION_NED": {"z": -altitude_m},
        "ATTITUDE_QUATERNION": {"q1": 1.0},
        "GLOBAL_POSITION_INT": {
            "lat": lat_e7,
            "lon": lon_e7,
            "alt": alt_mm,
            "relative_alt": int(altitude_m * 1e3),
            "hdg": 0,
        },
        "HIGHRES_IMU": {"zacc": -px4.ONE_G, "abs_pressure": 955.0, "temperature": 25.0},
        "ODOMETRY": {"frame_id": 1, "child_frame_id": 8, "z": -altitude_m, "q": unit_q},
        "ALTITUDE": {"altitude_amsl": alt + altitude_m, "altitude_relative": altitude_m},
        "ATTITUDE_TARGET": {"q": unit_q, "thrust": 0.5},
        "POSITION_TARGET_LOCAL_NED": {
            "coordinate_frame": px4.MAV_FRAME_LOCAL_NED,
            "z": -altitude_m,
        },
        "SERVO_OUTPUT_RAW": {f"servo{k}_raw": 1500 for k in range(1, 5)},
        "VFR_HUD": {"alt": alt + altitude_m, "throttle": 50},
        "GPS_RAW_INT": {
            "fix_type": 3,
            "lat": lat_e7,
            "lon": lon_e7,
            "alt": alt_mm,
            "eph": 100,
            "epv": 150,
            "vel": 0,
            "cog": 65535,
            "satellites_visible": 12,
        },
        "SYS_STATUS": {
            "onboard_control_sensors_present": px4.SYS_STATUS_SENSORS_PRESENT,
            "onboard_control_sensors_enabled": px4.SYS_STATUS_SENSORS_ENABLED,
            "onboard_control_sensors_health": px4.SYS_STATUS_SENSORS_HEALTH
            | px4.SYS_STATUS_PREARM_CHECK,
            "voltage_battery": 16000,
            "current_battery": -1,
            "battery_remaining": 80,
        },
        "EXTENDED_SYS_STATE": {"landed_state": int(px4.LandedState.IN_AIR)},
        "SCALED_PRESSURE": {"press_abs": 955.0, "temperature": 2500},
        "SYSTEM_TIME": {"time_unix_usec": 1_800_000_000_000_000},
        "BATTERY_STATUS": {
            "voltages": [16000] + [65535] * 9,
            "current_battery": -1,
            "battery_remaining": 80,
            "temperature": 32767,
        },
        "HOME_POSITION": {"latitude": lat_e7, "longitude": lon_e7, "altitude": alt_mm, "q": unit_q},
    }.get(name, {})


def plausible_message(name: str, altitude_m: float) -> mavlink.MAVLink_message:
    """One message of type ``name``: :func:`plausible_fields`, every other field zero (or empty)."""
    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    given = plausible_fields(name, altitude_m)
    assert set(given) <= set(cls.fieldnames), f"{name}: no field {set(given) - set(cls.fieldnames)}"
    args = []
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = cls.array_lengths[cls.ordered_fieldnames.index(fname)]
        if fname in given:
            args.append(given[fname])
        elif ftype == "char":
            args.append(b"")
        elif length:
            args.append([0] * length)
        else:
            args.append(0)
    return cls(*args)


def vehicle_packets(mission: Mission, streams: str) -> list[dict[str, bytes]]:
    """Per vehicle: message name -> its MAVLink 2 packet from that system id (component 1)."""
    out = []
    for sysid, p in zip(mission.sysids(), mission.initial_positions, strict=True):
        mav = mavlink.MAVLink(None, sysid, px4.MAV_COMP_ID_AUTOPILOT1)
        out.append(
            {
                name: bytes(plausible_message(name, float(p[2])).pack(mav))
                for name in stream_rates(streams)
            }
        )
    return out


def schedule(mission: Mission, streams: str) -> list[list[bytes]]:
    """The datagrams of each emitter slot over one cycle (:data:`CYCLE_TICKS` x :data:`SLOTS`
    slots): a stream at r Hz goes out on the ticks where floor((k - s) r / 50) steps up, s the
    vehicle's start (its tick in the cycle): vehicle i starts its streams when the emulator's
    vehicle i would (sim.emulator.fleet.stream_phase: PX4 instances launched together start
    theirs 10-20 ms apart), so the 254 vehicles' 5 Hz SYS_STATUS spread over ten ticks, as
    they do from PX4, instead of all coming in one."""
    rates = stream_rates(streams)
    stagger_s = FleetOptions().stream_stagger_s
    slots: list[list[bytes]] = [[] for _ in range(CYCLE_TICKS * SLOTS)]
    vehicles = zip(mission.sysids(), vehicle_packets(mission, streams), strict=True)
    for i, (sysid, packets) in enumerate(vehicles):
        # The tick its start falls in, from whole milliseconds: round() bunched the starts
        # (half to even: 2, 1, 3, 1, 3 a tick) and floor() of the float product does too.
        start = round(stream_phase(i, stagger_s) * 1000) * RATE_HZ // 1000
        for k in range(CYCLE_TICKS):
            slot = slots[k * SLOTS + sysid % SLOTS]
            for name, hz in rates.items():
                slot += [packets[name]] * (
                    math.floor((k - start) * hz / RATE_HZ)
                    - math.floor((k - start - 1) * hz / RATE_HZ)
                )
    return slots


def tick_datagrams(mission: Mission, streams: str) -> list[list[list[bytes]]]:
    """The datagrams arriving in each 20 ms period of one cycle, slot by slot (the bursts the
    GCS's socket reads at one wake-up each)."""
    slots = schedule(mission, streams)
    return [slots[k * SLOTS : (k + 1) * SLOTS] for k in range(CYCLE_TICKS)]


def messages_per_s(n: int, streams: str) -> float:
    return n * sum(stream_rates(streams).values())


class BenchClock(WallClock):
    """The station's clock in the sans-I/O tick cost: the bench's own time, ``t`` (s); it
    takes the vehicles' times as ``gcs fly``'s wall clock does, at that clock's cost."""

    t = 0.0

    def now(self) -> float:
        return self.t


def bench_station(n: int, urls: list[str] | None = None, log_dir: Path | None = None) -> Station:
    """The station ``gcs fly`` would run for the ring of ``n`` (quiet: its console discarded),
    logging to ``log_dir`` as ``gcs fly`` does (its tlog and ticks.csv), or not at all."""
    return Station(
        ring_mission(n).with_duration(3600.0),  # never done within a bench run
        Options(urls=urls or [], live=False, log_dir=log_dir, state_rate_hz=STATE_RATE_HZ),
        Console(file=io.StringIO()),
    )


def gathered(datagrams: list[tuple[bytes, Addr]]) -> Burst:
    """The burst of ``datagrams`` as a socket's recvmmsg reader hands it on: joined."""
    burst = Burst.of(datagrams)
    return Burst(burst.data, burst.ends, burst.addrs)


def tick_cost(n: int, streams: str) -> dict[str, float]:
    """Median microseconds per tick over one cycle: one period's datagrams through the station's
    receive path (its link and callbacks, gcs.station.Station), and its control tick with the
    setpoints framed for sending (Station._flush, on a link never opened: no sendto)."""
    station, other = (bench_station(n) for _ in range(2))
    clock = station.clock = other.clock = BenchClock()  # type: ignore[assignment]
    seq = station.sequence
    url = parse_url("udpin://127.0.0.1:14550")  # never opened: no socket
    link = Link(url, station._on_message, wanted=station.wanted, on_states=station._on_states)
    station.links.append(link)  # as the station's own: it narrows their wanted set
    # The same bytes all through pymavlink, as a link without the compiled path takes them, to a
    # station of its own (the first would take a second link's vehicles for spoofers).
    everything = Link(url, other._on_message)
    enter_formation(seq)
    station._want_origin_fallback()  # every vehicle has its home: the links narrow
    ticks = tick_datagrams(station.mission, streams)
    decode_us, pymavlink_us, tick_us = [], [], []
    for k in range(CYCLE_TICKS + 5):
        clock.t = now = k / RATE_HZ
        # The period's datagrams as the paced station reads them at its tick: in batches of
        # up to datagrams.BATCH, end to end as recvmmsg's reader gathers them (its copy is
        # the reader's CPU, in the flight's cpu_pct, not here).
        period = [(data, EMITTER_ADDR) for slot in ticks[k % CYCLE_TICKS] for data in slot]
        bursts = [gathered(period[i : i + BATCH]) for i in range(0, len(period), BATCH)]
        t0 = time.perf_counter()
        for burst in bursts:
            everything.received_datagrams(burst)
        t1 = time.perf_counter()
        for burst in bursts:
            link.received_datagrams(burst)
        t2 = time.perf_counter()
        station.recorder.record(seq.tick(now), 0.0)
        station._flush()
        other.sequence.drain()
        t3 = time.perf_counter()
        if k >= 5:  # after the first ticks (numba compilation, caches, every vehicle pinned)
            pymavlink_us.append((t1 - t0) * 1e6)
            decode_us.append((t2 - t1) * 1e6)
            tick_us.append((t3 - t2) * 1e6)
    if seq.phase != Phase.FORMATION:
        raise RuntimeError(f"N={n}: the tick cost left the formation phase: {seq.failure}")
    return {
        "decode_us": float(np.median(decode_us)),
        "decode_pymavlink_us": float(np.median(pymavlink_us)),
        "tick_us": float(np.median(tick_us)),
        "msgs_per_tick": sum(len(slot) for t in ticks for slot in t) / CYCLE_TICKS,
    }


def emit(n: int, port: int, seconds: float, streams: str) -> None:
    """The emitter process: every vehicle's streams to 127.0.0.1:port through one socket, until
    ``seconds`` pass or SIGTERM; then one JSON line on stdout: its achieved rate and CPU."""
    mission = ring_mission(n)
    slots = schedule(mission, streams)
    # LOCAL_POSITION_NED is stamped as it goes (time_boot_ms: time.monotonic() in 0.1 ms, see
    # STAMP_PER_S): the GCS measures its latency from the send. At STATE_RATE_HZ each slot's
    # vehicles send theirs every ``step`` slots: one batch of rows per slot, framed at send time.
    step = round(SLOTS * RATE_HZ / STATE_RATE_HZ)
    positions = {p["LOCAL_POSITION_NED"] for p in vehicle_packets(mission, streams)}
    slots = [[d for d in slot if d not in positions] for slot in slots]
    stamped: list[tuple[packer.Batch, list[int]]] = []
    heights = dict(zip(mission.sysids(), mission.initial_positions[:, 2].tolist(), strict=True))
    for s in range(SLOTS):
        sysids = [i for i in mission.sysids() if i % SLOTS == s]
        rows = packer.rows(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, len(sysids))
        for k, sysid in enumerate(sysids):
            rows[k] = packer.batch_of(plausible_message("LOCAL_POSITION_NED", heights[sysid])).rows[
                0
            ]
        stamped.append((packer.Batch(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rows), sysids))
    stop = False

    def on_term(signum: int, frame: Any) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    print("ready", flush=True)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", port))
    send = s.send
    parent = os.getppid()
    period = 1.0 / (RATE_HZ * SLOTS)
    sent = failed = k = 0
    t0, cpu0 = time.monotonic(), time.process_time()
    while not stop and time.monotonic() - t0 < seconds:
        packets = []
        for batch, sysids in stamped[k % step :: step]:
            batch.rows["time_boot_ms"] = int(time.monotonic() * STAMP_PER_S) & 0xFFFFFFFF
            packets += packer.packets(batch, [k & 0xFF] * len(sysids), sysids, 1)
        for data in packets + slots[k % len(slots)]:
            try:
                send(data)
                sent += 1
            except OSError:  # nobody listening yet (ICMP port unreachable), buffer full
                failed += 1
        k += 1
        if k % len(slots) == 0 and os.getppid() != parent:
            break  # the run that started it died (a timed-out MAVSDK loop): stop too
        delay = t0 + k * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    elapsed = time.monotonic() - t0
    due = messages_per_s(n, streams) * elapsed
    stats = {
        "emitter_rate_ratio": (sent + failed) / due,
        "emitter_msgs_per_s": (sent + failed) / elapsed,
        "emitter_failed": failed,
        "emitter_cpu_pct": 100.0 * (time.process_time() - cpu0) / elapsed,
    }
    print(json.dumps(stats), flush=True)


def start_emitter(n: int, port: int, seconds: float, streams: str) -> subprocess.Popen[str]:
    args = [sys.executable, __file__, "--emit", str(n), str(port), str(seconds), streams]
    args += ["--state-rate", str(STATE_RATE_HZ)]
    return subprocess.Popen(args, stdout=subprocess.PIPE, text=True)


def stop_emitter(proc: subprocess.Popen[str]) -> dict[str, float]:
    """SIGTERM the emitter and read its figures (NaN if it printed none)."""
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=10.0)
        return dict(json.loads(out.strip().splitlines()[-1]))
    except (subprocess.TimeoutExpired, ValueError, IndexError):
        proc.kill()
        proc.wait()
        return {"emitter_rate_ratio": math.nan, "emitter_cpu_pct": math.nan}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


async def latency(n: int, seconds: float, streams: str) -> dict[str, float]:
    """The station itself (gcs.station.Station, as ``gcs fly`` runs it) in the formation phase:
    arrival -> setpoint-sent latency (ms), its CPU (% of one core), the share of the emitted
    messages it decoded and the ticks it skipped, at 50 Hz."""
    proc = start_emitter(n, port := free_port(), seconds + 30.0, streams)
    loop = asyncio.get_running_loop()
    assert proc.stdout is not None
    await loop.run_in_executor(None, proc.stdout.readline)  # "ready": its imports are done
    logs = tempfile.TemporaryDirectory(prefix="bench-gcs-")
    station = bench_station(n, [f"udpin://127.0.0.1:{port}"], Path(logs.name))
    arrived: dict[int, float] = {}
    lat_ms: list[float] = []
    on_states, flush = station._on_states, station._flush

    def timed_states(link: Link, hot: HotStates, addrs: list[Addr]) -> None:
        on_states(link, hot, addrs)
        positions = hot.kind == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        now = int(time.monotonic() * STAMP_PER_S)
        # The emitter's send time, from its stamp (wrapped at 32 bits, as the field is).
        ago = (now - hot.values[positions, 0].astype(np.int64)) % (1 << 32)
        sent_at = (now - ago) / STAMP_PER_S
        arrived.update(zip(hot.sysid[positions].tolist(), sent_at.tolist(), strict=True))

    def timed_flush() -> None:
        flush()
        t_sent = time.monotonic()  # every commanded vehicle got its setpoint in this flush
        lat_ms.extend((t_sent - t) * 1e3 for t in arrived.values())
        arrived.clear()

    station._on_states, station._flush = timed_states, timed_flush  # type: ignore[method-assign]
    for vehicle in station.fleet.vehicles:
        settle(vehicle)  # no connection requests: the emitter answers nothing
    station._want_origin_fallback()  # every vehicle has its home: the links open narrowed
    flight = asyncio.create_task(station.run())  # in its connect phase until every state is in
    fleet = station.fleet
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and not flight.done():
        if all(v.has_state() and not v.stale for v in fleet.vehicles):
            break  # every vehicle's first heartbeat pinned it, and its states came in
        await asyncio.sleep(0.05)
    enter_formation(station.sequence, station.clock.now())
    await asyncio.sleep(WARM_UP_S)
    link = station.links[0]
    lat_ms.clear()
    cpu0, rx0, missed0, t0 = (
        time.process_time(),
        link.received,
        station.recorder.skipped_ticks,
        time.monotonic(),
    )
    ticks0 = len(station.recorder.jitter_ms)
    await asyncio.sleep(seconds)
    wall = time.monotonic() - t0
    cpu = (time.process_time() - cpu0) / wall
    rx = (link.received - rx0) / wall
    ticks = len(station.recorder.jitter_ms) - ticks0
    missed, jitter = station.recorder.skipped_ticks - missed0, station.recorder.jitter_ms[ticks0:]
    phase = station.sequence.phase
    station._stop.set()
    await asyncio.wait_for(flight, 10.0)
    logs.cleanup()
    if phase != Phase.FORMATION:
        raise RuntimeError(
            f"N={n}: the station left the formation phase: {station.sequence.failure}"
        )
    emitter = stop_emitter(proc)
    return {
        "lat_p50_ms": float(np.percentile(lat_ms, 50)) if lat_ms else math.nan,
        "lat_p99_ms": float(np.percentile(lat_ms, 99)) if lat_ms else math.nan,
        "cpu_pct": 100.0 * cpu,
        "cpu_pct_per_vehicle": 100.0 * cpu / n,
        "gcs_rx_ratio": rx / messages_per_s(n, streams),
        "ticks_missed_pct": 100.0 * missed / max(1, ticks + missed),
        "tick_jitter_p99_ms": float(np.percentile(jitter, 99)) if jitter else math.nan,
        **emitter,
    }


async def io_floor(n: int, seconds: float, streams: str) -> dict[str, float]:
    """The least a Python ground station spends at 50 Hz: the station's own socket
    (gcs.mavlink.datagrams, paced: one read a tick, recvmmsg from a burst on) reads every
    datagram of the same emitter and drops it unread, and each tick sends ``n`` setpoints
    framed once before the run (as the station sends them: segments from 4 on), with no
    MAVLink parsing, law, log or clock work: its CPU (``cpu_pct``, % of one core), measured as
    :func:`latency` measures the station's, after a warm-up second, and the emitter's figures."""
    proc = start_emitter(n, port := free_port(), seconds + 30.0, streams)
    loop = asyncio.get_running_loop()
    assert proc.stdout is not None
    await loop.run_in_executor(None, proc.stdout.readline)  # "ready": its imports are done
    peers: list[Addr] = []  # where the emitter sends from, off its first datagram

    def on_batch(burst: Burst) -> None:
        if not peers:
            peers.append(burst.addrs[0])

    sock = await datagrams.DatagramSocket.open(local=("127.0.0.1", port), on_batch=on_batch)
    sock.pace(True)
    batch = setpoints.hold("acceleration", list(range(1, n + 1)), 0, 0.5)
    data, ends = packer.frames(batch, [0] * n, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    try:
        deadline = time.monotonic() + 30.0
        while not peers and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
            sock.read_now()
        if not peers:
            raise RuntimeError(f"N={n}: the floor's emitter sent nothing in 30 s")
        peer = peers[0]
        period, t0, k = 1.0 / RATE_HZ, loop.time(), 0
        cpu0 = wall0 = math.nan
        warm_up, ticks = round(WARM_UP_S * RATE_HZ), round((WARM_UP_S + seconds) * RATE_HZ)
        while k < ticks:
            if k == warm_up:
                cpu0, wall0 = time.process_time(), time.monotonic()
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * period - loop.time()))
            sock.read_now()
            sock.send_frames(data, ends, peer)
        cpu = (time.process_time() - cpu0) / (time.monotonic() - wall0)
    finally:
        sock.close()
        emitter = stop_emitter(proc)
    return {"cpu_pct": 100.0 * cpu, **emitter}


def mavsdk_loop(n: int, seconds: float, streams: str) -> dict[str, float]:
    """The same 50 Hz loop the way a MAVSDK user writes it: one System per vehicle, telemetry
    callbacks, Offboard.set_acceleration_ned per vehicle (MAVSDK 4, in-process C++ library)."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.offboard import AccelerationNed, Offboard
    from mavsdk.plugins.telemetry import Telemetry

    mission = ring_mission(n)
    formation = Formation(mission)
    port = free_port()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    proc = start_emitter(n, port, seconds + 60.0, streams)
    deadline = time.monotonic() + 20.0
    while sdk.system_count() < n and time.monotonic() < deadline:
        time.sleep(0.05)  # MAVSDK's own discovery, in its own threads
    systems = sorted(sdk.get_systems(), key=lambda s: s.get_system_id())
    index = {s.get_system_id(): k for k, s in enumerate(systems)}
    p = np.zeros((3, n))
    v = np.zeros((3, n))
    eta = np.zeros((3, n))
    arrived: dict[int, float] = {}
    telemetry, offboard = [], []
    for system in systems:
        k = index[system.get_system_id()]
        tel = Telemetry(system)

        def on_pv(pv: Any, _: Any, k: int = k) -> None:
            p[:, k] = (pv.position.east_m, pv.position.north_m, -pv.position.down_m)
            v[:, k] = (pv.velocity.east_m_s, pv.velocity.north_m_s, -pv.velocity.down_m_s)
            arrived[k] = time.monotonic()

        tel.subscribe_position_velocity_ned(on_pv)
        telemetry.append(tel)
        offboard.append(Offboard(system))
    lat_ms: list[float] = []
    active = np.ones(n, dtype=bool)
    wall0, k, cpu0, start, thread0 = time.monotonic(), 0, math.nan, math.nan, math.nan
    while (elapsed := time.monotonic() - wall0) < WARM_UP_S + seconds:
        if k == int(WARM_UP_S * RATE_HZ):  # a warm-up second first, as for ours
            cpu0, start = time.process_time(), elapsed
            thread0 = time.thread_time()
            lat_ms.clear()
        k += 1
        time.sleep(max(0.0, wall0 + k / RATE_HZ - time.monotonic()))
        cmd = formation.commands(k / RATE_HZ, p, v, eta, active)
        for j, off in enumerate(offboard):
            a = cmd.accel[:, j]
            off.set_acceleration_ned(AccelerationNed(float(a[1]), float(a[0]), float(-a[2])))
            t_arr = arrived.pop(j, None)
            if t_arr is not None:
                lat_ms.append((time.monotonic() - t_arr) * 1e3)
    wall = time.monotonic() - wall0 - start
    cpu, loop_cpu = (time.process_time() - cpu0) / wall, (time.thread_time() - thread0) / wall
    emitter = stop_emitter(proc)
    return {
        "systems": float(len(systems)),
        "lat_p50_ms": float(np.percentile(lat_ms, 50)) if lat_ms else math.nan,
        "lat_p99_ms": float(np.percentile(lat_ms, 99)) if lat_ms else math.nan,
        "cpu_pct": 100.0 * cpu,
        "loop_cpu_pct": 100.0 * loop_cpu,
        **emitter,
    }


def mavsdk_in_subprocess(n: int, seconds: float, streams: str) -> dict[str, float] | None:
    """:func:`mavsdk_loop` in its own process (its threads and CPU time apart from ours); None
    if it failed or MAVSDK did not discover every vehicle."""
    args = [sys.executable, __file__, "--mavsdk", str(n), "--seconds", str(seconds)]
    args += ["--state-rate", str(STATE_RATE_HZ)]
    try:
        out = subprocess.run(
            [*args, "--streams", streams],
            capture_output=True,
            text=True,
            timeout=seconds + WARM_UP_S + 90.0,
        )
        result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, ValueError, IndexError):
        return None
    return result if result.get("systems") == n else None


def measure(n: int, streams: str, seconds: float, with_mavsdk: bool) -> dict[str, Any]:
    """One row: every figure for ``n`` vehicles sending stream set ``streams``."""
    cost = tick_cost(n, streams)
    lat = asyncio.run(latency(n, seconds, streams))
    floor = asyncio.run(io_floor(n, seconds, streams))
    mav = mavsdk_in_subprocess(n, seconds, streams) if with_mavsdk else None
    row: dict[str, Any] = {
        "n": n,
        "streams": streams,
        "msgs_per_s": messages_per_s(n, streams),
        "decode_us": cost["decode_us"],
        "decode_pymavlink_us": cost["decode_pymavlink_us"],
        "tick_us": cost["tick_us"],
        "us_per_vehicle": (cost["decode_us"] + cost["tick_us"]) / n,
        "msgs_per_tick": cost["msgs_per_tick"],
        **{key: lat[key] for key in ("lat_p50_ms", "lat_p99_ms", "cpu_pct", "gcs_rx_ratio")},
        "cpu_pct_per_vehicle": lat["cpu_pct_per_vehicle"],
        "ticks_missed_pct": lat["ticks_missed_pct"],
        "tick_jitter_p99_ms": lat["tick_jitter_p99_ms"],
        "emitter_rate_ratio": lat["emitter_rate_ratio"],
        "emitter_cpu_pct": lat["emitter_cpu_pct"],
        "floor_cpu_pct": floor["cpu_pct"],
        "floor_emitter_rate_ratio": floor["emitter_rate_ratio"],
        "mavsdk_cpu_pct": None,
        "mavsdk_loop_cpu_pct": None,
        "mavsdk_lat_p50_ms": None,
        "mavsdk_lat_p99_ms": None,
        "mavsdk_emitter_rate_ratio": None,
        "ratio": None,
        "floor_ratio": None,
        "cores": os.cpu_count(),
        "load_1min": os.getloadavg()[0],
        "seconds": seconds,
        "state_rate_hz": STATE_RATE_HZ,
    }
    if mav is not None:
        row["mavsdk_cpu_pct"] = mav["cpu_pct"]
        row["mavsdk_loop_cpu_pct"] = mav["loop_cpu_pct"]
        row["mavsdk_lat_p50_ms"] = mav["lat_p50_ms"]
        row["mavsdk_lat_p99_ms"] = mav["lat_p99_ms"]
        row["mavsdk_emitter_rate_ratio"] = mav["emitter_rate_ratio"]
        row["ratio"] = mav["cpu_pct"] / max(lat["cpu_pct"], 1e-9)
        row["floor_ratio"] = mav["cpu_pct"] / max(floor["cpu_pct"], 1e-9)
    # NaN is not JSON: a figure that could not be measured is null
    return {k: None if isinstance(x, float) and math.isnan(x) else x for k, x in row.items()}


def _fmt(x: float | None, spec: str, suffix: str = "") -> str:
    return "-" if x is None else f"{x:{spec}}{suffix}"


COLUMNS = (
    ("N", "n", "d", ""),
    ("streams", "streams", "s", ""),
    ("msg/s", "msgs_per_s", ".0f", ""),
    ("decode us", "decode_us", ".0f", ""),
    ("pymavlink us", "decode_pymavlink_us", ".0f", ""),
    ("tick us", "tick_us", ".0f", ""),
    ("lat p50 ms", "lat_p50_ms", ".2f", ""),
    ("lat p99 ms", "lat_p99_ms", ".2f", ""),
    ("jitter p99 ms", "tick_jitter_p99_ms", ".1f", ""),
    ("CPU %", "cpu_pct", ".1f", ""),
    ("rx", "gcs_rx_ratio", ".2f", ""),
    ("emitter", "emitter_rate_ratio", ".2f", ""),
    ("MAVSDK CPU %", "mavsdk_cpu_pct", ".1f", ""),
    ("its loop %", "mavsdk_loop_cpu_pct", ".1f", ""),
    ("MAVSDK lat p50 ms", "mavsdk_lat_p50_ms", ".2f", ""),
    ("MAVSDK/ours CPU", "ratio", ".2f", "x"),
    ("I/O floor CPU %", "floor_cpu_pct", ".1f", ""),
    ("MAVSDK/floor", "floor_ratio", ".2f", "x"),
)


def print_row(row: dict[str, Any]) -> None:
    print(" | ".join(_fmt(row[key], spec, suffix) for _, key, spec, suffix in COLUMNS), flush=True)
    for who, key in (
        ("GCS", "emitter_rate_ratio"),
        ("I/O floor", "floor_emitter_rate_ratio"),
        ("MAVSDK", "mavsdk_emitter_rate_ratio"),
    ):
        ratio = row[key]
        if ratio is not None and ratio < BEHIND:
            print(
                f"WARNING | N={row['n']} {row['streams']}: the emitter of the {who} run sent "
                f"{100 * ratio:.0f} % of the messages due: that run's load is understated",
                flush=True,
            )


def kernel_costs(n: int) -> dict[str, float]:
    """Median microseconds of one call of each compiled kernel of a formation tick, on the ring
    of ``n`` vehicles at its initial positions, timed alone in a tight loop (warm caches)."""
    mission = ring_mission(n)
    form = Formation(mission)
    setup = form.setup
    p = np.ascontiguousarray(mission.initial_positions.T)
    zero, active = np.zeros_like(p), np.ones(n, dtype=np.bool_)

    def adjacency() -> np.ndarray:
        return topology.adjacency(
            p, setup.links, setup.range_m, setup.adjacency_mode, setup.eta, active
        )

    a = adjacency()
    pd, vd, ad = desired_states(setup, 1.0)
    lim = setpoints.SafetyLimits.from_mission(mission.limits)
    g = mission.vehicle.gravity_mps2
    calls = {
        "adjacency": adjacency,
        "position law": lambda: law.position_law(p, zero, zero, pd, vd, ad, a, setup.law, zero),
        "spanning tree": lambda: topology.spanning_tree_root(a, active),
        "safety layer": lambda: setpoints.make_safe(zero, p, zero, active, g, lim),
        "Formation.commands": lambda: form.commands(1.0, p, zero, zero, active),
    }
    out = {}
    for name, call in calls.items():
        call()
        runs = []
        for _ in range(7):
            t0 = time.perf_counter()
            for _ in range(200):
                call()
            runs.append((time.perf_counter() - t0) / 200 * 1e6)
        out[name] = float(np.median(runs))
    return out


def print_kernels(sizes: list[int]) -> None:
    costs = {n: kernel_costs(n) for n in sizes}
    print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; us per call, median of 7 x 200")
    print("kernel | " + " | ".join(f"N={n}" for n in sizes))
    for name in costs[sizes[0]]:
        print(f"{name} | " + " | ".join(f"{costs[n][name]:.1f}" for n in sizes))


async def send_costs(n: int) -> dict[str, float]:
    """Median microseconds to send one tick's setpoints to ``n`` vehicles behind one address
    (a MAVLink router, the emulator's shared port) through the station's socket
    (gcs.mavlink.datagrams.DatagramSocket.send_frames): a sendto each, one sendmmsg, and
    segments (UDP GSO) (gcs.mavlink.sendmmsg), taking turns; the receiver is emptied between
    sends, untimed."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, datagrams.RECEIVE_BUFFER)
    tx = await datagrams.DatagramSocket.open(None, local=("127.0.0.1", 0))
    tx.pace(True)  # nothing comes back: no reader
    assert tx.sock is not None
    writer = tx.writer = sendmmsg.BurstWriter(tx.sock)
    batch = setpoints.hold("acceleration", list(range(1, n + 1)), 0, 0.5)
    data, ends = packer.frames(batch, [0] * n, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    target = rx.getsockname()
    # name: (sendmmsg's threshold, segments on)
    ways = {"sendto": (sys.maxsize, False), "sendmmsg": (1, False), "segments": (1, True)}
    runs: dict[str, list[float]] = {name: [] for name in ways}
    saved = sendmmsg.SEND_BURST, sendmmsg.SEGMENT_BURST
    try:
        for _ in range(300):
            for name, (burst, segmenting) in ways.items():
                sendmmsg.SEND_BURST = sendmmsg.SEGMENT_BURST = burst
                writer.segmenting = segmenting
                with contextlib.suppress(BlockingIOError):
                    while rx.recv(datagrams.MAX_DATAGRAM):
                        pass
                t0 = time.perf_counter()
                sent = tx.send_frames(data, ends, target)
                runs[name].append((time.perf_counter() - t0) * 1e6)
                assert sent == n, f"{name}: {sent} of {n} sent"
                assert writer.segmenting == segmenting, f"{name}: segments refused"
    finally:
        sendmmsg.SEND_BURST, sendmmsg.SEGMENT_BURST = saved
        tx.close()
        rx.close()
    return {name: float(np.median(times)) for name, times in runs.items()}


def print_sends(sizes: list[int]) -> None:
    costs = {n: asyncio.run(send_costs(n)) for n in sizes}
    print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; us per tick, median of 300")
    print("send | " + " | ".join(f"N={n}" for n in sizes))
    for name in costs[sizes[0]]:
        print(f"{name} | " + " | ".join(f"{costs[n][name]:.0f}" for n in sizes))


# The parts of the station's loop --parts times (class, method), the nested ones indented.
PARTS: dict[str, tuple[type, str]] = {
    "read the link (Station._read_paced)": (Station, "_read_paced"),
    "  decode and take (Link.received_datagrams)": (Link, "received_datagrams"),
    "control tick (Sequence.tick)": (Sequence, "tick"),
    "  formation law (Formation.commands)": (Formation, "commands"),
    "  safety layer (Guard.apply)": (setpoints.Guard, "apply"),
    "  encode, last check (Sequence._send)": (Sequence, "_send"),
    "send (Station._flush)": (Station, "_flush"),
    "log the tick (Recorder.record)": (Recorder, "record"),
}


def part_costs(n: int, seconds: float, streams: str) -> dict[str, float]:
    """Thread CPU microseconds per control tick of each part of the station's loop (:data:`PARTS`)
    in :func:`latency`'s run, as the live process spends it (cold caches after every sleep:
    more than the sans-I/O tick cost's tight loop), and that run's ``cpu_pct``. Each part is
    timed by a wrapper (about a microsecond a call of its own): the median call, times its
    calls a tick (the warm-up's and the connection's few calls do not weigh)."""
    times: dict[str, list[float]] = {label: [] for label in PARTS}
    originals = [(cls, name, getattr(cls, name)) for cls, name in PARTS.values()]

    def timed(label: str, method: Any) -> Any:
        def part(*args: Any, **kwargs: Any) -> Any:
            t0 = time.thread_time()
            try:
                return method(*args, **kwargs)
            finally:
                times[label].append(time.thread_time() - t0)

        return part

    for label, (cls, name) in PARTS.items():
        setattr(cls, name, timed(label, getattr(cls, name)))
    try:
        cpu = asyncio.run(latency(n, seconds, streams))["cpu_pct"]
    finally:
        for cls, name, method in originals:
            setattr(cls, name, method)
    ticks = max(len(times["control tick (Sequence.tick)"]), 1)
    per_tick = {
        label: float(np.median(t)) * 1e6 * len(t) / ticks if t else 0.0
        for label, t in times.items()
    }
    return per_tick | {"cpu_pct": cpu}


def print_parts(sizes: list[int], streams: list[str], seconds: float) -> None:
    costs = {(n, s): part_costs(n, seconds, s) for n in sizes for s in streams}
    print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; thread CPU us per tick")
    print("part | " + " | ".join(f"N={n} {s}" for n, s in costs))
    for label in [*PARTS, "cpu_pct"]:
        print(f"{label} | " + " | ".join(f"{c[label]:.0f}" for c in costs.values()))


def main() -> None:
    global STATE_RATE_HZ
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 64, 254])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--streams", nargs="+", choices=STREAM_SETS, default=list(STREAM_SETS))
    parser.add_argument("--json", type=Path, help="also write the rows here, a list of objects")
    parser.add_argument("--no-mavsdk", action="store_true", help="skip the MAVSDK loop")
    parser.add_argument(
        "--state-rate",
        type=float,
        default=STATE_RATE_HZ,
        metavar="HZ",
        help="LOCAL_POSITION_NED and ATTITUDE rate (gcs fly --state-rate): the control rate "
        "times 1, 2, 4, 5 or 10",
    )
    parser.add_argument(
        "--recvfrom",
        action="store_true",
        help="the station reads one recvfrom a datagram, never recvmmsg (to compare the two)",
    )
    parser.add_argument(
        "--kernels",
        action="store_true",
        help="only the compiled kernels of a formation tick, each timed alone (us per call)",
    )
    parser.add_argument(
        "--sends",
        action="store_true",
        help="only a tick's setpoints sent to one address: sendto each, sendmmsg, segments (us)",
    )
    parser.add_argument(
        "--parts",
        action="store_true",
        help="only the station's latency run, the thread CPU of each part of its loop a tick",
    )
    parser.add_argument("--emit", nargs=4, help=argparse.SUPPRESS)
    parser.add_argument("--mavsdk", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    STATE_RATE_HZ = args.state_rate
    if args.recvfrom:
        datagrams.BURST = sys.maxsize  # no read is ever a burst
    step = SLOTS * RATE_HZ / STATE_RATE_HZ
    if not (step >= 1 and step == round(step)):
        parser.error(f"--state-rate: {RATE_HZ:g} Hz times 1, 2, 4, 5 or 10 (the emitter's slots)")
    if args.emit:
        emit(int(args.emit[0]), int(args.emit[1]), float(args.emit[2]), args.emit[3])
        return
    if args.mavsdk:
        print(json.dumps(mavsdk_loop(args.mavsdk, args.seconds, args.streams[0])))
        return
    if any(not 1 <= n <= 254 for n in args.sizes):
        parser.error("--sizes: 1 to 254 vehicles (system ids 1..254; 255 is the GCS)")
    if args.kernels:
        print_kernels(args.sizes)
        return
    if args.sends:
        print_sends(args.sizes)
        return
    if args.parts:
        print_parts(args.sizes, args.streams, args.seconds)
        return
    print(
        f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; control rate {RATE_HZ:g} Hz, "
        f"states at {STATE_RATE_HZ:g} Hz; {args.seconds:g} s per run"
    )
    print(" | ".join(head for head, *_ in COLUMNS), flush=True)
    rows = []
    for n in args.sizes:
        for streams in args.streams:
            rows.append(measure(n, streams, args.seconds, not args.no_mavsdk))
            print_row(rows[-1])
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
