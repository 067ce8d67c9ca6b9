"""The position law (Eqs. 6-19) and the desired angles (Eqs. 20-23), worked by hand."""

import numpy as np
import pytest

from gcs.core import formation, law
from gcs.core.formation import law_params
from gcs.core.mission import load_mission

RNG = np.random.default_rng(7)


def _rot_e3(phi, theta, psi):
    """Body z axis in the world: the U_x, U_y, cos(phi)cos(theta) of Eq. 4."""
    return np.stack(
        [
            np.cos(phi) * np.sin(theta) * np.cos(psi) + np.sin(phi) * np.sin(psi),
            np.cos(phi) * np.sin(theta) * np.sin(psi) - np.sin(phi) * np.cos(psi),
            np.cos(phi) * np.cos(theta),
        ]
    )


def test_thrust_inversion_round_trips():
    n = 200
    f = RNG.normal(size=(3, n))
    f[2] = np.abs(f[2]) + 0.2  # thrust with an upward component
    psi = RNG.uniform(-np.pi, np.pi, size=n)  # including psi = +-pi/2 where Eq. 21 is singular
    phi, theta = law.thrust_to_attitude(f, psi)
    np.testing.assert_allclose(_rot_e3(phi, theta, psi), f / np.linalg.norm(f, axis=0), atol=1e-12)


def test_thrust_inversion_matches_eqs_20_21_at_the_papers_yaw():
    psi = np.full(50, 0.7854)
    f = RNG.normal(scale=0.3, size=(3, 50))
    f[2] = 1.0
    b = f / np.linalg.norm(f, axis=0)
    phi, theta = law.thrust_to_attitude(f, psi)
    phi_20 = np.arcsin(b[0] * np.sin(psi) - b[1] * np.cos(psi))
    theta_21 = np.arcsin(
        b[0] / (np.cos(phi_20) * np.cos(psi))
        - np.sin(psi) * np.sin(phi_20) / (np.cos(phi_20) * np.cos(psi))
    )
    np.testing.assert_allclose(phi, phi_20, atol=1e-12)
    np.testing.assert_allclose(theta, theta_21, atol=1e-9)


def test_signed_coupling_is_the_laplacian_of_the_errors():
    n = 6
    p, v, pd, vd = (RNG.normal(size=(3, n)) for _ in range(4))
    a = RNG.uniform(size=(n, n)) * (RNG.uniform(size=(n, n)) > 0.4)
    np.fill_diagonal(a, 0)
    c, cd, degree = law.coupling(p, v, pd, vd, a, False)
    np.testing.assert_array_equal(degree, [sum(row) for row in a.tolist()])  # Eq. 2
    lap = np.diag(a.sum(1)) - a
    np.testing.assert_allclose(c, (p - pd) @ lap.T, atol=1e-12)
    np.testing.assert_allclose(cd, (v - vd) @ lap.T, atol=1e-12)


def test_the_coupling_skips_the_zeros_of_a_to_the_bit():
    """The sums over every j, zeros included, in the same order (plain Python floats, IEEE
    doubles as compiled): the same bits as the sums that skip a_ij = 0."""
    n = 9
    p, v, pd, vd = (RNG.normal(size=(3, n)) for _ in range(4))
    a = RNG.uniform(size=(n, n)) * (RNG.uniform(size=(n, n)) > 0.7)
    c, cd, degree = law.coupling(p, v, pd, vd, a, False)
    e, ed = (p - pd).tolist(), (v - vd).tolist()
    for i in range(n):
        d, s, sd = 0.0, [0.0] * 3, [0.0] * 3
        for j in range(n):
            d += a[i, j]
            for k in range(3):
                s[k] += a[i, j] * e[k][j]
                sd[k] += a[i, j] * ed[k][j]
        assert degree[i] == d
        assert c[:, i].tolist() == [d * e[k][i] - s[k] for k in range(3)]
        assert cd[:, i].tolist() == [d * ed[k][i] - sd[k] for k in range(3)]


