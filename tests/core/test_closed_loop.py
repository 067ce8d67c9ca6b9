"""Closed-loop behaviour of the three laws on the paper's three formations, checked numerically."""

import numpy as np
import pytest

from gcs.mission import load_mission
from sim import metrics, study

MISSIONS = ["tetrahedron", "octahedron", "cube"]
ADJACENCY = ["constant", "weighted"]


def _run(name, law, adjacency, duration):
    m = load_mission(f"missions/{name}.toml").with_law(law).with_adjacency(adjacency)
    return study.run(m.with_duration(duration))


@pytest.mark.parametrize("adjacency", ADJACENCY)
@pytest.mark.parametrize("name", MISSIONS)
def test_paper_law_converges_below_1cm_by_50s(name, adjacency):
    r = _run(name, "paper", adjacency, 50.0)
    assert r.diverged_at_s is None
    final = np.linalg.norm(r.pos_err[-1], axis=0)
    assert np.all(final < 0.01), final


@pytest.mark.parametrize("adjacency", ADJACENCY)
@pytest.mark.parametrize("name", MISSIONS)
def test_literal_law_never_closes_x_y(name, adjacency):
    """Eqs. 20-23 as printed steer by the velocity error only: no x, y position feedback."""
    r = _run(name, "literal", adjacency, 50.0)
    xy_final = np.linalg.norm(r.pos_err[-1, :2], axis=0)
    assert np.all(xy_final > 0.5), xy_final
    # ... while the z channel, which keeps Eq. 13's sgn(e_hat), still acts
    assert np.median(np.abs(r.pos_err[-1, 2])) < np.median(np.abs(r.pos_err[0, 2]))


@pytest.mark.parametrize("adjacency", ADJACENCY)
@pytest.mark.parametrize("name", MISSIONS)
def test_improved_law_settles_within_5s_without_chatter(name, adjacency):
    r = _run(name, "improved", adjacency, 25.0)
    t = r.trace.t
    settle = metrics.settling_times(t, r.pos_err, metrics.POSITION_BAND_M)
    assert np.nanmax(settle) <= 5.0 and not np.isnan(settle).any(), settle
    assert np.all(metrics.rmse(r.att_err, t >= 10.0) < 0.02)
    # no chatter: after 10 s the desired angles move smoothly, step to step
    late = r.trace.eta_d[t >= 10.0]
    assert np.abs(np.diff(late[:, :2], axis=0)).max() < 1e-3
    # the tilt and thrust limits held throughout
    tilt = np.arccos(np.cos(r.trace.eta[:, 0]) * np.cos(r.trace.eta[:, 1]))
    assert tilt.max() <= np.radians(35.0) + 0.02


def test_paper_law_chatters_where_improved_does_not():
    paper = _run("tetrahedron", "paper", "constant", 25.0)
    late = paper.trace.eta_d[paper.trace.t >= 10.0]
    assert np.abs(np.diff(late[:, :2], axis=0)).max() > 0.05
