"""Command/disturbance generators and the scenario schedule against the formulas written out."""

import math

import numpy as np
import torch

from nnaug.scenario import Scenario
from nnaug.signals import Constant, Piecewise, SquareWave, SumOfSines

T = torch.arange(0, 45000, dtype=torch.float64) * 1e-3
TN = T.numpy()


def test_square_wave_timing():
    high, low = math.radians(20), math.radians(-20)
    y = SquareWave(high=high, low=low, period=5.0, start=22.0, before=0.1)(T).numpy()
    ref = np.where(TN < 22, 0.1, np.where(np.mod(TN - 22, 5.0) < 2.5, high, low))
    np.testing.assert_allclose(y, ref, rtol=1e-7, atol=0)


def test_square_wave_levels_keep_the_grid_precision():
    """A float64 grid gives float64 levels: 20 deg is math.radians(20), not its float32 rounding.

    BUG: SquareWave.forward builds ``torch.where(phase, self.high, self.low)`` in torch's default
    dtype (float32) and only then casts to ``t.dtype``, so the levels are rounded to float32
    (0.3 -> 0.30000001192092896, 20 deg off by ~1e-8 rad) while ``before`` is exact.
    """
    high, low = math.radians(20), 0.3
    y = SquareWave(high=high, low=low, period=5.0, start=22.0, before=0.1)(T)
    assert y.dtype == torch.float64
    ref = np.where(TN < 22, 0.1, np.where(np.mod(TN - 22, 5.0) < 2.5, high, low))
    np.testing.assert_array_equal(y.numpy(), ref)


def test_sum_of_sines_and_piecewise():
    a = SumOfSines(0.7, [15.7])
    b = SumOfSines(0.4, [1.0, 3.0, 15.7, 27.7])
    np.testing.assert_allclose(b(T).numpy(), 0.4 * sum(np.sin(w * TN) for w in (1.0, 3.0, 15.7, 27.7)), atol=1e-12)
    v = Piecewise([a, b], [22.0])(T).numpy()
    ref = np.where(TN < 22, 0.7 * np.sin(15.7 * TN), 0.4 * sum(np.sin(w * TN) for w in (1.0, 3.0, 15.7, 27.7)))
    np.testing.assert_allclose(v, ref, atol=1e-12)
    np.testing.assert_array_equal(Constant(0.25)(T).numpy(), np.full_like(TN, 0.25))


def test_scenario_schedule():
    sc = Scenario(Constant(0.0), Constant(0.0), linear_on=7.0, adaptive_windows=[[14.0, 22.0], [29.0, 45.0]],
                  phases={"one": [1.0, 2.0], "two": [[1.0, 2.0], [3.0, 4.0]]})
    t = sc.grid(1e-3, 45.0)
    assert len(t) == 45000 and t[1] - t[0] == 1e-3 and math.isclose(float(t[-1]), 44.999)
    s = sc.signals(t)
    tn = t.numpy()
    np.testing.assert_array_equal(s["linear_on"].numpy(), tn >= 7.0)
    np.testing.assert_array_equal(s["adaptive_on"].numpy(), ((tn >= 14) & (tn < 22)) | (tn >= 29))
    assert not sc.signals(t, adaptive=False)["adaptive_on"].any()
    assert sc.phases == {"one": [(1.0, 2.0)], "two": [(1.0, 2.0), (3.0, 4.0)]}