def test_literal_coupling_uses_the_absolute_value_of_eq_11():
    p = np.array([[0.0, 3.0], [0.0, 0.0], [0.0, 0.0]])
    pd = np.array([[0.0, 2.0], [0.0, 0.0], [0.0, 0.0]])  # delta_01 = -2 along x
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    z = np.zeros((3, 2))
    c_abs, _, degree = law.coupling(p, z, pd, z, a, True)
    c_signed, _, _ = law.coupling(p, z, pd, z, a, False)
    assert degree.tolist() == [1.0, 0.0]
    assert c_abs[0, 0] == pytest.approx(abs(0 - 3) - (0 - 2))  # 5: pushes the wrong way
    assert c_signed[0, 0] == pytest.approx((0 - 3) - (0 - 2))  # -1


def _params(variant):
    m = load_mission("missions/tetrahedron.toml").with_law(variant)
    return law_params(m)


def test_paper_law_is_eq_13_by_hand():
    prm = _params("paper")
    p = np.array([[1.0], [2.0], [3.0]])
    v = np.array([[0.5], [0.0], [-0.5]])
    pd, vd, ad = np.zeros((3, 1)), np.array([[0.0], [0.0], [0.2]]), np.zeros((3, 1))
    eta = np.array([[0.1], [0.05], [0.3]])
    acc, u1, eta_d = law.position_law(p, v, eta, pd, vd, ad, np.zeros((1, 1)), prm, 0 * p)
    e1, e1d = p - pd, v - vd
    e_hat = e1d + 2 * e1 + e1  # Eq. 12 with Eq. 7 and 9, no neighbours
    expected = -e1d + (ad - 2 * e1d) - 2 * np.sign(e_hat)
    np.testing.assert_allclose(acc, expected)
    assert u1[0] == pytest.approx(prm.m * (expected[2, 0] + prm.g) / (np.cos(0.1) * np.cos(0.05)))
    assert eta_d[2, 0] == pytest.approx(0.7854)


def test_improved_law_respects_tilt_and_thrust_limits():
    prm = _params("improved")
    n = 100
    p = RNG.normal(scale=30, size=(3, n))
    v = RNG.normal(scale=10, size=(3, n))
    eta = np.zeros((3, n))
    z = np.zeros((3, n))
    _, u1, eta_d = law.position_law(p, v, eta, z, z, z, np.zeros((n, n)), prm, z)
    tilt = np.arccos(np.cos(eta_d[0]) * np.cos(eta_d[1]))
    assert np.all(tilt <= prm.tilt_max + 1e-9)
    assert np.all(u1 <= prm.thrust_max + 1e-9) and np.all(u1 >= prm.thrust_min - 1e-9)


def test_sqrt_surface_is_continuous_and_monotone():
    xi = np.linspace(-20, 20, 4001)
    f, fp = np.array([law.sqrt_surface(x, 1.5) for x in xi]).T
    assert np.all(np.diff(f) > 0)
    np.testing.assert_allclose(np.gradient(f, xi)[1:-1], fp[1:-1], rtol=2e-2)


def test_the_sample_steps_are_the_array_operations() -> None:
    """formation.sample_steps against numpy's expressions it replaced, on samples that are new,
    repeated, missing (NaN), infinite, from a clock that went backwards, ahead of ``now``,
    and with ``now`` unknown (NaN): the observers' steps and the states' ages identical."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 20))
        last = rng.choice([np.nan, 0.0, 1.0, 2.0], n) + rng.uniform(0.0, 0.05, n)
        sampled = last + rng.choice([0.0, 0.02, -0.5, 0.3], n)
        odd = rng.random(n) < 0.2
        sampled[odd] = rng.choice([np.nan, np.inf, -np.inf], int(odd.sum()))
        now = float(rng.choice([np.nan, 2.0, 0.5]))
        dt, age = formation.sample_steps(sampled, last, now)
        want_dt = np.where(np.isfinite(sampled - last), sampled - last, 0.0)
        want_dt = np.where(want_dt < 0.0, np.inf, want_dt)
        want_age = (
            np.zeros(n)
            if np.isnan(now)
            else np.clip(np.nan_to_num(now - sampled), 0.0, formation.MAX_EXTRAPOLATION_S)
        )
        np.testing.assert_array_equal(dt, want_dt)
        np.testing.assert_array_equal(age, want_age)
