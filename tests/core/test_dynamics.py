"""Eq. 4 and RK4 against closed-form cases."""

import numpy as np
import pytest

from sim.model.dynamics import derivative, initial_state, paper_airframe, rk4_step

AF = paper_airframe()


def _zeros(n):
    return np.zeros(n), np.zeros((3, n))


def test_free_fall_is_exact_for_rk4():
    x = initial_state(np.array([[1.0, 2.0, 10.0]]), np.zeros((1, 3)))
    x[5] = 1.5  # climbing at 1.5 m/s
    w, ext = _zeros(1)
    dt = 0.1
    y = rk4_step(x, np.zeros((4, 1)), AF, dt, w, ext)
    # RK4 integrates a quadratic trajectory exactly
    assert y[2, 0] == pytest.approx(10.0 + 1.5 * dt - 0.5 * AF.g * dt**2, abs=1e-12)
    assert y[5, 0] == pytest.approx(1.5 - AF.g * dt, abs=1e-12)


def test_hover_thrust_balances_gravity_at_any_yaw():
    x = initial_state(np.zeros((2, 3)), np.array([[0, 0, 0.0], [0, 0, 1.2]]))
    u = np.zeros((4, 2))
    u[0] = AF.m * AF.g
    d = derivative(x, u, AF, *_zeros(2))
    np.testing.assert_allclose(d[3:6], 0.0, atol=1e-12)


def test_tilted_thrust_direction_is_ux_uy_of_eq_4():
    phi, theta, psi = 0.1, -0.2, 0.785
    x = initial_state(np.zeros((1, 3)), np.array([[phi, theta, psi]]))
    u = np.zeros((4, 1))
    u[0] = 3.0
    d = derivative(x, u, AF, *_zeros(1))
    ux = np.cos(phi) * np.sin(theta) * np.cos(psi) + np.sin(phi) * np.sin(psi)
    uy = np.cos(phi) * np.sin(theta) * np.sin(psi) - np.sin(phi) * np.cos(psi)
    assert d[3, 0] == pytest.approx(ux * 3.0 / AF.m)
    assert d[4, 0] == pytest.approx(uy * 3.0 / AF.m)
    assert d[5, 0] == pytest.approx(np.cos(phi) * np.cos(theta) * 3.0 / AF.m - AF.g)


def test_constant_roll_input_gives_quadratic_roll():
    x = initial_state(np.zeros((1, 3)), np.zeros((1, 3)))
    u = np.zeros((4, 1))
    u[1] = 0.01
    dt = 0.05
    y = rk4_step(x, u, AF, dt, *_zeros(1))
    assert y[6, 0] == pytest.approx(0.5 * AF.l / AF.ix * 0.01 * dt**2, rel=1e-12)


def test_gyroscopic_terms():
    x = initial_state(np.zeros((1, 3)), np.zeros((1, 3)))
    x[9:12, 0] = [0.3, -0.4, 0.5]
    w = np.array([100.0])
    d = derivative(x, np.zeros((4, 1)), AF, w, np.zeros((3, 1)))
    assert d[9, 0] == pytest.approx(
        -0.4 * 0.5 * (AF.iy - AF.iz) / AF.ix - AF.jr / AF.ix * -0.4 * 100
    )
    assert d[10, 0] == pytest.approx(
        0.3 * 0.5 * (AF.iz - AF.ix) / AF.iy + AF.jr / AF.iy * 0.3 * 100
    )
    assert d[11, 0] == pytest.approx(0.3 * -0.4 * (AF.ix - AF.iy) / AF.iz)
