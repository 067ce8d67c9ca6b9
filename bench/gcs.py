"""Cost of the ground station's control loop: ``python bench/gcs.py [--sizes 8 64 254]``.

MAVLink system ids are 1..255 and 255 is this GCS, so 254 vehicles stand in for "256".

For N vehicles on a ring graph (every vehicle in range), all commanded in the formation phase:

1. **tick cost** (sans-I/O, no sockets): decoding one LOCAL_POSITION_NED + ATTITUDE datagram per
   vehicle, then one control tick (fleet state, formation law, safety layer, one
   SET_POSITION_TARGET_LOCAL_NED per vehicle encoded to MAVLink 2 bytes);
2. **end-to-end latency** over real UDP on 127.0.0.1: an emitter process sends every vehicle's
   LOCAL_POSITION_NED and ATTITUDE at 50 Hz through one socket (vehicles told apart by system id,
   as behind a MAVLink router); the GCS runs its 50 Hz schedule on absolute deadlines; latency is
   from a state's arrival to the send of the setpoint computed from it (p50 / p99: the wait for
   the next tick, up to one period since emitter and schedule are not phase-locked, plus the
   tick), and the GCS process's CPU time per vehicle;
3. **the same loop the MAVSDK way** (MAVSDK 4.1 in-process: one System per vehicle, telemetry
   callbacks, Offboard.set_acceleration_ned per vehicle, the same formation law), in its own
   process against the same emitter: CPU (all its threads) and latency, and the CPU ratio.

Numbers vary with the load on the machine; quote them with the core count.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gcs.core.formation import Formation  # noqa: E402
from gcs.core.mission import Mission, load_mission, parse_mission  # noqa: E402
from gcs.fleet import Fleet  # noqa: E402
from gcs.mavlink.codec import PeerCodec  # noqa: E402
from gcs.mavlink.link import Link  # noqa: E402
from gcs.mavlink.urls import parse_url  # noqa: E402
from gcs.sequence import Phase, Sequence  # noqa: E402

RATE_HZ = 50.0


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
    return parse_mission(data, f"ring-{n}")


def flying_sequence(mission: Mission) -> Sequence:
    """A sequence already in the formation phase with every vehicle commanded."""
    fleet = Fleet(mission.n, mission.sysids(), mission.initial_positions)
    fleet.place(use_geodetic=False)
    seq = Sequence.for_mission(mission.with_duration(86400.0), fleet)  # the longest allowed
    seq.phase, seq.phase_since, seq.formation_t0 = Phase.FORMATION, 0.0, 0.0
    for vehicle in fleet.vehicles:
        vehicle.commanded = True
    return seq


def heartbeat_packets(mission: Mission) -> list[bytes]:
    """One PX4-like HEARTBEAT per vehicle (MAVSDK discovers autopilots by them)."""
    out = []
    for sysid in mission.sysids():
        mav = mavlink.MAVLink(None, sysid, 1)
        hb = mavlink.MAVLink_heartbeat_message(2, 12, 0x91, 6 << 16, 4, 3)
        out.append(bytes(hb.pack(mav)))
    return out


def state_packets(mission: Mission, t_ms: int) -> list[bytes]:
    """One LOCAL_POSITION_NED and one ATTITUDE datagram per vehicle (MAVLink 2 bytes)."""
    out = []
    for sysid, p in zip(mission.sysids(), mission.initial_positions, strict=True):
        mav = mavlink.MAVLink(None, sysid, 1)
        lpn = mavlink.MAVLink_local_position_ned_message(t_ms, 0.0, 0.0, -p[2], 0.0, 0.0, 0.0)
        att = mavlink.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        out += [bytes(lpn.pack(mav)), bytes(att.pack(mav))]
    return out


def tick_cost(n: int, ticks: int) -> dict[str, float]:
    """Median microseconds per tick: decoding the states, and the control tick itself."""
    mission = ring_mission(n)
    seq = flying_sequence(mission)
    codec, out_codec = PeerCodec(255, 190), PeerCodec(255, 190)
    packets = state_packets(mission, 0)
    decode_us, tick_us = [], []
    for k in range(ticks + 5):
        now = k / RATE_HZ
        t0 = time.perf_counter()
        for data in packets:
            for msg in codec.decode(data)[0]:
                seq.fleet.by_sysid[msg.get_srcSystem()].handle(msg, now)
        t1 = time.perf_counter()
        seq.tick(now)
        for vehicle in seq.fleet.vehicles:
            for msg in vehicle.drain()[0]:
                out_codec.encode(msg)
        t2 = time.perf_counter()
        if k >= 5:  # after the first ticks (numba compilation, caches)
            decode_us.append((t1 - t0) * 1e6)
            tick_us.append((t2 - t1) * 1e6)
    return {"decode_us": float(np.median(decode_us)), "tick_us": float(np.median(tick_us))}


def emit(n: int, port: int, seconds: float) -> None:
    """The emitter process: every vehicle's state at 50 Hz to 127.0.0.1:port, one socket."""
    mission = ring_mission(n)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.monotonic()
    k = 0
    while (now := time.monotonic() - t0) < seconds:
        beat = heartbeat_packets(mission) if k % int(RATE_HZ) == 0 else []
        for data in beat + state_packets(mission, int(now * 1000)):
            s.sendto(data, ("127.0.0.1", port))
        k += 1
        time.sleep(max(0.0, t0 + k / RATE_HZ - time.monotonic()))


