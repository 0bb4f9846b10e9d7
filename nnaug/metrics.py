"""Figures of merit computed from a trajectory, the same for metrics.json and the report."""

from __future__ import annotations

import numpy as np


def phase_mask(t: np.ndarray, intervals) -> np.ndarray:
    """Samples of ``t`` inside any of the ``[t0, t1)`` intervals."""
    mask = np.zeros(t.shape, dtype=bool)
    for t0, t1 in intervals:
        mask |= (t >= t0) & (t < t1)
    return mask


def rms(x: np.ndarray, mask: np.ndarray) -> float:
    """Root mean square of ``x`` over the samples in ``mask``."""
    return float(np.sqrt(np.mean(x[mask] ** 2))) if mask.any() else float("nan")


def amplitude_at(t: np.ndarray, x: np.ndarray, omega: float, mask: np.ndarray) -> float:
    r"""Amplitude of the component of ``x`` at ``omega`` (rad/s) over ``mask``.

    Least-squares fit of :math:`a\sin\omega t + b\cos\omega t + c + d\,t`; returns
    :math:`\sqrt{a^2+b^2}`.
    """
    tm, xm = t[mask], x[mask]
    if tm.size < 4:
        return float("nan")
    basis = np.stack([np.sin(omega * tm), np.cos(omega * tm), np.ones_like(tm), tm - tm.mean()], 1)
    coef, *_ = np.linalg.lstsq(basis, xm, rcond=None)
    return float(np.hypot(coef[0], coef[1]))


def run_metrics(sig: dict[str, np.ndarray], phases: dict, frequencies=()) -> dict:
    """Per-phase metrics of one member (signals of shape (T,)).

    For each phase: ``rms_y_ynom`` = rms(y - y_nom), ``rms_y_yc`` = rms(y - y_c),
    ``rms_ytilde`` = rms(y_m - y), ``max_abs_u``, and ``amp_y@w`` = amplitude of y at each of
    ``frequencies``. Angles in rad, voltages in V.
    """
    t = sig["t"]
    out: dict[str, dict] = {}
    for name, intervals in phases.items():
        m = phase_mask(t, intervals)
        entry = {
            "rms_y_ynom": rms(sig["y"] - sig["y_nom"], m),
            "rms_y_yc": rms(sig["y"] - sig["y_c"], m),
            "rms_ytilde": rms(sig["y_m"] - sig["y"], m),
            "max_abs_u": float(np.max(np.abs(sig["u"][m]))) if m.any() else float("nan"),
        }
        for w in frequencies:
            entry[f"amp_y@{w:g}"] = amplitude_at(t, sig["y"], float(w), m)
        out[name] = entry
    return out


def ratios(adaptive: dict, baseline: dict) -> dict:
    """Each per-phase metric of the augmented run divided by the linear controller's alone."""
    return {ph: {k: (v / baseline[ph][k] if baseline[ph][k] else float("nan")) for k, v in d.items()}
            for ph, d in adaptive.items()}
