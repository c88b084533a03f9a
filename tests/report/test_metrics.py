"""Tracking metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.report.metrics import tracking_metrics


def test_metrics_of_a_known_error():
    n = 1000
    ref = np.zeros((n, 3))
    true = np.zeros((n, 3))
    true[:, 2] = 1e-4 * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)  # +-0.1 mm on CC
    true[500, 0] = 3e-4  # one 0.3 mm LR spike
    m = tracking_metrics(ref, true)
    expected_rms = np.sqrt((n * 0.1**2 + 0.3**2) / n)
    assert m.rms_mm == pytest.approx(expected_rms)
    assert m.max_mm == pytest.approx(np.hypot(0.3, 0.1))
    assert m.rms_axis_mm["CC"] == pytest.approx(0.1)
    assert m.max_axis_mm["LR"] == pytest.approx(0.3)


def test_mask_drops_settling():
    ref = np.zeros((10, 3))
    true = np.zeros((10, 3))
    true[:3] = 1.0
    m = tracking_metrics(ref, true, mask=np.arange(10) >= 3)
    assert m.max_mm == 0.0
    assert m.samples == 7


# ---------------------------------------------------------------- repeatable part

def test_repeatable_rms_of_known_parts():
    from tumourmimic.report.metrics import repeatable_rms_mm
    rng = np.random.default_rng(1)
    n = 20000
    t = np.arange(n) * (4.0 / n)     # four whole periods
    common = np.stack([0.03 * np.sin(2 * np.pi * t), 0.04 * np.cos(2 * np.pi * t),
                       np.zeros(n)], axis=1)                     # RMS sqrt(0.03^2/2 + 0.04^2/2)
    rms_common = np.sqrt((0.03**2 + 0.04**2) / 2)
    noise = 0.1 * rng.standard_normal((3, n, 3))                 # non-repeating, 3D RMS 0.17
    assert repeatable_rms_mm(np.stack([common] * 3)) == pytest.approx(rms_common, rel=1e-12)
    # Noise alone: ~0 (the plain mean of three would give 0.1 sqrt(3) / sqrt(3) = 0.1)
    assert repeatable_rms_mm(noise) < 0.02
    assert np.sqrt(np.mean(np.sum(noise.mean(axis=0) ** 2, axis=1))) == pytest.approx(0.1, rel=0.02)
    # Both: the common part, with the noise's bias removed
    assert repeatable_rms_mm(common + noise) == pytest.approx(rms_common, rel=0.1)


def test_repeatable_rms_floors_at_zero_and_checks_shape():
    from tumourmimic.report.metrics import repeatable_rms_mm
    e = np.zeros((3, 4, 3))
    e[0, :, 0] = 1.0           # one trial differs: the mean's energy < s^2 / 3 ... per sample
    e[1, :, 0] = -1.0          # mean 0, variance 1: estimate -1/3 -> floored at 0
    assert repeatable_rms_mm(e) == 0.0
    with pytest.raises(ValueError):
        repeatable_rms_mm(np.zeros((1, 4, 3)))
