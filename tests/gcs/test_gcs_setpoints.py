"""Safety layer and setpoint encoding, checked against hand-worked values."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs import inputs, setpoints
from gcs.core import frames, law
from gcs.mavlink import packer, px4
from gcs.setpoints import SafetyLimits

G = 9.81


def limits(**kw: object) -> SafetyLimits:
    base = dict(
        max_tilt_rad=math.radians(35.0),
        min_thrust_to_weight=0.1,
        max_thrust_to_weight=2.0,
        fence_min=np.array([-10.0, -10.0, -1.0]),
        fence_max=np.array([10.0, 10.0, 20.0]),
        min_separation_m=0.5,
        hold_on_separation=False,
    )
    return SafetyLimits(**(base | kw))  # type: ignore[arg-type]


def roundtrip(msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """Pack to real MAVLink 2 bytes and decode again."""
    mav = mavlink.MAVLink(None, 255, 190)
    return mav.decode(bytearray(msg.pack(mav)))


def test_thrust_vector_limits() -> None:
    lim = limits()
    a = np.array(
        [[0.0, 30.0, 0.0, 0.0, 30.0], [0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 30.0, -30.0, 30.0]]
    )
    p = np.array([[0.0, 2.0, 4.0, 6.0, 8.0], [0.0] * 5, [5.0] * 5])  # inside, far apart
    out = setpoints.make_safe(a, p, np.zeros((3, 5)), np.ones(5, dtype=bool), G, lim).accel
    np.testing.assert_allclose(out[:, 0], 0.0)  # hover untouched
    f = out + np.array([[0.0], [0.0], [G]])
    tilt = np.degrees(np.arctan2(np.hypot(f[0], f[1]), f[2]))
    assert tilt[1] == pytest.approx(35.0)  # a = (30, 0, 0): tilt clipped, vertical kept
    assert f[2, 1] == pytest.approx(G)
    assert np.linalg.norm(f[:, 2]) == pytest.approx(2.0 * G)  # climb: max thrust
    assert f[2, 3] == pytest.approx(0.1 * G)  # dive: min thrust
    # Climb and sideways, both saturated: 30 % of the maximum thrust stays horizontal (PX4).
    assert np.linalg.norm(f[:, 4]) == pytest.approx(2.0 * G)
    assert np.hypot(f[0, 4], f[1, 4]) == pytest.approx(0.3 * 2.0 * G)


def test_accel_to_attitude_inverts_eq4() -> None:
    a = np.array([[1.0, -2.0, 0.0], [0.5, 1.0, 0.0], [0.3, -1.0, 0.0]])
    yaw = np.array([0.7854, -1.0, 0.0])
    eta, u1 = setpoints.accel_to_attitude(a, yaw, 0.5, G)
    phi, theta, psi = eta
    # Eq. 4 forward: u = (c phi s theta c psi + s phi s psi, c phi s theta s psi - s phi c psi,
    # c phi c theta) times U1 / m must give a + g e_z.
    ux = np.cos(phi) * np.sin(theta) * np.cos(psi) + np.sin(phi) * np.sin(psi)
    uy = np.cos(phi) * np.sin(theta) * np.sin(psi) - np.sin(phi) * np.cos(psi)
    uz = np.cos(phi) * np.cos(theta)
    np.testing.assert_allclose(
        np.stack([ux, uy, uz]) * u1 / 0.5, a + np.array([[0.0], [0.0], [G]]), atol=1e-12
    )
    assert u1[2] == pytest.approx(0.5 * G)


def encode_fleet(*args: object) -> list[mavlink.MAVLink_message]:
    """setpoints.encode's batch as pymavlink messages."""
    return packer.messages(setpoints.encode(*args))  # type: ignore[arg-type]


def encode_one(
    kind: str,
    accel: list[float],
    velocity: list[float],
    attitude: list[float],
    thrust_n: float = 0.5 * G,
    hover: float = 0.5,
) -> mavlink.MAVLink_message:
    """One vehicle (sysid 3) through the fleet encoder, packed and decoded."""
    col = lambda x: np.array(x, dtype=float).reshape(3, 1)  # noqa: E731
    batch = setpoints.encode(
        kind,
        [3],
        1234,
        col(accel),
        col(velocity),
        col(attitude),
        np.array([thrust_n]),
        0.5,
        G,
        np.array([hover]),
    )
    (msg,) = packer.messages(batch)
    return roundtrip(msg)


