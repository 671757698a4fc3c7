"""The constant-velocity Kalman filter: following a track, gating outliers, a gate that grows with time."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from app.localize.config import StreamConfig
from app.localize.tracker import ConstantVelocityFilter, KalmanConfig

DT = 0.5  # 2 frames per second, as the demo streams
VELOCITY = np.array([21.0, -9.0])  # m/s
SIGMA_M = 3.0  # measurement noise (a 5 m/px map's fix is good to a few metres)


def _truth(t: float) -> np.ndarray:
    return np.array([486_500.0, 5_207_500.0]) + VELOCITY * t


def _tracked(config: KalmanConfig | None = None, steps: int = 120, sigma_m: float = SIGMA_M, seed: int = 0
             ) -> tuple[ConstantVelocityFilter, list[float], list[float]]:
    """A filter fed `steps` fixes of the straight track with `sigma_m` noise; returns it, its and raw errors."""
    rng = np.random.default_rng(seed)
    kf = ConstantVelocityFilter(config)
    z0 = _truth(0.0) + rng.normal(0, sigma_m, 2)
    kf.reset(*z0, 0.0, sigma_m)
    errors, raw = [], []
    for k in range(1, steps + 1):
        t = k * DT
        kf.predict(t)
        z = _truth(t) + rng.normal(0, sigma_m, 2)
        assert kf.update(z, sigma_m)
        assert kf.state is not None
        errors.append(float(np.hypot(*(kf.state[:2] - _truth(t)))))
        raw.append(float(np.hypot(*(z - _truth(t)))))
    return kf, errors, raw


def test_filter_follows_a_constant_velocity_track() -> None:
    # two minutes at 2 Hz, 2 m fixes; told the track has no acceleration, the filter averages them all
    kf, errors, raw = _tracked(KalmanConfig(accel_sigma=0.0), steps=240, sigma_m=2.0)
    steady = np.sqrt(np.mean(np.square(errors[-60:])))
    print(f"last 30 s RMSE {steady:.2f} m (fixes {np.sqrt(np.mean(np.square(raw))):.2f} m); "
          f"speed {kf.speed:.2f} m/s")
    assert steady < 0.5
    assert kf.state is not None and np.hypot(*(kf.state[2:] - VELOCITY)) < 0.1
    assert kf.speed == pytest.approx(float(np.hypot(*VELOCITY)), abs=0.1)


def test_default_filter_smooths_the_measurements() -> None:
    _, errors, raw = _tracked()
    half = len(errors) // 2
    filt, meas = np.sqrt(np.mean(np.square(errors[half:]))), np.sqrt(np.mean(np.square(raw[half:])))
    print(f"default config: filter RMSE {filt:.2f} m, measurements {meas:.2f} m")
    assert filt < 0.8 * meas


def test_a_200_m_outlier_is_rejected_and_the_state_does_not_jump() -> None:
    kf, _, _ = _tracked(steps=40)
    t = 41 * DT
    kf.predict(t)
    before, cov_before = kf.state.copy(), kf.cov.copy()  # type: ignore[union-attr]
    outlier = _truth(t) + np.array([200.0, 0.0])
    assert kf.gate(outlier, SIGMA_M) > kf.config.gate_sigma
    assert kf.update(outlier, SIGMA_M) is False
    np.testing.assert_array_equal(kf.state, before)
    np.testing.assert_array_equal(kf.cov, cov_before)
    kf.predict(t + DT)  # and the track goes on
    assert kf.update(_truth(t + DT), SIGMA_M)
    assert np.hypot(*(kf.state[:2] - _truth(t + DT))) < 3.0  # type: ignore[index]


def test_the_gate_widens_with_time_since_the_last_update() -> None:
    kf, _, _ = _tracked(steps=40)
    t_last = 40 * DT
    offset = np.array([30.0, 0.0])
    sigmas, gates, accepted = [], [], []
    for gap in (0.5, 1.0, 2.0, 5.0):
        coasting = copy.deepcopy(kf)
        coasting.predict(t_last + gap)
        z = _truth(t_last + gap) + offset
        sigmas.append(coasting.position_sigma)
        gates.append(coasting.gate(z, SIGMA_M))
        accepted.append(coasting.update(z, SIGMA_M))
    print(f"30 m off after 0.5/1/2/5 s: sigma {np.round(sigmas, 1).tolist()} m, "
          f"gate {np.round(gates, 1).tolist()}, accepted {accepted}")
    assert sigmas == sorted(sigmas) and gates == sorted(gates, reverse=True)
    assert accepted[0] is False and accepted[-1] is True


def test_an_uninitialised_filter() -> None:
    kf = ConstantVelocityFilter()
    assert not kf.initialised and kf.speed == 0.0
    assert kf.update(np.zeros(2), 1.0) is False
    assert kf.gate(np.zeros(2), 1.0) == 0.0
    with pytest.raises(RuntimeError):
        kf.predict(1.0)


def test_seeded_velocity_carries_the_prediction() -> None:
    kf = ConstantVelocityFilter()
    kf.reset(100.0, 200.0, 10.0, 5.0)
    kf.set_velocity(np.array([10.0, -4.0]), sigma_mps=2.0)
    pos, cov = kf.predict(12.0)
    np.testing.assert_allclose(pos, [120.0, 192.0])
    assert cov[0, 0] > 25.0  # position, velocity and process noise all add up


def test_the_reported_radius_holds_95_percent_of_a_stream_with_known_noise() -> None:
    """A flight whose acceleration is the filter's own process noise, fixes with known noise on 70 % of the
    frames and coasting on the rest: the radius the stream reports (StreamConfig.reported_sigmas times the
    filter's position sigma) holds the truth on 95 +/- 3 % of the frames, fixed and coasting alike."""
    cfg = KalmanConfig()
    reported = StreamConfig().reported_sigmas
    inside, frames, coasting_inside, coasting = 0, 0, 0, 0
    for seed in range(5):
        rng = np.random.default_rng(100 + seed)
        truth, velocity = np.zeros(2), np.array([12.0, -5.0])
        kf = ConstantVelocityFilter(cfg)
        kf.reset(*(truth + rng.normal(0, SIGMA_M, 2)), 0.0, SIGMA_M)
        kf.set_velocity(velocity + rng.normal(0, cfg.seeded_velocity_sigma_mps, 2))
        for k in range(1, 400):
            accel = rng.normal(0, cfg.accel_sigma, 2)
            truth = truth + velocity * DT + accel * DT**2 / 2
            velocity = velocity + accel * DT
            kf.predict(k * DT)
            measured = rng.random() < 0.7
            if measured:
                kf.update(truth + rng.normal(0, SIGMA_M, 2), SIGMA_M)
            assert kf.state is not None
            held = float(np.hypot(*(kf.state[:2] - truth))) <= reported * kf.position_sigma
            if k > 20:  # past the start-up transient of the velocity
                inside += held
                frames += 1
                if not measured:
                    coasting_inside += held
                    coasting += 1
    coverage, coasting_coverage = inside / frames, coasting_inside / coasting
    print(f"coverage {coverage:.3f} over {frames} frames; coasting {coasting_coverage:.3f} over {coasting}")
    assert 0.92 <= coverage <= 0.98
    assert 0.92 <= coasting_coverage <= 0.98
