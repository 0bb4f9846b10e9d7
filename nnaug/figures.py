"""Paper-style figures of a run (Figs. 6 and 7): output against command and y_nom, and the control;
and the tracking error with the weight norm. For a plant ensemble, the envelope of the output over the
members and the histogram of the per-member ratio of a metric with and without the element.

Drawn with matplotlib's object-oriented API on figures of their own (no ``pyplot``), so that importing
this module leaves the user's backend alone (notebooks included).
"""

from __future__ import annotations

import io
import warnings

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import LogFormatter
from PIL import Image

__all__ = ["response_figure", "error_figure", "ensemble_figure", "envelope", "running_rms", "png"]

AUGMENTED, BASELINE = "tab:blue", "tab:red"
#: colours of a saved PNG: a palette keeps a line plot ~3x smaller than RGBA, with no visible loss
PALETTE = 128
#: the output of the linear controller alone is left out when it swings this many times wider than the augmented
CLIP = 4.0
#: floor of the log axis of the running rms (deg): an exact zero stays on the chart
RMS_FLOOR = 1e-4


class _PlainLog(LogFormatter):
    """Log-axis labels as plain numbers (0.1, 2, 100), not powers of ten."""

    def _num_to_string(self, x, vmin, vmax):
        return f"{x:g}"


def _legend_above(ax, extra) -> None:
    """The legend in a band above ``ax``, so that it hides no data."""
    ax.legend(handles=ax.get_legend_handles_labels()[0] + extra, loc="lower left", bbox_to_anchor=(0, 1.01, 1, 0.1),
              mode="expand", ncol=3, fontsize=8, frameon=False, borderaxespad=0)


def _schedule(axes, runs, adaptive_windows, linear_on: float) -> list:
    """Time axis over the longest of ``runs``, the adaptive windows shaded and the linear
    controller's switch-on marked; returns the legend handles of those marks."""
    t = max((s["t"] for s in runs if s is not None), key=len)
    axes[-1].set_xlim(t[0], t[-1])
    handles = []
    for ax in axes:
        for t0, t1 in adaptive_windows:
            ax.axvspan(max(t0, t[0]), min(t1, t[-1]), color=AUGMENTED, alpha=0.07, lw=0)
        if linear_on > t[0]:
            ax.axvline(linear_on, color="0.3", lw=0.9, ls="-.")
        ax.grid(alpha=0.3)
    if adaptive_windows:
        handles.append(Patch(color=AUGMENTED, alpha=0.15, label="adaptive element on"))
    if linear_on > t[0]:
        handles.append(Line2D([], [], color="0.3", lw=0.9, ls="-.", label="linear controller on"))
    return handles


