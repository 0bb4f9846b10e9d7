"""What a configuration value may be: one :class:`Rule` per key, written once where the key is defined.

A block declares the rules of its configuration keys in its constructor's signature,
``width: Annotated[float, POSITIVE, PER_MEMBER] = 2.236``; the run's own keys (``sim.dt``, ...) declare
theirs in :mod:`nnaug.run.schema`. :class:`PerMember` marks a key whose value may differ between the
members of one batch: the constructor then receives one value or a list of one value per member.
"""

from __future__ import annotations

import functools
import inspect
import math
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ConfigError", "Rule", "PerMember", "PER_MEMBER", "refuse", "show", "number", "integer", "choice",
           "optional", "list_of", "each", "POSITIVE", "NONNEGATIVE", "FINITE", "NONZERO", "BOOLEAN", "SEED",
           "POLYNOMIAL", "STRING", "ANY", "is_list", "Param", "parameters", "checked"]


class ConfigError(ValueError):
    """A refused configuration; ``str(err)`` is one line that names the key, the value and what is allowed."""

    status = "invalid"


def show(value: Any) -> str:
    """A value as it is written in an override: ``null``, ``true``, ``'abc'``, ``[1.0, 2.0]``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(show(v) for v in value) + "]"
    text = repr(value) if isinstance(value, (str, dict)) else str(value)
    return text if len(text) <= 80 else text[:77] + "..."


def refuse(key: str, value: Any, allowed: str) -> ConfigError:
    """The error for ``key=value``; ``allowed`` says what would be accepted."""
    return ConfigError(f"{key}={show(value)}: {allowed}")


@dataclass(frozen=True)
class Rule:
    """What a value may be: ``test(value)``, and ``allowed``, which says so in words (``must be ...``)."""

    allowed: str
    test: Callable[[Any], bool]

    def check(self, key: str, value: Any) -> None:
        """Raise :class:`ConfigError` naming ``key`` unless ``value`` passes."""
        if not self.test(value):
            raise refuse(key, value, self.allowed)


class PerMember:
    """Marks a constructor argument whose value may differ between batch members (``batch.values``)."""

    def __repr__(self) -> str:
        return "PER_MEMBER"


PER_MEMBER = PerMember()


def is_list(x) -> bool:
    """A list, tuple, 1-d array or other sequence of values (an OmegaConf ``ListConfig`` too), not a string."""
    return (isinstance(x, Sequence) and not isinstance(x, (str, bytes))) or (isinstance(x, np.ndarray) and x.ndim == 1)


def _real(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _finite(x) -> bool:
    return _real(x) and math.isfinite(x)


def number(low: float = -math.inf, strict: bool = False, high: float = math.inf) -> Rule:
    """A finite number ``>= low`` (``> low`` if ``strict``) and ``<= high``."""
    bounds = ([f"{'>' if strict else '>='} {low:g}"] if low > -math.inf else []) + \
        ([f"<= {high:g}"] if high < math.inf else [])
    return Rule("must be a finite number" + (" " + " and ".join(bounds) if bounds else ""),
                lambda x: _finite(x) and (x > low if strict else x >= low) and x <= high)


def integer(low: int, high: int) -> Rule:
    """An integer (not a bool) in ``[low, high]``."""
    return Rule(f"must be an integer in [{low}, {high}]",
                lambda x: isinstance(x, int) and not isinstance(x, bool) and low <= x <= high)


def choice(*options) -> Rule:
    """One of ``options``, of the same type."""
    return Rule("must be one of " + ", ".join(show(o) for o in options),
                lambda x: any(type(x) is type(o) and x == o for o in options))


def optional(rule: Rule) -> Rule:
    """``rule``, or null."""
    return Rule(rule.allowed + ", or null", lambda x: x is None or rule.test(x))


def list_of(rule: Rule, min_len: int = 0, length: int | None = None) -> Rule:
    """A list, each entry passing ``rule``; of ``length`` entries, or at least ``min_len``."""
    size = f" of {length}" if length else f" of {min_len} or more" if min_len else ""
    return Rule(f"must be a list{size}, each {rule.allowed.removeprefix('must be ')}",
                lambda x: is_list(x) and len(x) >= min_len and (length is None or len(x) == length)
                and all(rule.test(v) for v in x))


def each(rule: Rule, length: int) -> Rule:
    """``rule``, or a list of ``length`` values each passing it (one value for each of several parts)."""
    return Rule(f"{rule.allowed}, or a list of {length} such",
                lambda x: rule.test(x) or (is_list(x) and len(x) == length
                                           and all(rule.test(v) for v in x)))


POSITIVE, NONNEGATIVE, FINITE = number(0, strict=True), number(0), number()
NONZERO = Rule("must be a finite number != 0", lambda x: _finite(x) and x != 0)
BOOLEAN = Rule("must be true or false", lambda x: isinstance(x, bool))
SEED = integer(0, 2**63 - 1)
STRING = Rule("must be a non-empty string", lambda x: isinstance(x, str) and x.strip() != "")
ANY = Rule("may be anything", lambda x: True)
POLYNOMIAL = Rule("must be a list of finite numbers, the first != 0 (coefficients, highest power first)",
                  lambda x: is_list(x) and len(x) > 0 and all(_finite(v) for v in x) and x[0] != 0)


@dataclass(frozen=True)
class Param:
    """A constructor argument as a configuration key: its default, rules and whether it is per member."""

    name: str
    default: Any
    rules: tuple[Rule, ...]
    per_member: bool

    @property
    def required(self) -> bool:
        return self.default is inspect.Parameter.empty

    def check(self, key: str, value: Any) -> None:
        """Each of the rules on ``value``, refused as ``key``."""
        for rule in self.rules:
            rule.check(key, value)


@functools.cache
def parameters(target: Callable) -> tuple[dict[str, Param], bool]:
    """The arguments of ``target`` (a class: of its constructor) as :class:`Param`, by name, and whether it
    takes any keyword (``**kwargs``). The rules and :data:`PER_MEMBER` come from ``Annotated`` hints."""
    fn = inspect.unwrap(target.__init__ if inspect.isclass(target) else target)
    sig = inspect.signature(fn)
    try:
        hints = typing.get_type_hints(fn, include_extras=True)
    except Exception:  # noqa: BLE001  a user's hint that does not evaluate: no rules from it
        hints = {}
    out, var_kw = {}, False
    for name, p in sig.parameters.items():
        if p.kind is p.VAR_KEYWORD:
            var_kw = True
        if name == "self" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        meta = getattr(hints.get(name), "__metadata__", ())
        out[name] = Param(name, p.default, tuple(m for m in meta if isinstance(m, Rule)),
                          any(isinstance(m, PerMember) for m in meta))
    return out, var_kw


def checked(fn: Callable) -> Callable:
    """Check the arguments of ``fn`` against the rules of their ``Annotated`` hints on every call, so that
    a block built in Python is held to the same rules as one built from a configuration."""
    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        bound = sig.bind(*args, **kwargs)
        params, _ = parameters(fn)
        owner = fn.__qualname__.split(".")[0] if fn.__name__ == "__init__" else fn.__name__
        for name, value in bound.arguments.items():
            if name in params:
                params[name].check(f"{owner}: {name}", value)
        return fn(*args, **kwargs)

    return wrapper