def test_attitude_target_quaternion_and_hover_thrust() -> None:
    # Level, facing north: ENU yaw pi/2 is NED yaw 0, identity quaternion; U1 = m g -> hover.
    msg = encode_one("attitude", [0, 0, 0], [0, 0, 0], [0.0, 0.0, math.pi / 2], hover=0.496)
    assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.target_system == 3
    np.testing.assert_allclose(msg.q, [1.0, 0.0, 0.0, 0.0], atol=1e-7)
    assert msg.thrust == pytest.approx(0.496)
    assert msg.type_mask == px4.ATTITUDE_TARGET_IGNORE_RATES
    # Twice the weight saturates at 1 only beyond 1 / hover.
    assert setpoints.normalised_thrust(np.array([2 * 0.5 * G]), 0.5, G, 0.5)[0] == 1.0
    assert setpoints.normalised_thrust(np.array([0.8 * 0.5 * G]), 0.5, G, 0.5)[0] == 0.4
    # Roll right (FLU roll = FRD roll) survives the frame change; pitch flips sign.
    msg = encode_one("attitude", [0, 0, 0], [0, 0, 0], [0.2, 0.1, math.pi / 2])
    back = frames.quaternion_to_euler(np.array(msg.q))
    np.testing.assert_allclose(back, [0.2, -0.1, 0.0], atol=1e-6)


def test_acceleration_target_is_ned_accel_only() -> None:
    msg = encode_one("acceleration", [1.0, 2.0, 3.0], [9.0, 9.0, 9.0], [0.0, 0.0, 0.0])
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.target_system == 3
    assert msg.type_mask == 2111 and msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert (msg.afx, msg.afy, msg.afz) == pytest.approx((2.0, 1.0, -3.0))
    assert (msg.vx, msg.vy, msg.vz) == (0.0, 0.0, 0.0)
    assert msg.yaw == pytest.approx(math.pi / 2)  # ENU yaw 0 (east) is NED yaw 90 deg


