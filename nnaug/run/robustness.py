r"""The robustness summary of a batch run with the linear controller alone: how each metric is distributed over
the members, with and without the adaptive element, and how often the element improves it.

For each phase and metric :math:`m` (:func:`nnaug.metrics.run_metrics`) and members :math:`b = 1 \dots B`:

.. math::
    \mathrm{median},\ \mathrm{p90} = Q_{0.5},\ Q_{0.9}\{m_b\}, \qquad \mathrm{worst} = \max_b m_b,
    \qquad \mathrm{improved} = \frac{1}{B}\,\#\{b : m_b^{with} < m_b^{without}\}

with the quantiles :math:`Q_q` taken as numpy's ``method="higher"``: the value of a member, the smallest one
that at least a fraction :math:`q` of the members do not exceed. A member that diverged (with or without
the element) counts as :math:`m_b = +\infty` in every phase of that run: it is the worst, it moves the
quantiles up, and it is never improved (metrics.json writes infinity as null). A metric undefined for some
member (NaN: a phase outside the simulated time) makes every entry of that metric NaN (null).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["QUANTILES", "member_values", "distribution", "robustness"]

#: the quantiles of the summary, by name
QUANTILES = {"median": 0.5, "p90": 0.9}


def member_values(members: list[dict], group: str, phase: str, metric: str) -> np.ndarray:
    r"""``members[b][group][phase][metric]`` (group ``phases``: with the element, ``baseline``: without) for
    each member, :math:`+\infty` where that run of the member diverged, NaN where the metric is missing."""
    return np.array([_value(m, group, phase, metric) for m in members])


def _value(member: dict, group: str, phase: str, metric: str) -> float:
    if member["status" if group == "phases" else "baseline_status"] == "diverged":
        return math.inf
    value = member[group][phase].get(metric)
    return math.nan if value is None else float(value)


def distribution(x: np.ndarray) -> dict[str, float]:
    """Median, 90th percentile (:data:`QUANTILES`, ``method="higher"``) and worst (largest) of ``x``."""
    out = {name: float(np.quantile(x, q, method="higher")) for name, q in QUANTILES.items()}
    out["worst"] = float(np.max(x))
    return out


def robustness(members: list[dict]) -> dict:
    """The ``robustness`` section of a batch's ``metrics.json``, from its ``members`` (each with ``phases``,
    ``baseline``, ``status`` and ``baseline_status``): the counts, then per phase and metric the distribution
    ``with`` and ``without`` the element and the fraction ``improved``."""
    phases: dict[str, dict] = {}
    for phase, metrics in members[0]["phases"].items():
        phases[phase] = {}
        for metric in metrics:
            with_, without = (member_values(members, g, phase, metric) for g in ("phases", "baseline"))
            defined = not (np.isnan(with_).any() or np.isnan(without).any())
            phases[phase][metric] = {"with": distribution(with_), "without": distribution(without),
                                     "improved": float(np.mean(with_ < without)) if defined else math.nan}
    return {"n_members": len(members), "diverged_with": sum(m["status"] == "diverged" for m in members),
            "diverged_without": sum(m["baseline_status"] == "diverged" for m in members), "phases": phases}
