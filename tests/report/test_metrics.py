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
