"""The attitude law (Eqs. 24-36) cancels Eq. 4's coupling and leaves its error dynamics."""

import numpy as np

from sim.model.attitude import attitude_inputs, bandwidth_attitude_gains, paper_attitude_gains
from sim.model.dynamics import derivative, initial_state, paper_airframe

AF = paper_airframe()


def test_closed_loop_error_dynamics_are_the_designed_ones():
    rng = np.random.default_rng(1)
    n = 5
    x = initial_state(rng.normal(size=(n, 3)), rng.uniform(-0.5, 0.5, size=(n, 3)))
    x[9:12] = rng.normal(size=(3, n))
    eta_d, eta_d_dot, eta_d_ddot = (rng.uniform(-0.3, 0.3, size=(3, n)) for _ in range(3))
    omega_r = rng.normal(size=n) * 50
    for gains in (paper_attitude_gains(), bandwidth_attitude_gains(20.0, 0.9, 0.001, 0.05)):
        u = np.zeros((4, n))
        u[1:4] = attitude_inputs(x, eta_d, eta_d_dot, eta_d_ddot, AF, gains, omega_r)
        acc = derivative(x, u, AF, omega_r, np.zeros((3, n)))[9:12]
        e1 = x[6:9] - eta_d
        e1_dot = x[9:12] - eta_d_dot
        e2 = e1_dot + gains.k1[:, None] * e1
        sw = np.sign(e2) if gains.boundary == 0 else np.clip(e2 / gains.boundary, -1, 1)
        designed = (
            eta_d_ddot
            - gains.k0[:, None] * e1
            - gains.k1[:, None] * e1_dot
            - gains.k2[:, None] * sw
        )
        np.testing.assert_allclose(acc, designed, rtol=1e-9, atol=1e-9)


def test_yaw_error_is_wrapped():
    x = initial_state(np.zeros((1, 3)), np.array([[0.0, 0.0, np.pi - 0.01]]))
    target = np.array([[0.0], [0.0], [-np.pi + 0.01]])
    z = np.zeros((3, 1))
    u = attitude_inputs(x, target, z, z, AF, paper_attitude_gains(), np.zeros(1))
    # 0.02 rad short of the target the long way round: push positive yaw, gently
    assert u[2, 0] > 0 and abs(u[2, 0]) < 1e-3
