"""Validation of a configuration when a run starts: the type, range and relations of every value.

:func:`validate` raises :class:`ConfigError`, whose message is one line that names the key, the
value and what is allowed. A rule applies to the keys a configuration has (a group option without
the key skips it); the keys the app itself reads are required.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fnmatch import fnmatchcase
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from nnaug import batch

#: most samples of one run (each is held in memory: ~0.3 kB a sample)
MAX_SAMPLES = 10**7
#: largest sim.dt times the fastest plant pole: RK4 damps an undamped mode by < 1e-4 a step there
MAX_POLE_DT = 0.5
#: most delayed samples of each signal in eta, and most neurons (memory)
MAX_WINDOW, MAX_NEURONS = 1000, 10_000
#: keys the app reads, whatever the group options
REQUIRED = ("name", "seed", "sim.dt", "sim.t_final", "sim.dtype", "sim.device", "sim.threads", "sim.divergence_bound",
            "adaptive.enabled", "adaptive.realign", "baseline", "metrics.frequencies", "tensorboard.every",
            "checks.strict", "checks.r", "plant", "model", "controller", "compensator", "spr", "features",
            "approximator", "update_law", "scenario")
#: the blocks, in the order they are built
GROUPS = ("plant", "model", "controller", "compensator", "spr", "features", "approximator", "update_law", "scenario")


class ConfigError(ValueError):
    """A refused configuration value; ``str(err)`` is one line."""

    status = "invalid"


def _show(value: Any) -> str:
    """A value as it is written in an override: ``null``, ``true``, ``'abc'``, ``[1.0, 2.0]``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    text = repr(value) if isinstance(value, (str, dict)) else str(value)
    return text if len(text) <= 80 else text[:77] + "..."


def refuse(key: str, value: Any, allowed: str) -> ConfigError:
    """The error for ``key=value``: ``allowed`` says what would be accepted."""
    return ConfigError(f"{key}={_show(value)}: {allowed}")


@dataclass(frozen=True)
class Rule:
    """What a value may be: ``test(value)`` and its description."""

    allowed: str
    test: Callable[[Any], bool]


