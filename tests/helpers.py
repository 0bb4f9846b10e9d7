"""Test helpers: build loops from the paper's blocks, run them, and exact continuous references.

Every reference here is computed independently of the code under test (python-control on the
continuous blocks, scipy, closed forms); the helpers only remove boilerplate.
"""

from __future__ import annotations

import contextlib

import control as ct
import numpy as np
import torch

from nnaug.approximators import GaussianRBF
from nnaug.features import DelayedIO
from nnaug.linear import error_compensator, lead_controller, plant_model, spr_filter
from nnaug.loop import AugmentedLoop
from nnaug.plant import TorsionalPendulum
from nnaug.update_laws import SigmaModification

DT = 1e-3

#: paper constants (design.md sections 2 and 3)
J, K_SHAFT, B_DAMP, K_VT, K_D = 0.010381, 2.6574, 0.0018540, 0.42, 0.05
K_N, C_MODEL = 13.49, 0.1786
LEAD_FIG6 = dict(K1=0.67, a1=4.8, b1=0.1786)  # omega_n = 3 on the model
LEAD_FIG7 = dict(K1=1.853, a1=8.0, b1=0.1786)  # omega_n = 5 on the model


def make_loop(plant=None, controller=None, model=None, compensator=None, spr=None, features=None,
              approximator=None, update_law=None, dt=DT, realign=True, seed=0) -> AugmentedLoop:
    """An :class:`AugmentedLoop` of the paper's collocated design, any block replaceable."""
    features = features or DelayedIO()
    return AugmentedLoop(
        plant=plant or TorsionalPendulum(),
        model=model or plant_model(),
        controller=controller or lead_controller(**LEAD_FIG7),
        compensator=compensator or error_compensator(),
        spr=spr or spr_filter(),
        features=features,
        approximator=approximator or GaussianRBF(features.n_eta, seed=seed),
        update_law=update_law or SigmaModification(),
        dt=dt,
        realign=realign,
    )


def grid(t_final: float, dt: float = DT) -> torch.Tensor:
    return torch.arange(round(t_final / dt), dtype=torch.float64) * dt


def schedule(t: torch.Tensor, linear=True, adaptive=False):
    """``linear_on``/``adaptive_on`` (T,) from a bool or a predicate on ``t``."""
    def mask(spec):
        if isinstance(spec, bool):
            return torch.full_like(t, spec, dtype=torch.bool)
        return spec(t)
    return mask(linear), mask(adaptive)


def run(loop, t, y_c, V_d=None, linear=True, adaptive=False, batch=1, record_every=1, squeeze=True):
    """Run the loop; returns ``(signals, trajectory)``, the signals of member 0 as (T,) if ``squeeze``."""
    V_d = torch.zeros_like(t) if V_d is None else V_d
    lin, ad = schedule(t, linear, adaptive)
    traj = loop.run(t, y_c, V_d, lin, ad, batch=batch, record_every=record_every)
    if not squeeze:
        return traj.signals, traj
    return {k: (v[0] if v.ndim == 2 else v) for k, v in traj.signals.items()}, traj


def square_wave(t: torch.Tensor, high: float, low: float, period: float) -> torch.Tensor:
    """Square wave written out here (not nnaug.signals): ``high`` first half period, ``low`` second."""
    tn = t.numpy()
    return torch.as_tensor(np.where(np.mod(tn, period) < period / 2, high, low))


def zoh_response(sys: ct.StateSpace, t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Exact response of a continuous SISO system at the samples ``t`` (uniform) to the input that
    holds ``u[k]`` on ``[t[k], t[k+1])``, from rest.

    python-control's continuous ``forced_response`` interpolates the input linearly between
    samples, which is exact for a constant input: the response is the superposition of its step
    responses, shifted to each jump of ``u``.
    """
    s = np.asarray(ct.forced_response(sys, t, np.ones_like(t)).outputs).reshape(-1)
    jumps = np.diff(np.concatenate([[0.0], u]))
    y = np.zeros_like(t)
    for j in np.flatnonzero(jumps):
        y[j:] += jumps[j] * s[: len(t) - j]
    return y


def sampled_response(sys: ct.StateSpace, dt: float, t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Response of ``control.c2d(sys, dt, 'zoh')`` to ``u`` from rest, all outputs (n_out, T)."""
    out = ct.forced_response(ct.c2d(sys, dt, "zoh"), t, u).outputs
    return np.atleast_2d(out)


def rel_rms(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.sqrt(np.mean((x - ref) ** 2)) / np.sqrt(np.mean(ref**2)))


@contextlib.contextmanager
def hydra_compose(overrides=(), config_name="config"):
    """Hydra's compose API on the package's configs; yields the composed config."""
    from hydra import compose, initialize_config_dir

    import nnaug.app  # registers the ${deg:...} resolver

    with initialize_config_dir(config_dir=nnaug.app.config_dir(), version_base="1.3"):
        yield compose(config_name=config_name, overrides=list(overrides))
