"""Compile every numba kernel that ``serve``, ``fly`` and ``study`` run, without opening a socket:
``python -m sim.warmup``. Images run it at build time (the Dockerfile) so that a fresh container
answers at once instead of compiling for tens of seconds while a ground station waits for its
first HEARTBEAT."""

from __future__ import annotations

import numpy as np

from gcs.bundled import missions_dir
from gcs.core import law
from gcs.core.formation import Formation
from gcs.core.mission import load_mission
from sim.emulator.fleet import EmulatedFleet, FleetOptions
from sim.study import runner as study


def main() -> None:
    mission = load_mission(missions_dir() / "tetrahedron.toml")
    EmulatedFleet(mission.initial_positions, mission.sysids(), FleetOptions(), 0.0).warm_up()
    n = mission.n
    for name in ("paper", "improved"):
        m = mission.with_law(name)
        study.run(m.with_duration(0.01))
        p = np.ascontiguousarray(m.initial_positions.T)
        Formation(m).commands(0.0, p, np.zeros_like(p), np.zeros_like(p), np.ones(n, bool))
    law.limit_thrust_vectors(np.zeros((3, n)), 9.81, 1.0, 19.6, 0.6, 0.3)  # the GCS safety layer


if __name__ == "__main__":
    main()