def _real(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _finite(x) -> bool:
    return _real(x) and math.isfinite(x)


def _int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def number(low: float = -math.inf, strict: bool = False, nonzero: bool = False) -> Rule:
    """A finite number ``>= low`` (``> low`` if ``strict``), or ``!= 0``."""
    if nonzero:
        return Rule("must be a finite number != 0", lambda x: _finite(x) and x != 0)
    if low == -math.inf:
        return Rule("must be a finite number", _finite)
    op = ">" if strict else ">="
    return Rule(f"must be a finite number {op} {low:g}", lambda x: _finite(x) and (x > low if strict else x >= low))


def integer(low: int, high: int) -> Rule:
    return Rule(f"must be an integer in [{low}, {high}]", lambda x: _int(x) and low <= x <= high)


def choice(*options) -> Rule:
    return Rule("must be one of " + ", ".join(_show(o) for o in options),
                lambda x: any(type(x) is type(o) and x == o for o in options))


def optional(rule: Rule) -> Rule:
    return Rule(rule.allowed + ", or null", lambda x: x is None or rule.test(x))


def list_of(rule: Rule, min_len: int = 0) -> Rule:
    each = rule.allowed.removeprefix("must be ")
    size = f" of {min_len} or more" if min_len else ""
    return Rule(f"must be a list{size}, each {each}",
                lambda x: isinstance(x, list) and len(x) >= min_len and all(rule.test(v) for v in x))


def scalar_or_list(rule: Rule, length: int | None = None) -> Rule:
    size = f"{length} " if length else ""
    return Rule(f"{rule.allowed}, or a list of {size}such",
                lambda x: rule.test(x) or (isinstance(x, list) and len(x) == (length or len(x)) > 0
                                           and all(rule.test(v) for v in x)))


def _is_interval(x) -> bool:
    return (isinstance(x, list) and len(x) == 2 and all(_real(v) and not math.isnan(v) for v in x)
            and 0 <= x[0] < x[1] and math.isfinite(x[0]))


INTERVAL = "[t0, t1] with 0 <= t0 < t1 (t1 may be inf)"
BOOLEAN = Rule("must be true or false", lambda x: isinstance(x, bool))
POLYNOMIAL = Rule("must be a list of finite numbers, the first != 0",
                  lambda x: isinstance(x, list) and len(x) > 0 and all(_finite(v) for v in x) and x[0] != 0)
POSITIVE, NONNEGATIVE, FINITE = number(0, strict=True), number(0), number()
#: a block's copy of another group (``model: ${model}``), validated where it is defined
COPY = Rule("", lambda x: True)


def _device(x) -> bool:
    try:
        dev = torch.device(x)
    except (RuntimeError, TypeError):
        return False
    return dev.type == "cpu" or (dev.type == "cuda" and torch.cuda.is_available()
                                 and (dev.index or 0) < torch.cuda.device_count())


#: rules by key (fnmatch patterns; the first that matches applies)
RULES: dict[str, Rule] = {
    "name": Rule("must be a non-empty string", lambda x: isinstance(x, str) and x.strip() != ""),
    "seed": integer(0, 2**63 - 1),
    "sim.dt": POSITIVE,
    "sim.t_final": POSITIVE,
    "sim.dtype": choice("float64", "float32"),
    "sim.device": Rule("must be cpu, or cuda[:i] where CUDA is available", _device),
    "sim.threads": optional(integer(0, 1024)),
    "sim.batch": integer(1, MAX_SAMPLES),
    "sim.record_every": integer(1, MAX_SAMPLES),
    "sim.divergence_bound": optional(Rule("must be a number > 0", lambda x: _real(x) and x > 0)),
    "batch.mode": choice("grid", "zip"),
    "batch.values.*": COPY,  # checked by nnaug.batch.members
    "batch.rank_by": Rule("must be a metric name", lambda x: isinstance(x, str) and x != ""),
    "batch.rank_phase": optional(Rule("must be a phase name", lambda x: isinstance(x, str) and x != "")),
    "batch.best": integer(0, MAX_SAMPLES),
    "actuator.limit": optional(POSITIVE),
    "hedge.enabled": BOOLEAN,
    "adaptive.enabled": BOOLEAN,
    "adaptive.realign": BOOLEAN,
    "baseline": BOOLEAN,
    "metrics.frequencies": list_of(POSITIVE),
    "tensorboard.every": POSITIVE,
    "tensorboard.weights_every": NONNEGATIVE,
    "checks.strict": BOOLEAN,
    "checks.r": integer(1, 10),
    "plant.J": scalar_or_list(POSITIVE, 3),
    "plant.K": POSITIVE,
    "plant.B": NONNEGATIVE,
    "plant.K_vt": number(nonzero=True),
    "plant.K_d": FINITE,
    "plant.coulomb": NONNEGATIVE,
    "plant.stiction": NONNEGATIVE,
    "plant.output_disk": choice(1, 2, 3),
    "plant.integrator": choice("rk4", "zoh"),
    "model.K_n": number(nonzero=True),
    "model.c": NONNEGATIVE,
    "model.J": scalar_or_list(POSITIVE, 3),
    "model.K": POSITIVE,
    "model.B": NONNEGATIVE,
    "model.K_vt": number(nonzero=True),
    "controller.model.*": COPY,
    "controller.K1": NONNEGATIVE,
    "controller.a1": POSITIVE,
    "controller.b1": NONNEGATIVE,
    "controller.K_i": NONNEGATIVE,
    "controller.q_y": NONNEGATIVE,
    "controller.q_dy": NONNEGATIVE,
    "controller.rho": POSITIVE,
    "controller.w": NONNEGATIVE,
    "controller.v": POSITIVE,
    "compensator.poles": Rule("must be a list of poles, each a finite number or a pair [re, im]",
                              lambda x: isinstance(x, list) and len(x) > 0 and all(
                                  _finite(p) or (isinstance(p, list) and len(p) == 2 and all(map(_finite, p)))
                                  for p in x)),
    "compensator.r": integer(1, 10),
    "compensator.model*": COPY,
    "compensator.k": number(nonzero=True),
    "compensator.num_dc": POLYNOMIAL,
    "compensator.num_ad": POLYNOMIAL,
    "compensator.den": POLYNOMIAL,
    "spr.compensator.*": COPY,
    "spr.model*": COPY,
    "spr.r": integer(1, 10),
    "spr.T": Rule("must be a list of 2 or more finite numbers, the first != 0 (T^-1 strictly proper)",
                  lambda x: POLYNOMIAL.test(x) and len(x) >= 2),
    "features.n_u": integer(0, MAX_WINDOW),
    "features.n_y": integer(0, MAX_WINDOW),
    "features.delay": POSITIVE,
    "features.scale_x_m": list_of(POSITIVE),
    "features.scale_u": POSITIVE,
    "features.scale_y": POSITIVE,
    "features.bias": BOOLEAN,
    "approximator.n_centers": integer(1, MAX_NEURONS),
    "approximator.width": POSITIVE,
    "approximator.grid_levels": integer(1, MAX_WINDOW),
    "approximator.seed": integer(0, 2**63 - 1),
    "approximator.placement": choice("random", "grid"),
    "approximator.n_hidden": integer(1, MAX_NEURONS),
    "approximator.activation": choice("sigmoid", "tanh"),
    "approximator.slope": POSITIVE,
    "approximator.bias_unit": FINITE,
    "approximator.init_scale": NONNEGATIVE,
    "update_law.gamma": scalar_or_list(NONNEGATIVE),
    "update_law.gamma_v": optional(scalar_or_list(NONNEGATIVE)),
    "update_law.sigma": scalar_or_list(NONNEGATIVE),
    "update_law.integrator": choice("exact", "euler"),
    "update_law.w_max": POSITIVE,
    "update_law.v_max": optional(POSITIVE),
    "update_law.epsilon": POSITIVE,
    "scenario.linear_on": NONNEGATIVE,
    "scenario.adaptive_windows": Rule(f"must be a list of intervals {INTERVAL}",
                                      lambda x: isinstance(x, list) and all(_is_interval(v) for v in x)),
    "scenario.phases.*": Rule(f"must be an interval {INTERVAL} or a list of them",
                              lambda x: _is_interval(x) or (isinstance(x, list) and len(x) > 0
                                                            and all(_is_interval(v) for v in x))),
    "scenario.*.period": POSITIVE,
    "scenario.*.frequencies": list_of(FINITE),
    "scenario.*.breaks": Rule("must be a list of increasing finite numbers",
                              lambda x: isinstance(x, list) and all(_finite(v) for v in x)
                              and all(a < b for a, b in itertools.pairwise(x))),
    "scenario.*.signals": Rule("must be a list of signals", lambda x: isinstance(x, list) and len(x) > 0),
    "*._target_": Rule("must be a dotted path to a class or function", lambda x: isinstance(x, str) and "." in x),
    "scenario.*": Rule("must be a finite number, a string, or a list or group of them",
                       lambda x: not _real(x) or _finite(x)),
}


def _walk(node: Any, path: str = "") -> Iterator[tuple[str, Any]]:
    """Every ``(dotted key, value)`` of a resolved configuration, groups and lists of groups included."""
    if path:
        yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _walk(v, f"{path}.{k}" if path else str(k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            if isinstance(v, dict):
                yield from _walk(v, f"{path}.{i}")


def _get(c: dict, key: str, default: Any = None) -> Any:
    node = c
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return default
        node = node[part]
    return node


_ABSENT = object()


def resolve(cfg: DictConfig) -> dict:
    """The configuration as plain containers, every interpolation resolved."""
    try:
        return OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    except OmegaConfBaseException as err:
        msg = str(err).splitlines()[0]
        raise ConfigError(f"{getattr(err, 'full_key', None) or 'config'}: cannot be resolved ({msg})") from None


def check_values(c: dict) -> None:
    """Each value against its rule in :data:`RULES`, and the required keys."""
    for key in REQUIRED:
        if _get(c, key, _ABSENT) is _ABSENT:
            raise ConfigError(f"{key}: missing" + (f"; it {RULES[key].allowed}" if key in RULES else ""))
    for key, value in sorted(_walk(c), key=lambda item: item[0] not in REQUIRED):  # own keys before copies
        rule = next((r for pattern, r in RULES.items() if fnmatchcase(key, pattern)), None)
        if rule is not None and not isinstance(value, dict) and not rule.test(value):
            raise refuse(key, value, rule.allowed)
        if rule is None and _real(value) and not math.isfinite(value):
            raise refuse(key, value, "must be a finite number")


def build(cfg: DictConfig) -> dict:
    """Instantiate each block (the approximator for the features' eta); a block that cannot be built
    is refused with the reason."""
    blocks: dict = {}
    for group in GROUPS:
        try:
            extra = {"n_eta": blocks["features"].n_eta} if group == "approximator" else {}
            blocks[group] = instantiate(cfg[group], **extra)
        except Exception as err:  # noqa: BLE001  a constructor's refusal, whatever its type
            cause = err.__cause__ or err  # Hydra's InstantiationException wraps the constructor's error
            msg = str(cause).strip().splitlines()[0] if str(cause).strip() else ""
            raise ConfigError(f"{group}: cannot be built ({type(cause).__name__}: {msg})") from None
    return blocks


def members(cfg: DictConfig) -> int:
    """Members of the run (``sim.batch``, or as many as ``batch.values`` give, :mod:`nnaug.batch`)."""
    try:
        return batch.members(cfg)[0]
    except ValueError as err:  # its messages name the key and the value
        raise ConfigError(str(err).splitlines()[0]) from None


def check_relations(c: dict, n_members: int) -> None:
    """The relations between values: run length, delays against dt, friction levels, sizes."""
    dt, t_final = c["sim"]["dt"], c["sim"]["t_final"]
    n = round(t_final / dt)
    if n < 1:
        raise refuse("sim.t_final", t_final, f"must be >= sim.dt={dt:g} (one sample at least)")
    if n > MAX_SAMPLES:
        raise refuse("sim.t_final", t_final, f"must be <= {MAX_SAMPLES * dt:g} s: at most {MAX_SAMPLES:.0e} samples "
                                             f"of sim.dt={dt:g}")
    recorded = -(-n // _get(c, "sim.record_every", 1))
    if recorded * n_members > MAX_SAMPLES:
        raise refuse("sim.batch", n_members, f"must be <= {MAX_SAMPLES // recorded}: at most {MAX_SAMPLES:.0e} "
                                             f"recorded samples of all members (sim.record_every thins them)")
    delay = _get(c, "features.delay")
    if delay is not None:
        d = round(delay / dt)
        if d < 1 or not math.isclose(d * dt, delay, rel_tol=1e-9, abs_tol=1e-12):
            raise refuse("features.delay", delay, f"must be a positive multiple of sim.dt={dt:g}")
        m = max(_get(c, "features.n_u", 1), _get(c, "features.n_y", 1), 1)
        if m * d > MAX_SAMPLES:
            raise refuse("features.delay", delay, f"must be <= {MAX_SAMPLES * dt / m:g} s: the window of {m} delays "
                                                  f"holds at most {MAX_SAMPLES:.0e} samples of sim.dt={dt:g}")
    coulomb, stiction = _get(c, "plant.coulomb"), _get(c, "plant.stiction")
    if coulomb is not None and stiction is not None and stiction < coulomb:
        raise refuse("plant.stiction", stiction, f"must be >= plant.coulomb={coulomb:g} (static >= sliding friction)")
    for key in ("update_law.gamma", "update_law.gamma_v", "update_law.sigma"):
        value = _get(c, key)
        if isinstance(value, list) and len(value) not in (1, n_members):
            raise refuse(key, value, f"must be one value, or one a member ({n_members}: sim.batch, batch.values)")
    phase, phases = _get(c, "batch.rank_phase"), _get(c, "scenario.phases", {})
    if phase is not None and phase not in phases:
        raise refuse("batch.rank_phase", phase, "must be null or a phase of the scenario: " + ", ".join(phases))
    den = _get(c, "compensator.den")
    for key in ("compensator.num_dc", "compensator.num_ad"):
        num = _get(c, key)
        if num is not None and den is not None and len(num) > len(den):
            raise refuse(key, num, f"must have at most {len(den)} coefficients, as compensator.den (proper)")
    nyquist = math.pi / dt
    for w in c["metrics"]["frequencies"]:
        if w >= nyquist:
            raise refuse("metrics.frequencies", c["metrics"]["frequencies"],
                         f"each must be below pi/sim.dt = {nyquist:.4g} rad/s")


def check_blocks(c: dict, blocks: dict) -> None:
    """The relations between values and the built blocks: dt against the plant's poles, sizes of eta."""
    dt = c["sim"]["dt"]
    with np.errstate(all="ignore"):
        A = blocks["plant"].continuous().A
    if not np.isfinite(A).all():
        raise ConfigError("plant: its dynamics are not finite (J, K, B out of range)")
    fastest = float(np.abs(np.linalg.eigvals(A)).max())
    if dt * fastest > MAX_POLE_DT:
        raise refuse("sim.dt", dt, f"must be <= {MAX_POLE_DT / fastest:.3g} s, i.e. {MAX_POLE_DT} / {fastest:.4g} "
                                   "rad/s (the fastest plant pole)")
    scale_x_m, n_m = _get(c, "features.scale_x_m"), blocks["model"].nstates
    if scale_x_m is not None and len(scale_x_m) > n_m:
        raise refuse("features.scale_x_m", scale_x_m, f"must have at most one entry per model state ({n_m})")
    if blocks["features"].n_eta < 1:
        raise refuse("features.n_y", _get(c, "features.n_y"), "must leave eta at least one entry")


def validate(cfg: DictConfig) -> None:
    """Refuse (:class:`ConfigError`) a configuration with a bad value; return quietly otherwise."""
    c = resolve(cfg)
    check_values(c)
    check_relations(c, members(cfg))
    check_blocks(c, build(cfg))
