"""Closed-loop behaviour of the three laws on the paper's three formations, checked numerically."""

import numpy as np
import pytest

from gcs.core import metrics
from gcs.core.mission import load_mission
from sim.study import runner as study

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


def _with_reading(name, adjacency, key, value):
    m = load_mission(f"missions/{name}.toml").with_law("paper")
    m = m.with_adjacency(adjacency).with_duration(50.0)
    readings = m.control.readings.model_copy(update={key: value})
    return study.run(
        m.model_copy(update={"control": m.control.model_copy(update={"readings": readings})})
    )


@pytest.mark.parametrize("name", MISSIONS)
def test_absolute_eq11_alone_settles_on_a_wrong_equilibrium(name):
    """|z_i - z_j| couples pairs with a negative desired displacement the wrong way: with
    constant weights the formation stops metres off; Eq. 37's small weights shrink the bias."""
    constant = _with_reading(name, "constant", "eq11", "absolute")
    weighted = _with_reading(name, "weighted", "eq11", "absolute")
    final_c = np.linalg.norm(constant.pos_err[-1], axis=0).max()
    final_w = np.linalg.norm(weighted.pos_err[-1], axis=0).max()
    assert final_c > 1.0
    assert 0.01 < final_w < final_c


@pytest.mark.parametrize("name", MISSIONS)
def test_printed_eq21_is_harmless_at_the_papers_yaw(name):
    r = _with_reading(name, "weighted", "eq21", "printed")
    assert np.linalg.norm(r.pos_err[-1], axis=0).max() < 0.01


@pytest.mark.parametrize("name", MISSIONS)
def test_sgn_of_e_dot_in_eqs_18_19_loses_x_y(name):
    r = _with_reading(name, "weighted", "eq18_19_switch", "e_dot")
    assert np.linalg.norm(r.pos_err[-1, :2], axis=0).min() > 0.5


@pytest.mark.parametrize("name", MISSIONS)
def test_eq22_with_the_virtual_velocity_closes_x_y_with_a_bias(name):
    """Read Eqs. 22-23's x_d_dot as Eq. 9's virtual velocity and x, y do converge, to a steady
    offset: the helix's centripetal acceleration has no feed-forward on that path."""
    r = _with_reading(name, "weighted", "eq22_23_input", "virtual_velocity_error")
    final = np.linalg.norm(r.pos_err[-1], axis=0)
    assert np.all((final > 0.05) & (final < 0.15)), final


def _pos_rmse(name, law, **options):
    m = load_mission(f"missions/{name}.toml").with_law(law)
    return metrics.rmse(study.run(m, **options).pos_err)


@pytest.mark.parametrize("law", ["paper", "improved"])
def test_law_sampled_at_50hz_moves_the_rmse_by_under_2_percent(law):
    """The ground station's 50 Hz with the law held in between, against every 1 ms step."""
    every_step = _pos_rmse("cube", law)
    assert np.array_equal(_pos_rmse("cube", law, control_rate_hz=1000.0), every_step)
    ratio = _pos_rmse("cube", law, control_rate_hz=50.0) / every_step
    assert np.all(np.abs(ratio - 1.0) < 0.02), ratio
    assert np.any(ratio != 1.0)


def test_fast_attitude_loop_shortens_the_paper_laws_transient():
    """Same position law, the idealised 20 rad/s attitude loop (``sim serve --ideal``'s) instead
    of the paper's double pole at -1: the vehicles that start farthest off lose less ground
    (docs/study.md, "The attitude loop"), none does much worse; for the improved law (25 vs
    20 rad/s) it barely matters."""
    ratio = _pos_rmse("cube", "paper", attitude_loop="ideal") / _pos_rmse("cube", "paper")
    assert ratio.min() < 0.5 and ratio.max() < 1.1, ratio
    ratio = _pos_rmse("cube", "improved", attitude_loop="ideal") / _pos_rmse("cube", "improved")
    assert np.all((ratio > 0.99) & (ratio < 1.1)), ratio


def test_px4_conditions_cost_the_paper_law_metres_and_the_improved_law_centimetres():
    """What flight sees (drag, PX4's attitude lag, estimate errors, 50 Hz): the paper law's
    switching gain of 2 m/s^2 cannot carry the helix's 2 m/s^2 of drag and it holds metres off;
    the improved law's disturbance observer keeps it within 0.1 m of its estimate."""
    m = load_mission("missions/cube.toml").with_adjacency("constant")
    paper = study.run(m.with_law("paper"), conditions="px4").summary()["uavs"]
    improved = study.run(m, conditions="px4").summary()["uavs"]
    assert max(u["seen_pos_rmse_after_10s_m"] for u in paper) > 0.5
    assert max(u["seen_pos_rmse_after_10s_m"] for u in improved) < 0.1
    assert max(u["final_mean_seen_pos_err_m"] for u in improved) < 0.1
