"""Emulator benchmark: ``python bench/emulator.py`` prints its figures.

* vehicles sustained in real time on one core, with PX4's default streams and with streams
  trimmed to HEARTBEAT + LOCAL_POSITION_NED + ATTITUDE at 50 Hz: the fleet is ticked flat out
  and every packet is encoded and sent over a real UDP socket to 127.0.0.1 (a sink port nobody
  reads); "sustained" = emulator seconds per CPU second >= 1;
* the real-time factor of 8 vehicles with default streams, flat out (``--speed max``);
* memory per vehicle (RSS growth per added vehicle).

Run ``python bench/emulator.py`` (or ``python -m bench.emulator``) from the repository root.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
import time
import tracemalloc

# Run as a script, bench/ would shadow the packages with its own gcs.py: keep the repo's.
if __package__ in (None, "") and sys.path and sys.path[0] == os.path.dirname(__file__):
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sim.fleet import Fleet, FleetOptions

TRIMMED = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.02,
    mav.MAVLINK_MSG_ID_ATTITUDE: 0.02,
}


MAX_VEHICLES = 254  # MAVLink system ids 1..254 (255 is the ground station's)


def _fleet(n: int, trimmed: bool) -> Fleet:
    positions = np.zeros((n, 3))
    positions[:, 0] = 5.0 * np.arange(n)
    fleet = Fleet(positions, list(range(1, n + 1)), FleetOptions(), time.time())
    fleet.warm_up()
    if trimmed:
        for face in fleet.faces:
            for msgid in list(face._interval):
                face.set_message_interval(0.0, msgid, -1)
            for msgid, period in TRIMMED.items():
                face.set_message_interval(0.0, msgid, period * 1e6)
    return fleet


def realtime_factor(n: int, trimmed: bool, seconds: float = 3.0) -> float:
    """Emulator seconds per CPU second for ``n`` vehicles, packets sent over UDP."""
    fleet = _fleet(n, trimmed)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = ("127.0.0.1", 9)  # discard port: nobody listens, the kernel drops it
    for _ in range(20):
        fleet.tick()
    start = time.process_time()
    t0 = fleet.t
    while fleet.t - t0 < seconds:
        for _i, data in fleet.tick():
            with contextlib.suppress(OSError):  # ICMP unreachable on a later send: expected
                sink.sendto(data, target)
    cpu = time.process_time() - start
    sink.close()
    return (fleet.t - t0) / cpu


def max_realtime_vehicles(trimmed: bool, start: int) -> int:
    """Largest n (doubling then bisecting) with a real-time factor >= 1."""
    lo, hi = 0, start
    while realtime_factor(hi, trimmed, 2.0) >= 1.0:
        if hi == MAX_VEHICLES:
            return hi
        lo, hi = hi, min(hi * 2, MAX_VEHICLES)
    while hi - lo > max(1, lo // 16):
        mid = (lo + hi) // 2
        if realtime_factor(mid, trimmed, 2.0) >= 1.0:
            lo = mid
        else:
            hi = mid
    return lo


def memory_per_vehicle_kib() -> float:
    """Python + numpy allocations (tracemalloc) per vehicle, from a 1- and a 201-vehicle fleet."""
    tracemalloc.start()
    small = _fleet(1, False)
    small.tick()
    one = tracemalloc.get_traced_memory()[0]
    big = _fleet(201, False)
    big.tick()
    both = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    del small, big
    return (both - 2 * one) / 200 / 1024  # (201-fleet minus a 1-fleet) / 200


def main() -> None:
    print("emulator benchmark (one core, packets encoded and sent over UDP to 127.0.0.1)")
    n_default = max_realtime_vehicles(False, 8)
    print(f"vehicles in real time, PX4 default streams:          {n_default}")
    n_trim = max_realtime_vehicles(True, 64)
    print(f"vehicles in real time, HEARTBEAT+LPN+ATTITUDE 50 Hz: {n_trim}")
    print(f"real-time factor, 8 vehicles, default streams, max:  {realtime_factor(8, False):.1f}x")
    print(
        f"memory per vehicle:                                  {memory_per_vehicle_kib():.0f} KiB"
    )


if __name__ == "__main__":
    main()