def test_velocity_target_adds_accel_over_px4_gain() -> None:
    msg = encode_one("velocity", [1.8, 0.0, 4.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert msg.type_mask == 2503
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((0.0, 2.0, -1.0))


def test_fleet_encoding_keeps_vehicles_apart() -> None:
    accel = np.array([[1.0, -1.0], [0.0, 0.5], [0.0, 0.0]])
    msgs = encode_fleet(
        "acceleration",
        [7, 9],
        0,
        accel,
        np.zeros((3, 2)),
        np.zeros((3, 2)),
        np.zeros(2),
        0.5,
        G,
        np.full(2, 0.5),
    )
    assert [m.target_system for m in msgs] == [7, 9]
    assert [(m.afx, m.afy) for m in msgs] == [(0.0, 1.0), (0.5, -1.0)]


def test_geofence_pulls_back_and_separation_holds() -> None:
    lim = limits(hold_on_separation=True)
    p = np.array([[12.0, 0.0, 0.3], [0.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    v = np.array([[1.0, 0.0, 0.5], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    law = np.array([[3.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    safe = setpoints.make_safe(law, p, v, np.ones(3, dtype=bool), G, lim)
    assert safe.outside_fence.tolist() == [True, False, False]
    assert safe.accel[0, 0] < 0  # pulled back towards x = 10, not pushed on
    assert safe.too_close.tolist() == [False, True, True]
    assert safe.min_distance_m == pytest.approx(0.3)
    np.testing.assert_allclose(safe.accel[:, 1], 0.0)  # at rest: hold means a = 0
    assert safe.accel[0, 2] == pytest.approx(-setpoints.BRAKE_KD * 0.5)
    assert safe.changed.all()
    # Without the hold, only the alarm: the law's command passes.
    safe = setpoints.make_safe(law, p, v, np.ones(3, dtype=bool), G, limits())
    assert safe.too_close[1] and safe.accel[0, 1] == pytest.approx(1.0) and not safe.changed[1]


@pytest.mark.parametrize("n", [1, 2, 9, 254])
def test_separation_agrees_with_every_pairwise_distance(n: int) -> None:
    rng = np.random.default_rng(n)
    p = rng.uniform(-8.0, 8.0, (3, n))
    active = rng.random(n) > 0.2
    close, dmin = setpoints.separation(p, active, 1.5)
    d = np.linalg.norm(p[:, :, None] - p[:, None, :], axis=0)
    d[~np.outer(active, active) | np.eye(n, dtype=bool)] = np.inf
    assert close.tolist() == np.any(d < 1.5, axis=1).tolist()
    assert dmin == pytest.approx(d.min() if n > 1 else np.inf, rel=1e-12)
    if n == 254:
        assert 0 < close.sum() < n  # the case exercises both answers


def _limit_thrust(a: np.ndarray, lim: SafetyLimits) -> np.ndarray:
    """gcs.core.law.limit_thrust of every column of ``a`` (3, N), PX4's default margin."""
    f_min, f_max = lim.min_thrust_to_weight * G, lim.max_thrust_to_weight * G
    margin = px4.PARAM_DEFAULTS["MPC_THR_XY_MARG"][1]
    out = [law.limit_thrust(*col, G, f_min, f_max, lim.max_tilt_rad, margin) for col in a.T]
    return np.array(out, dtype=float).reshape(-1, 3).T


def _make_safe_by_numpy(
    accel: np.ndarray, p: np.ndarray, v: np.ndarray, active: np.ndarray, lim: SafetyLimits
) -> setpoints.Safe:
    """The safety layer as numpy's array operations say it (the compiled one's reference)."""
    a = accel.copy()
    inside = np.clip(p, lim.fence_min[:, None], lim.fence_max[:, None])
    outside = np.any(np.abs(inside - p) > 0.0, axis=0) & active
    a[:, outside] = (
        setpoints.FENCE_KP * (inside - p)[:, outside] - setpoints.FENCE_KD * v[:, outside]
    )
    close, dmin = setpoints.separation(p, active, lim.min_separation_m)
    if lim.hold_on_separation:
        a[:, close & ~outside] = -setpoints.BRAKE_KD * v[:, close & ~outside]
    limited = _limit_thrust(a, lim)
    changed = outside | (close & lim.hold_on_separation)
    with np.errstate(invalid="ignore"):
        changed |= np.any(np.abs(limited - accel) > 1e-9, axis=0)
    return setpoints.Safe(limited, changed, outside, close, dmin)


def test_the_compiled_safety_layer_is_the_array_operations_to_the_bit() -> None:
    """Random fleets half outside the fence, with close pairs, inactive vehicles whose states
    or commands are NaN, held or not: every output identical."""
    rng = np.random.default_rng(7)
    seen = np.zeros(3, dtype=int)
    for _ in range(300):
        n = int(rng.integers(1, 30))
        lim = limits(min_separation_m=rng.uniform(0.5, 6.0), hold_on_separation=rng.random() < 0.5)
        p = rng.uniform(-12.0, 12.0, (3, n))
        p[2] = rng.uniform(-3.0, 23.0, n)
        edge = rng.random(n) < 0.3  # on the fence, or a hair either side of it
        p[0, edge] = 10.0 + rng.choice([-1e-9, 0.0, 1e-9], int(edge.sum()))
        v, accel = rng.normal(size=(3, n)), rng.normal(scale=rng.uniform(0.1, 30.0), size=(3, n))
        active = rng.random(n) < 0.8
        accel[:, ~active] = np.nan if rng.random() < 0.3 else accel[:, ~active]
        p[:, ~active] = np.nan if rng.random() < 0.2 else p[:, ~active]
        got = setpoints.make_safe(accel, p, v, active, G, lim)
        want = _make_safe_by_numpy(accel, p, v, active, lim)
        for x, y in zip(got[:4], want[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        assert got.min_distance_m == want.min_distance_m
        seen += [want.outside_fence.any(), (want.too_close & ~want.outside_fence).any(), n > 1]
    assert (seen > 30).all(), seen  # breaches, close pairs inside, pairs: all drawn


# --- Issue 10: every setpoint bounded, and a last check before it goes out.


def test_velocity_setpoints_stay_within_px4s_limits() -> None:
    """Finding 6: a spoofed velocity of 1e30 gave setpoints above 50 m/s."""
    v = np.array([[1e30, 3.0, 0.0], [0.0, 4.0, 0.0], [-1e30, 10.0, -9.0]])
    limited = setpoints.limit_velocity(v)
    assert np.all(np.linalg.norm(limited[:2], axis=0) <= 12.0 + 1e-9)
    assert np.all((limited[2] <= 3.0) & (limited[2] >= -1.5))
    np.testing.assert_allclose(limited[:, 1], [3.0, 4.0, 3.0])


@pytest.mark.parametrize("kind", ["attitude", "acceleration", "velocity"])
def test_the_last_check_refuses_non_finite_and_out_of_range_fields(kind: str) -> None:
    good = setpoints.encode(
        kind,  # type: ignore[arg-type]
        [1],
        0,
        np.zeros((3, 1)),
        np.zeros((3, 1)),
        np.zeros((3, 1)),
        np.array([0.5 * 9.81]),
        0.5,
        9.81,
        np.array([0.5]),
    )
    assert setpoints.refusals(good).tolist() == [0]
    bad = setpoints.encode(
        kind,  # type: ignore[arg-type]
        [1],
        0,
        np.full((3, 1), np.nan),
        np.zeros((3, 1)),
        np.full((3, 1), np.nan),
        np.array([np.nan]),
        0.5,
        9.81,
        np.array([0.5]),
    )
    assert setpoints.refusals(bad).tolist() != [0]
    assert setpoints.refusal(packer.messages(bad)[0]) is not None  # the one-message form agrees
    hold = setpoints.hold(kind, [1, 2], 0, np.array([0.5, 0.4]))  # type: ignore[arg-type]
    assert setpoints.refusals(hold).tolist() == [0, 0]


def test_the_last_check_bounds_what_would_be_finite_but_absurd() -> None:
    position = np.array([[0.0, 0.0, 0.0], [1e7, 0.0, 0.0], [1.0, 2.0, -3.0], [0.0, 0.0, 0.0]])
    velocity = np.array([[100.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    yaw = np.array([0.0, 0.0, 1.0, 7.0])
    batch = setpoints.position_setpoints([1, 2, 3, 4], 0, position, velocity, yaw)
    reasons = [setpoints.REFUSALS[c] for c in setpoints.refusals(batch).tolist()]
    assert reasons == [
        "velocity setpoint out of range",
        "position setpoint out of range",
        None,
        "yaw setpoint out of range",
    ]
    # A value beyond float32's range is refused as what would be sent: infinite.
    huge = setpoints.position_setpoints(
        [1], 0, np.array([[0.0, 0.0, 1e39]]), velocity[:1] * 0, yaw[:1]
    )
    assert setpoints.refusals(huge).tolist() == [
        setpoints.REFUSALS.index("non-finite position setpoint")
    ]


def _refusals_by_numpy(batch: packer.Batch) -> np.ndarray:
    """The last check as numpy's array operations say it (the compiled one's reference)."""
    r = batch.rows
    if batch.msgid == setpoints.SET_ATTITUDE_TARGET:
        q = r["q"].astype(float)
        rates = np.stack([r[n] for n in ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")])
        finite = np.isfinite(q).all(axis=1) & np.isfinite(rates).all(axis=0)
        finite &= np.isfinite(r["thrust"])
        checks = [
            ~finite,
            np.abs(np.linalg.norm(q, axis=1) - 1.0) > setpoints.QUATERNION_NORM_TOLERANCE,
            ~((r["thrust"] >= 0.0) & (r["thrust"] <= 1.0)),
        ]
        first = 1
    else:
        names = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz")
        v = np.stack([r[n] for n in names]).astype(float)
        finite = np.isfinite(v).all(axis=0) & np.isfinite(r["yaw"])
        bits = (px4.TYPEMASK_POSITION, px4.TYPEMASK_VELOCITY, px4.TYPEMASK_ACCELERATION)
        used = [(r["type_mask"] & bit) == 0 for bit in bits]
        checks = [
            ~finite,
            used[0] & (np.abs(v[0:3]).max(axis=0) > inputs.MAX_POSITION_M),
            used[1] & (np.linalg.norm(v[3:6], axis=0) > setpoints.MAX_VELOCITY_SETPOINT_MPS),
            used[2] & (np.linalg.norm(v[6:9], axis=0) > setpoints.MAX_ACCEL_SETPOINT_MPS2),
            np.abs(r["yaw"]) > 2 * math.pi,  # float32 against 2 pi as float32 (NEP 50)
        ]
        first = 4
    codes = np.zeros(len(r), dtype=np.int64)
    with np.errstate(invalid="ignore"):
        for code in reversed(range(len(checks))):
            codes[checks[code]] = first + code
    return codes


def _edgy(rng: np.random.Generator, shape: tuple[int, ...], bounds: list[float]) -> np.ndarray:
    """float32 values on, a float32 step either side of, and far from ``bounds``; NaN, inf."""
    edges = np.array([b for x in bounds for b in (x, -x)], dtype=np.float32)
    near = rng.choice(edges, shape)
    near = np.where(rng.random(shape) < 0.5, near, np.nextafter(near, rng.choice([-1, 1], shape)))
    values = rng.normal(scale=rng.choice([0.3, 3.0, 300.0, 3e5], shape)).astype(np.float32)
    odd = rng.choice(np.array([np.nan, np.inf, -np.inf], dtype=np.float32), shape)
    pick = rng.random(shape)
    return np.where(pick < 0.35, near, np.where(pick < 0.97, values, odd)).astype(np.float32)


def test_the_compiled_last_check_is_the_array_operations() -> None:
    """Random rows of both messages, their fields on the bounds, a float32 step either side,
    NaN and inf, every type_mask: the same code for every row as numpy's checks give."""
    rng = np.random.default_rng(11)
    seen: set[int] = set()
    bounds = [inputs.MAX_POSITION_M, setpoints.MAX_VELOCITY_SETPOINT_MPS, 2 * math.pi]
    for _ in range(200):
        n = int(rng.integers(1, 40))
        position = setpoints.hold("acceleration", list(range(1, n + 1)), 0, 0.5)
        for name in ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw"):
            scale = {"v": 1 / math.sqrt(3), "a": 5 / math.sqrt(3)}.get(name[0], 1.0)
            position.rows[name] = _edgy(rng, (n,), [b * scale for b in bounds])
        masks = [px4.TYPEMASK_ACCEL_ONLY, px4.TYPEMASK_VELOCITY_ONLY, 2496]
        position.rows["type_mask"] = np.where(
            rng.random(n) < 0.7, rng.choice(masks, n), rng.integers(0, 1 << 16, n)
        )
        attitude = setpoints.hold("attitude", list(range(1, n + 1)), 0, 0.5)
        unit = rng.normal(size=(n, 4))
        unit /= np.linalg.norm(unit, axis=1, keepdims=True)
        stretch = 1.0 + rng.choice([0.0, 1e-3, -1e-3, 2e-3, 0.5], (n, 1))
        attitude.rows["q"] = np.where(
            rng.random((n, 4)) < 0.05, _edgy(rng, (n, 4), [1.0]), unit * stretch
        )
        attitude.rows["thrust"] = _edgy(rng, (n,), [0.0, 1.0])
        attitude.rows["body_yaw_rate"] = np.where(rng.random(n) < 0.05, np.nan, 0.0)
        for batch in (position, attitude):
            got = setpoints.refusals(batch)
            np.testing.assert_array_equal(got, _refusals_by_numpy(batch))
            seen |= set(got.tolist())
    assert seen == set(range(len(setpoints.REFUSALS))), seen  # every code drawn


# --- Issue 11: the PX4 parameters the setpoints depend on are the vehicles' own.


def test_velocity_setpoints_use_each_vehicles_own_gains_and_limits() -> None:
    own = setpoints.VehicleParams.of([{"MPC_XY_VEL_MAX": 5.0}, {"MPC_XY_VEL_P_ACC": 3.0}])
    accel = np.array([[20.0, 3.0], [0.0, 0.0], [0.0, 0.0]])
    msgs = encode_fleet(
        "velocity",
        [1, 2],
        0,
        accel,
        np.zeros((3, 2)),
        np.zeros((3, 2)),
        np.zeros(2),
        0.5,
        G,
        own.hover,
        own,
    )
    speeds = [math.hypot(m.vx, m.vy) for m in msgs]
    assert speeds[0] == pytest.approx(5.0)  # its MPC_XY_VEL_MAX, not PX4's 12 m/s
    assert speeds[1] == pytest.approx(1.0)  # 3 m/s^2 over its gain of 3, not 1.8


def test_the_guard_never_commands_more_tilt_than_the_vehicles_fly() -> None:
    guard = setpoints.Guard(limits(), 0.5, G)
    n = 2
    accel = np.array([[8.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    out = guard.apply(
        accel,
        np.zeros((3, n)),
        np.zeros((3, n)),
        np.ones(n, bool),
        np.zeros(n, bool),
        None,
        np.zeros(n),
        np.radians(20.0),
    )
    tilt = np.degrees(np.arccos(np.cos(out.attitude[0]) * np.cos(out.attitude[1])))
    assert tilt[0] == pytest.approx(20.0, abs=1e-6) and tilt[1] == pytest.approx(0.0)


def _guard_by_numpy(
    accel: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    active: np.ndarray,
    blind: np.ndarray,
    law_out: tuple[np.ndarray, np.ndarray] | None,
    yaw: np.ndarray,
    lim: SafetyLimits,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The guard's blind brake, inversion and use of the law's own attitude as numpy's array
    operations say them (the compiled one's reference)."""
    safe = _make_safe_by_numpy(accel, p, v, active, lim)
    limited = safe.accel.copy()
    limited[:, blind] = _limit_thrust(-setpoints.BRAKE_KD * v[:, blind], lim)
    f = 0.5 * (limited + np.array([[0.0], [0.0], [G]]))
    phi, theta = law.thrust_to_attitude(np.ascontiguousarray(f), yaw)
    attitude, thrust = np.stack([phi, theta, yaw]), np.linalg.norm(f, axis=0)
    if law_out is not None:
        use_law = ~safe.changed & ~blind
        attitude = np.where(use_law & np.isfinite(law_out[0]), law_out[0], attitude)
        thrust = np.where(use_law & np.isfinite(law_out[1]), law_out[1], thrust)
    return limited, attitude, thrust


def test_the_compiled_guard_is_the_array_operations_to_the_bit() -> None:
    """Random fleets with blind vehicles, laws with NaN angles or none, signed zeros, the
    vehicles' own tilt limit below, above or NaN beside the mission's (the smaller one holds;
    NaN: the mission's): the guard's accelerations, attitudes and thrusts identical, and
    accel_to_attitude's too."""
    rng = np.random.default_rng(5)
    drawn = np.zeros(4, dtype=int)
    for _ in range(300):
        n = int(rng.integers(1, 30))
        tilt = float(np.radians(rng.uniform(10.0, 50.0)))
        lim = limits(max_tilt_rad=tilt, hold_on_separation=rng.random() < 0.5)
        p = rng.uniform(-12.0, 12.0, (3, n))
        v = rng.normal(scale=3.0, size=(3, n))
        accel = rng.normal(scale=rng.uniform(0.1, 30.0), size=(3, n))
        accel[rng.random((3, n)) < 0.1] = -0.0
        active = rng.random(n) < 0.7
        blind = ~active & (rng.random(n) < 0.6)
        yaw = rng.uniform(-math.pi, math.pi, n)
        law_out = None
        if rng.random() < 0.8:
            law_att = rng.normal(size=(3, n))
            law_att[rng.random((3, n)) < 0.1] = np.nan
            law_u1 = np.where(rng.random(n) < 0.1, np.nan, rng.uniform(1.0, 10.0, n))
            law_out = (law_att, law_u1)
        own = float(np.radians(rng.uniform(10.0, 50.0))) if rng.random() < 0.9 else math.nan
        guard = setpoints.Guard(lim, 0.5, G)
        got = guard.apply(accel, p, v, active, blind, law_out, yaw, own)
        held = dataclasses.replace(lim, max_tilt_rad=own) if own < tilt else lim
        want = _guard_by_numpy(accel, p, v, active, blind, law_out, yaw, held)
        for x, y in zip((got.accel, got.attitude, got.thrust_n), want, strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(got.mask, active | blind)
        eta, u1 = setpoints.accel_to_attitude(accel, yaw, 0.5, G)
        f = 0.5 * (accel + np.array([[0.0], [0.0], [G]]))
        np.testing.assert_array_equal(eta[:2], np.stack(law.thrust_to_attitude(f, yaw)))
        np.testing.assert_array_equal(eta[2], yaw)
        np.testing.assert_array_equal(u1, np.linalg.norm(f, axis=0))
        drawn += [blind.any(), law_out is not None, own < tilt, own > tilt]
    assert (drawn > 20).all(), drawn
