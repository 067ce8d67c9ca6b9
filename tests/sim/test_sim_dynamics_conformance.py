"""The emulator's dynamics and estimate against PX4 SITL's own flights (sim.study.conformance).

The same fits on both sides: PX4's figures come from the captured flights
(tests/fixtures/px4/flights), the emulator's from the emulator flown the same way. The bars are
issue 9's: the response fit within 10 %, the estimator's error RMS and 1/e time within 25 %. The
spectrum's Lorentzian corner is not resolved by PX4's 20-40 s records (it falls below their first
frequency bin, sim.study.fit), so the 1/e time stands for it (docs/px4-conformance.md, "Estimator").
"""

from __future__ import annotations

import pytest

from sim.study import conformance, fit


def test_open_loop_acceleration_response_matches_px4_within_10_percent() -> None:
    px4 = fit.offboard_acceleration_fit()
    emu = conformance.mean_replay_response()
    for name in ("gain", "lag_s", "drag_per_s"):
        ours, theirs = getattr(emu, name), getattr(px4, name)
        assert ours == pytest.approx(theirs, rel=0.10), (name, ours, theirs)


def test_ideal_emulator_fails_the_response_bar() -> None:
    """The check can fail: the idealised vehicle (no drag, fast attitude loop) is far off."""
    px4 = fit.offboard_acceleration_fit()
    emu = conformance.replay_response(ideal=True)
    assert emu.drag_per_s < 0.5 * px4.drag_per_s or emu.lag_s < 0.7 * px4.lag_s


@pytest.mark.parametrize("seed", [0, 1])
def test_estimate_error_matches_px4_within_25_percent(seed: int) -> None:
    px4 = conformance.px4_estimator_figures()
    emu = conformance.estimator_figures(seed=seed)
    for (label, theirs), (_, ours) in zip(px4.rows(), emu.rows(), strict=True):
        assert ours == pytest.approx(theirs, rel=0.25), (label, ours, theirs)