async def latency(n: int, seconds: float) -> dict[str, float]:
    """Arrival -> setpoint-sent latency (ms) and GCS CPU per vehicle (% of one core) at 50 Hz."""
    mission = ring_mission(n)
    seq = flying_sequence(mission)
    arrived: dict[int, float] = {}
    lat_ms: list[float] = []
    t_start = time.monotonic()

    def on_message(link: Link, msg: mavlink.MAVLink_message, addr: tuple[str, int]) -> None:
        vehicle = seq.fleet.by_sysid.get(msg.get_srcSystem())
        if vehicle is not None:
            now = time.monotonic()
            vehicle.handle(msg, now - t_start)
            if msg.get_type() == "LOCAL_POSITION_NED":
                arrived[vehicle.sysid] = now

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    link = await Link(parse_url(f"udpin://127.0.0.1:{port}"), on_message).open()
    proc = subprocess.Popen(
        [sys.executable, __file__, "--emit", str(n), str(port), str(seconds + 1.0)]
    )
    await asyncio.sleep(1.0)  # let the emitter start; measurement starts after
    cpu0, wall0, k = time.process_time(), time.monotonic(), 0
    while time.monotonic() - wall0 < seconds:
        k += 1
        await asyncio.sleep(max(0.0, wall0 + k / RATE_HZ - time.monotonic()))
        seq.tick(time.monotonic() - t_start)
        for vehicle in seq.fleet.vehicles:
            for msg in vehicle.drain()[0]:
                link.send(msg, addr=("127.0.0.1", 9))  # discard port: we time the send only
            t_sent = time.monotonic()
            t_arr = arrived.pop(vehicle.sysid, None)
            if t_arr is not None:
                lat_ms.append((t_sent - t_arr) * 1e3)
    cpu = (time.process_time() - cpu0) / (time.monotonic() - wall0)
    link.close()
    proc.wait()
    return {
        "latency_p50_ms": float(np.percentile(lat_ms, 50)),
        "latency_p99_ms": float(np.percentile(lat_ms, 99)),
        "cpu_pct_per_vehicle": 100.0 * cpu / n,
        "cpu_pct_total": 100.0 * cpu,
    }


