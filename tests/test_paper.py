"""The paper's claims (Figs. 6 and 7) from full-length runs, with and without the adaptive element.

Slow: four full runs (fig7 45 s and fig6 30 s, each twice). Measured with the default configs
(seed 0, dt = 1 ms, float64, friction 0.006/0.008 N m):

- fig7: amplitude of y at 15.7 rad/s over [18, 22) s: 0.0029 rad augmented vs 0.0363 rad lead alone
  (12.5x); rms(y - y_nom) over the last 8 s: 0.0240 vs 0.1764 rad (7.4x).
- fig6: rms(y - y_nom) over [20, 30) s: 0.0023 vs 0.0429 rad (18x); rms steady-state error y - y_c in
  the settled windows (last second of each half period): 0.00020 vs 0.0476 rad (230x; the lead
  alone ends the 20 deg step up to 4 deg short).

The thresholds below are the paper's qualitative claims, set well under those figures.
"""

import numpy as np
import pytest

from nnaug.metrics import amplitude_at, phase_mask, rms
from nnaug.run import pipeline

from helpers import hydra_compose

pytestmark = pytest.mark.slow


def simulate(experiment):
    """(augmented, linear controller alone), each a dict of (T,) signals."""
    with hydra_compose([f"experiment={experiment}"]) as cfg:
        p = pipeline.prepare(cfg)
        loop = pipeline.simulator(p)
        out = []
        for adaptive in (True, False):
            traj, _ = pipeline.simulate(p, loop, adaptive=adaptive)
            assert traj.status == ["ok"]
            out.append(traj.member(0).signals)
        return out


@pytest.fixture(scope="module")
def fig7():
    return simulate("fig7")


@pytest.fixture(scope="module")
def fig6():
    return simulate("fig6")


def test_fig7_disturbance_rejection(fig7):
    aug, lead = fig7
    m = phase_mask(aug["t"], [(18.0, 22.0)])
    a_aug, a_lead = (amplitude_at(s["t"], s["y"], 15.7, m) for s in (aug, lead))
    print(f"fig7 amplitude of y at 15.7 rad/s, [18, 22) s: augmented {a_aug:.5f} rad, lead alone {a_lead:.5f} rad")
    assert a_aug * 3 <= a_lead
    assert a_aug < np.radians(0.5)


def test_fig7_tracking_follows_nominal(fig7):
    aug, lead = fig7
    m = phase_mask(aug["t"], [(37.0, 45.0)])
    e_aug, e_lead = (rms(s["y"] - s["y_nom"], m) for s in (aug, lead))
    print(f"fig7 rms(y - y_nom), last 8 s: augmented {e_aug:.5f} rad, lead alone {e_lead:.5f} rad")
    assert e_aug * 3 <= e_lead
    # the weights stay bounded (sigma-modification)
    assert np.isfinite(aug["w_norm"]).all() and aug["w_norm"].max() < 100


def test_fig6_recovers_nominal_response(fig6):
    aug, lead = fig6
    m = phase_mask(aug["t"], [(20.0, 30.0)])
    e_aug, e_lead = (rms(s["y"] - s["y_nom"], m) for s in (aug, lead))
    print(f"fig6 rms(y - y_nom), [20, 30) s: augmented {e_aug:.5f} rad, lead alone {e_lead:.5f} rad")
    assert e_aug < e_lead
    assert e_aug * 3 <= e_lead


def test_fig6_removes_steady_state_error(fig6):
    aug, lead = fig6
    settled = [(t0 - 1.0, t0) for t0 in (5.0, 10.0, 15.0, 20.0, 25.0, 30.0)]
    m = phase_mask(aug["t"], settled)
    e_aug, e_lead = (rms(s["y"] - s["y_c"], m) for s in (aug, lead))
    print(f"fig6 rms steady-state error, settled windows: augmented {e_aug:.6f} rad, lead alone {e_lead:.6f} rad")
    assert e_aug * 10 <= e_lead
    assert e_aug < np.radians(0.1)
    assert e_lead > np.radians(1.0)  # the lead alone: "a large steady-state error"
