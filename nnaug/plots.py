"""Paper-style figures of a run (Figs. 6 and 7): output against command and y_nom, and the control."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def response_figure(sig: dict[str, np.ndarray], baseline: dict[str, np.ndarray] | None, title: str,
                    adaptive_windows=()):
    """Output (deg) and control voltage (V) against time, with and without the adaptive element.

    ``sig`` and ``baseline`` hold (T,) arrays; ``baseline`` is the linear controller alone.
    """
    t = sig["t"]
    fig, (ax_y, ax_u) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, height_ratios=[2, 1])
    deg = np.degrees
    ax_y.plot(t, deg(sig["y_c"]), color="0.3", lw=1.0, ls="--", label="command $y_c$")
    ax_y.plot(t, deg(sig["y_nom"]), color="tab:green", lw=1.2, label="ideal $y_{nom}$")
    if baseline is not None:
        ax_y.plot(t, deg(baseline["y"]), color="tab:red", lw=0.9, alpha=0.8, label="$y$, linear controller alone")
        ax_u.plot(t, baseline["u"], color="tab:red", lw=0.7, alpha=0.8, label="linear controller alone")
    ax_y.plot(t, deg(sig["y"]), color="tab:blue", lw=1.0, label="$y$, augmented" if baseline is not None else "$y$")
    ax_u.plot(t, sig["u"], color="tab:blue", lw=0.7, label="augmented" if baseline is not None else "$u$")
    for ax in (ax_y, ax_u):
        for t0, t1 in adaptive_windows:
            ax.axvspan(max(t0, t[0]), min(t1, t[-1]), color="tab:blue", alpha=0.06, lw=0)
        ax.grid(alpha=0.3)
    ax_y.set_ylabel("output angle $y$ (deg)")
    ax_u.set_ylabel("control $u$ (V)")
    ax_u.set_xlabel("time (s)")
    ax_y.set_title(title + ("  (shaded: adaptive element on)" if adaptive_windows else ""))
    ax_y.legend(loc="upper left", fontsize=8, ncol=2)
    ax_u.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def save_figure(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
