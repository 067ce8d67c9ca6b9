"""Target trajectories as typed kinds with parameters (never evaluated user text).

``HELIX``  x = cx + r sin(w t + phase), y = cy + r cos(w t + phase), z = z0 + climb t: the paper's
           target with r = 20 m, w = 0.1 rad/s, z0 = 4 m, climb = 0.2 m/s (Section 5).
``LINE``   p = p0 + velocity t.
``HOVER``  p = p0.

Parameters are packed in one float array so the compiled core can take them; ``pack`` and the
mission schema are the only producers.
"""

from __future__ import annotations

import numpy as np

from gcs.core.jit import jit

HELIX = 0
LINE = 1
HOVER = 2
KINDS = {"helix": HELIX, "line": LINE, "hover": HOVER}


@jit
def target_state(kind: int, prm: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration (each (3,)) of the target at time ``t``.

    HELIX prm = (cx, cy, r, w, phase, z0, climb); LINE and HOVER prm = (x0, y0, z0, vx, vy, vz).
    """
    p = np.zeros(3)
    v = np.zeros(3)
    acc = np.zeros(3)
    if kind == HELIX:
        cx, cy, r, w, phase, z0, climb = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
        s, c = np.sin(w * t + phase), np.cos(w * t + phase)
        p[0], p[1], p[2] = cx + r * s, cy + r * c, z0 + climb * t
        v[0], v[1], v[2] = r * w * c, -r * w * s, climb
        acc[0], acc[1] = -r * w * w * s, -r * w * w * c
    else:
        rate = 1.0 if kind == LINE else 0.0
        for k in range(3):
            p[k] = prm[k] + rate * prm[3 + k] * t
            v[k] = rate * prm[3 + k]
    return p, v, acc