def response_figure(sig: dict[str, np.ndarray], baseline: dict[str, np.ndarray] | None, title: str,
                    adaptive_windows=(), linear_on: float = 0.0):
    """Output (deg) and control voltage (V) against time, with and without the adaptive element.

    ``sig`` and ``baseline`` hold (T,) arrays (each its own ``t``: a run that diverged stops early);
    ``baseline`` is the linear controller alone, drawn dashed as in the paper. The control panel
    uses the same colours and line styles. When the actuator saturated (:math:`\\delta \\ne u`), as
    in Figs. 8-11, the plant model output :math:`y_m`, the applied control :math:`\\delta` and the
    hedge :math:`u_h` are drawn too. When the output of the linear controller alone swings more
    than :data:`CLIP` times wider than the augmented run's, it is left out of the output panel (the
    legend gives its peak; :func:`error_figure` draws it on a log scale).
    """
    t = sig["t"]
    fig = Figure(figsize=(9, 6))
    ax_y, ax_u = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    deg = np.degrees
    saturated = not np.array_equal(sig["delta"], sig["u"])
    own = np.concatenate([deg(sig[k]) for k in ("y", "y_c", "y_nom", *(("y_m",) if saturated else ()))])
    peak = np.nanmax(np.abs(deg(baseline["y"]))) if baseline is not None else 0.0
    wide = peak > CLIP * np.nanmax(np.abs(own))
    ax_y.plot(t, deg(sig["y_c"]), color="0.2", lw=1.0, label="command $y_c$")
    if baseline is not None:
        label = "$y$, linear controller alone" + (f": up to {peak:.3g}°, off this scale" if wide else "")
        ax_y.plot(baseline["t"], np.full_like(baseline["t"], np.nan) if wide else deg(baseline["y"]), color=BASELINE,
                  lw=0.9, ls="--", label=label)
        ax_u.plot(baseline["t"], baseline["u"], color=BASELINE, lw=0.7, ls="--")
    ax_y.plot(t, deg(sig["y"]), color=AUGMENTED, lw=1.2, label="$y$, augmented" if baseline is not None else "$y$")
    ax_u.plot(t, sig["u"], color=AUGMENTED, lw=0.7, label="commanded $u$")
    ax_y.plot(t, deg(sig["y_nom"]), color="tab:green", lw=0.9, label="ideal (model) response $y_{nom}$")
    if saturated:  # as in Figs. 8-11: the model, the actuator and the hedge
        ax_y.plot(t, deg(sig["y_m"]), color="tab:purple", lw=0.9, ls=":", label="plant model $y_m$, augmented")
        ax_u.plot(t, sig["delta"], color="0.15", lw=0.8, zorder=1.9, label=r"applied $\delta = g(u)$")
        if np.any(sig["u_h"]):
            ax_u.plot(t, sig["u_h"], color="tab:orange", lw=0.7, label="hedge $u_h$")
        ax_u.legend(loc="upper right", fontsize=8, ncol=2, framealpha=0.9)
    extra = _schedule((ax_y, ax_u), (sig, baseline), adaptive_windows, linear_on)
    ax_y.set_ylabel("output angle $y$ (deg)")
    ax_u.set_ylabel("control $u$ (V)")
    ax_u.set_xlabel("time (s)")
    fig.suptitle(title)
    _legend_above(ax_y, extra)
    fig.tight_layout()
    return fig


def running_rms(t: np.ndarray, x: np.ndarray, window: float) -> np.ndarray:
    """rms of ``x`` over the trailing ``window`` seconds at each sample (fewer samples at the start)."""
    n = max(1, round(window / (t[1] - t[0]))) if len(t) > 1 else 1
    c = np.concatenate([[0.0], np.cumsum(x.astype(np.float64) ** 2)])
    k = np.arange(1, len(x) + 1)
    lo = np.maximum(k - n, 0)
    return np.sqrt((c[k] - c[lo]) / (k - lo))


def error_figure(sig: dict[str, np.ndarray], baseline: dict[str, np.ndarray] | None, title: str,
                 adaptive_windows=(), linear_on: float = 0.0, window: float = 1.0):
    r"""Running rms over ``window`` s (at most a tenth of the run; deg, log scale, from one window
    in) of :math:`y - y_{nom}` with and without the adaptive element and of the model error
    :math:`y_m - y` with it; below, the weight norm :math:`\|\hat W\|`. Without adaptive windows
    (the element never on), :math:`y - y_{nom}` alone."""
    t = sig["t"]
    window = min(window, (t[-1] - t[0]) / 10)
    adaptive = bool(adaptive_windows)
    fig = Figure(figsize=(9, 5 if adaptive else 3.6))
    axes = fig.subplots(2 if adaptive else 1, 1, sharex=True, height_ratios=[2, 1] if adaptive else None,
                        squeeze=False)
    ax_e = axes[0, 0]
    with_ = ", augmented" if baseline is not None else ""
    curves = [(baseline, "y", "y_nom", BASELINE, "--", "$y - y_{nom}$, linear controller alone"),
              (sig, "y", "y_nom", AUGMENTED, "-", f"$y - y_{{nom}}${with_}")]
    if adaptive:
        curves.append((sig, "y_m", "y", "tab:purple", ":", f"model error $y_m - y${with_}"))
    finite = False
    for s, a, b, color, ls, label in curves:
        if s is not None:
            full = s["t"] >= t[0] + window
            e = np.maximum(np.degrees(running_rms(s["t"], s[a] - s[b], window))[full], RMS_FLOOR)
            ax_e.plot(s["t"][full], e, color=color, ls=ls, lw=1.1, label=label)
            finite |= bool(np.isfinite(e).any())
    if adaptive:
        axes[1, 0].plot(t, sig["w_norm"], color=AUGMENTED, lw=1.0)
        axes[1, 0].set_ylabel(r"weight norm $\|\hat W\|$")
    extra = _schedule(axes[:, 0], (sig, baseline), adaptive_windows, linear_on)
    if finite:  # a log axis needs data; ticks in plain numbers (0.1, 2, 10), not 10^k
        ax_e.set_yscale("log")
        ax_e.yaxis.set_major_formatter(_PlainLog())
        ax_e.yaxis.set_minor_formatter(_PlainLog(labelOnlyBase=False, minor_thresholds=(1, 0.6)))
    ax_e.set_ylabel(f"rms over {window:.3g} s (deg)")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title)
    _legend_above(ax_e, extra)
    fig.tight_layout()
    return fig