def mavsdk_loop(n: int, seconds: float) -> dict[str, float]:
    """The same 50 Hz loop the way a MAVSDK user writes it: one System per vehicle, telemetry
    callbacks, Offboard.set_acceleration_ned per vehicle (MAVSDK 4, in-process C++ library)."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.offboard import AccelerationNed, Offboard
    from mavsdk.plugins.telemetry import Telemetry

    mission = ring_mission(n)
    formation = Formation(mission)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    proc = subprocess.Popen(
        [sys.executable, __file__, "--emit", str(n), str(port), str(seconds + 25.0)]
    )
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
    cpu0, wall0, k = time.process_time(), time.monotonic(), 0
    while time.monotonic() - wall0 < seconds:
        k += 1
        time.sleep(max(0.0, wall0 + k / RATE_HZ - time.monotonic()))
        cmd = formation.commands(k / RATE_HZ, p, v, eta, active)
        for j, off in enumerate(offboard):
            a = cmd.accel[:, j]
            off.set_acceleration_ned(AccelerationNed(float(a[1]), float(a[0]), float(-a[2])))
            t_arr = arrived.pop(j, None)
            if t_arr is not None:
                lat_ms.append((time.monotonic() - t_arr) * 1e3)
    cpu = (time.process_time() - cpu0) / (time.monotonic() - wall0)
    proc.kill()
    proc.wait()
    return {
        "systems": float(len(systems)),
        "latency_p50_ms": float(np.percentile(lat_ms, 50)) if lat_ms else float("nan"),
        "latency_p99_ms": float(np.percentile(lat_ms, 99)) if lat_ms else float("nan"),
        "cpu_pct_per_vehicle": 100.0 * cpu / n,
        "cpu_pct_total": 100.0 * cpu,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 64, 254])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--emit", nargs=3, help=argparse.SUPPRESS)
    parser.add_argument("--mavsdk", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.emit:
        emit(int(args.emit[0]), int(args.emit[1]), float(args.emit[2]))
        return
    if args.mavsdk:
        print(json.dumps(mavsdk_loop(args.mavsdk, args.seconds)))
        return
    print(f"{os.cpu_count()} cores; control rate {RATE_HZ:g} Hz")
    head = ["N", "decode us", "tick us", "us/veh", "lat p50 ms", "lat p99 ms", "CPU %/veh"]
    head += ["CPU % all", "MAVSDK CPU % all", "MAVSDK lat p50 ms", "MAVSDK/ours CPU"]
    print(" | ".join(head))
    for n in args.sizes:
        cost = tick_cost(n, 200)
        lat = asyncio.run(latency(n, args.seconds))
        per = (cost["decode_us"] + cost["tick_us"]) / n
        mav = mavsdk_in_subprocess(n, args.seconds)
        row = [f"{n}", f"{cost['decode_us']:.0f}", f"{cost['tick_us']:.0f}", f"{per:.1f}"]
        row += [f"{lat['latency_p50_ms']:.2f}", f"{lat['latency_p99_ms']:.2f}"]
        row += [f"{lat['cpu_pct_per_vehicle']:.2f}", f"{lat['cpu_pct_total']:.1f}"]
        if mav is None:
            row += ["-", "-", "-"]
        else:
            ratio = mav["cpu_pct_total"] / max(lat["cpu_pct_total"], 1e-9)
            row += [f"{mav['cpu_pct_total']:.1f}", f"{mav['latency_p50_ms']:.2f}", f"{ratio:.1f}x"]
        print(" | ".join(row), flush=True)


def mavsdk_in_subprocess(n: int, seconds: float) -> dict[str, float] | None:
    """:func:`mavsdk_loop` in its own process (its threads and CPU time apart from ours)."""
    try:
        out = subprocess.run(
            [sys.executable, __file__, "--mavsdk", str(n), "--seconds", str(seconds)],
            capture_output=True,
            text=True,
            timeout=seconds + 90.0,
        )
        result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, ValueError, IndexError):
        return None
    return result if result.get("systems") == n else None


if __name__ == "__main__":
    main()
