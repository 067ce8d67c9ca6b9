"""Compile every numba kernel that ``serve``, ``fly`` and ``study`` run, without opening a socket:
``python -m sim.warmup``. Images run it at build time (the Dockerfile) so that a fresh container
answers at once instead of compiling for tens of seconds while a ground station waits for its
first HEARTBEAT."""

from __future__ import annotations

from gcs.bundled import missions_dir
from gcs.core.mission import load_mission
from gcs.fleet import Fleet
from gcs.mavlink import fastcodec, packer
from gcs.mavlink.burst import Burst
from gcs.sequence import Sequence
from sim.emulator.fleet import EmulatedFleet, FleetOptions
from sim.study import runner as study


def main() -> None:
    mission = load_mission(missions_dir() / "tetrahedron.toml")
    EmulatedFleet(mission.initial_positions, mission.sysids(), FleetOptions(), 0.0).warm_up()
    # The links' (serve's and fly's): without them a fresh container still compiled for 9 s
    # before serving 254 vehicles over one port.
    fastcodec.warm_up()
    Burst.warm_up()
    packer.warm_up()
    for name in ("paper", "improved"):
        m = mission.with_law(name)
        study.run(m.with_duration(0.01))
        # fly's control tick: the law, the safety layer, the inversion, the state table
        Sequence.for_mission(m, Fleet(m.n, m.sysids(), m.initial_positions)).warm_up()


if __name__ == "__main__":
    main()
