"""Batched runs: per-member values of scalar parameters, given as lists or ranges, as a grid or zipped.

``batch.values`` maps config keys to per-member values::

    nnaug experiment=fig7 batch.mode=grid \\
        '+batch.values={update_law.gamma: [50, 100, 200], seed: "range(0, 4)"}'

gives 3 x 4 = 12 members; ``batch.mode=zip`` pairs equal-length lists instead. A value is a list,
or one of ``range(start, stop[, step])``, ``linspace(start, stop, n)``, ``logspace(a, b, n)``
(``10**a`` to ``10**b``).
"""

import itertools
import re

import numpy as np
from omegaconf import DictConfig, OmegaConf

from nnaug import metrics as M

#: parameters that can differ between the members of one batch
PER_MEMBER = ("seed", "update_law.gamma", "update_law.gamma_v", "update_law.sigma", "approximator.width",
              "plant.coulomb", "plant.stiction", "disturbance_gain")

_FORM = re.compile(r"^\s*(range|linspace|logspace)\((.*)\)\s*$")


def parse_values(key: str, spec) -> list:
    """The list of values one key takes across the members."""
    if isinstance(spec, str):
        match = _FORM.match(spec)
        if not match:
            raise ValueError(f"batch.values.{key}={spec!r}: allowed a list, range(a, b[, step]), "
                             "linspace(a, b, n) or logspace(a, b, n)")
        form, args = match.group(1), [float(a) for a in match.group(2).split(",")]
        if form == "range":
            values = list(np.arange(*args)) if 1 <= len(args) <= 3 else []
            if not values:
                raise ValueError(f"batch.values.{key}={spec!r}: the range is empty")
            return [int(v) for v in values] if all(float(a).is_integer() for a in args) else [float(v) for v in values]
        if len(args) != 3 or not float(args[2]).is_integer() or args[2] < 1:
            raise ValueError(f"batch.values.{key}={spec!r}: {form} takes (start, stop, n) with n >= 1")
        space = np.linspace if form == "linspace" else np.logspace
        return [float(v) for v in space(args[0], args[1], int(args[2]))]
    values = list(spec) if isinstance(spec, (list, tuple)) or OmegaConf.is_list(spec) else [spec]
    if not values:
        raise ValueError(f"batch.values.{key}: empty")
    return values


def _flatten(d, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        else:
            out[name] = v
    return out


def members(cfg: DictConfig) -> tuple[int, dict[str, list]]:
    """Number of members and each per-member key's values, from ``batch.values`` and ``batch.mode``."""
    values = OmegaConf.select(cfg, "batch.values")
    spec = _flatten(OmegaConf.to_container(values, resolve=True)) if values is not None else {}
    for key in spec:
        if key not in PER_MEMBER:
            raise ValueError(f"batch.values.{key}: not a per-member parameter; allowed: {', '.join(PER_MEMBER)}")
    lists = {key: parse_values(key, v) for key, v in spec.items()}
    mode = OmegaConf.select(cfg, "batch.mode", default="grid")
    if mode == "grid":
        combos = list(itertools.product(*lists.values())) if lists else [()]
        columns = {key: [c[i] for c in combos] for i, key in enumerate(lists)}
    elif mode == "zip":
        lengths = {len(v) for v in lists.values()}
        if len(lengths) > 1:
            raise ValueError(f"batch.mode=zip: the lists have different lengths {sorted(lengths)}")
        columns = lists
    else:
        raise ValueError(f"batch.mode={mode!r}: allowed 'grid', 'zip'")
    if not lists:
        return int(cfg.sim.batch or 1), {}
    n = len(next(iter(columns.values())))
    if cfg.sim.batch not in (None, 1, n):
        raise ValueError(f"sim.batch={cfg.sim.batch}: batch.values give {n} members")
    return n, columns


def apply(cfg: DictConfig, columns: dict[str, list], n_members: int | None = None) -> DictConfig:
    """A copy of ``cfg`` with each per-member key set to its list of values (and ``sim.batch``)."""
    out = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    if n_members is not None:
        OmegaConf.update(out, "sim.batch", n_members, merge=False)
    for key, values in columns.items():
        if key != "disturbance_gain":
            OmegaConf.update(out, key, values, merge=False)
    return out


def member_table(signals: dict[str, np.ndarray], status: list[str], t_diverged: list, columns: dict[str, list],
                 phases: dict, frequencies, rank_by: str, rank_phase: str | None, n_best: int) -> dict:
    """Per-member metrics of a batch and the ``n_best`` members by ``rank_by`` (smaller is better).

    Each member's metrics (:func:`nnaug.metrics.run_metrics`) cover its samples before it diverged;
    diverged members are never ranked. ``rank_phase`` null: the scenario's last phase.
    """
    phase = rank_phase or list(phases)[-1]
    rows = []
    for b, st in enumerate(status):
        sig = {k: (v[b] if v.ndim == 2 else v) for k, v in signals.items()}
        if st == "diverged":
            n = int(np.searchsorted(sig["t"], t_diverged[b]))
            sig = {k: v[:n] for k, v in sig.items()}
        rows.append({"member": b, "values": {k: v[b] for k, v in columns.items()}, "status": st,
                     "t_diverged": t_diverged[b], "w_norm_final": float(sig["w_norm"][-1]) if len(sig["t"]) else None,
                     "phases": M.run_metrics(sig, phases, frequencies)})
    ranked = sorted((r for r in rows if r["status"] == "ok" and np.isfinite(r["phases"][phase][rank_by])),
                    key=lambda r: r["phases"][phase][rank_by])
    best = [{"member": r["member"], "values": r["values"], f"{phase}.{rank_by}": r["phases"][phase][rank_by]}
            for r in ranked[:n_best]]
    return {"members": rows, "best": best, "n_diverged": status.count("diverged")}