def envelope(y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum, median and maximum over the members (rows) of ``y`` (B, T) at each sample, the NaN samples
    of a diverged member left out (NaN where every member has diverged)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN sample
        return np.nanmin(y, 0), np.nanmedian(y, 0), np.nanmax(y, 0)


def ensemble_figure(sig: dict[str, np.ndarray], baseline: dict[str, np.ndarray], ratios: dict[str, np.ndarray],
                    title: str, adaptive_windows=(), linear_on: float = 0.0):
    r"""The output of a batch over its members against time, and the per-member ratios of metrics.

    Above: the envelope (:func:`envelope`: the min-max band and the median line) of :math:`y` (deg) over
    the members with the adaptive element (``sig``, (B, T) signals) and without (``baseline``), with
    :math:`y_c` and :math:`y_{nom}` (their median over the members). Below, one panel per entry of
    ``ratios`` (label -> the finite per-member ratios :math:`m^{with}_b / m^{without}_b`): their histogram
    on log-spaced bins, with the ratio 1 (no change) marked.
    """
    t, deg = sig["t"], np.degrees
    fig = Figure(figsize=(9, 7))
    grid = fig.add_gridspec(2, max(1, len(ratios)), height_ratios=[3, 2])
    ax_y = fig.add_subplot(grid[0, :])
    ax_y.plot(t, deg(sig["y_c"]), color="0.2", lw=1.0, label="command $y_c$")
    sides = ((baseline, BASELINE, "--", "linear controller alone"), (sig, AUGMENTED, "-", "augmented"))
    for s, color, ls, label in sides:
        lo, mid, hi = envelope(deg(s["y"]))
        ax_y.fill_between(s["t"], lo, hi, color=color, alpha=0.2, lw=0, label=f"$y$ min-max, {label}")
        ax_y.plot(s["t"], mid, color=color, lw=1.1, ls=ls, label=f"$y$ median, {label}")
    ax_y.plot(t, envelope(deg(np.atleast_2d(sig["y_nom"])))[1], color="tab:green", lw=0.9,
              label="ideal (model) response $y_{nom}$")
    extra = _schedule((ax_y,), (sig, baseline), adaptive_windows, linear_on)
    ax_y.set_ylabel("output angle $y$ (deg)")
    ax_y.set_xlabel("time (s)")
    _legend_above(ax_y, extra)
    for i, (label, r) in enumerate(ratios.items()):
        ax = fig.add_subplot(grid[1, i])
        r = r[np.isfinite(r) & (r > 0)]
        if r.size:
            lo, hi = r.min(), r.max()
            ax.hist(r, bins=np.geomspace(lo / 1.05, hi * 1.05, 21), color=AUGMENTED, alpha=0.8)
            ax.set_xscale("log")
            ax.xaxis.set_major_formatter(_PlainLog())
            ax.xaxis.set_minor_formatter(_PlainLog(labelOnlyBase=False, minor_thresholds=(1, 0.6)))
        else:
            ax.text(0.5, 0.5, "no member with a finite ratio", transform=ax.transAxes, ha="center", color="0.3")
        ax.axvline(1.0, color="0.3", lw=0.9, ls=":")
        ax.set_xlabel(f"{label}: with / without the element")
        ax.set_ylabel("members")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def png(fig: Figure, dpi: int = 100) -> bytes:
    """``fig`` as a palette PNG, drawn by Agg and encoded once (not saved as RGBA and decoded again)."""
    shown, canvas = fig.dpi, FigureCanvasAgg(fig)
    fig.set_dpi(dpi)
    try:
        canvas.draw()
        img = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    finally:
        fig.set_dpi(shown)  # as savefig leaves it
    out = io.BytesIO()
    img.convert("RGB").quantize(colors=PALETTE).save(out, format="png")  # not optimize=True: slower
    return out.getvalue()
