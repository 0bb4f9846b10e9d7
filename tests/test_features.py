"""Delayed I/O features (18): DelayedIO's entries and the DelayLine's eta against eta built by hand
from a known signal history."""

import numpy as np
import pytest
import torch

from nnaug.features import DelayedIO, DelayLine


def signals(f, dt):
    """The signals eta reads, in the order the loop pushes a sample of them (nnaug.sim.driver.Simulator)."""
    return list(dict.fromkeys(name for name, _, _ in f.entries(dt)))


def test_paper_layout():
    f = DelayedIO()  # paper: bias, x_m (2), 3 samples of u, 6 of y, d = 0.1 s
    assert f.n_eta(1e-3) == 12
    assert signals(f, 1e-3) == ["one", "x_m[0]", "x_m[1]", "u_prev", "y"]
    d = 100  # steps of 1 ms
    expected = ([("one", 0, 1.0), ("x_m[0]", 0, 0.5), ("x_m[1]", 0, 3.0)]
                + [("u_prev", i * d, 1.0) for i in range(3)] + [("y", i * d, 0.5) for i in range(6)])
    got = f.entries(1e-3)
    assert [(n, lag) for n, lag, _ in got] == [(n, lag) for n, lag, _ in expected]
    np.testing.assert_allclose([s for *_, s in got], [s for *_, s in expected])


@pytest.mark.parametrize("delay, dt", [(0.1005, 1e-3), (0.0005, 1e-3), (0.0, 1e-3), (0.1, 0.03)])
def test_delay_must_be_a_positive_multiple_of_dt(delay, dt):
    with pytest.raises(ValueError):
        DelayedIO(delay=delay).entries(dt)


def history(k, b):
    """Known signals of step k for member b: [one, x_m[0], x_m[1], u_prev, y] (ramps and a square)."""
    return np.array([1.0, 0.5 * k + b, -k + 0.1 * b, 3.0 * k + 7.0 * b + 1.0, 10.0 + 2.0 * k + 0.01 * k**2 - b])


CASES = [
    dict(kw=dict(n_u=3, n_y=6, delay=0.1, scale_x_m=(0.5, 3.0), scale_u=1.0, scale_y=0.5), dt=0.01),
    dict(kw=dict(n_u=2, n_y=4, delay=0.03, scale_x_m=(2.0, 4.0), scale_u=0.25, scale_y=8.0, bias=False), dt=0.01),
    dict(kw=dict(n_u=1, n_y=1, delay=0.05, scale_x_m=(1.0, 1.0), scale_u=2.0, scale_y=3.0), dt=0.01),
    dict(kw=dict(n_u=4, n_y=2, delay=0.004, scale_x_m=(1.0, 2.0), scale_u=2.0, scale_y=3.0), dt=0.001),
]


@pytest.mark.parametrize("case", CASES, ids=["paper_d10", "no_bias_d3", "no_lags", "d4"])
def test_delay_line_eta_equals_hand_built(case):
    f, dt = DelayedIO(**case["kw"]), case["dt"]
    kw = case["kw"]
    d = round(kw["delay"] / dt)
    B, n_steps = 2, 120
    line = DelayLine(f.entries(dt), signals(f, dt), B, torch.float64, "cpu")
    names = ["one", "x_m[0]", "x_m[1]", "u_prev", "y"]
    cols = [names.index(s) for s in signals(f, dt)]  # the order the loop hands them over
    for k in range(n_steps):
        line.push(k, torch.as_tensor(np.stack([history(k, b)[cols] for b in range(B)])))
        eta = line.eta(k).numpy()
        assert eta.shape == (B, f.n_eta(dt))
        for b in range(B):
            h = lambda j, i: history(j, b)[i] if j >= 0 else 0.0  # noqa: E731  zero before the start
            expected = [1.0] if kw.get("bias", True) else []
            expected += [h(k, 1) / kw["scale_x_m"][0], h(k, 2) / kw["scale_x_m"][1]]
            expected += [h(k - i * d, 3) / kw["scale_u"] for i in range(kw["n_u"])]
            expected += [h(k - i * d, 4) / kw["scale_y"] for i in range(kw["n_y"])]
            np.testing.assert_allclose(eta[b], expected, rtol=1e-14, atol=0)
