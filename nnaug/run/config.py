"""A composed configuration as plain values: the whole run's, and each batch member's block groups.

Hydra composes the configuration; :func:`resolve` turns it into plain containers with every interpolation
resolved. A member of a batch differs from the run in its per-member values only, and in the groups that
read them through an interpolation (``approximator.seed: ${seed}``): :func:`member_groups` resolves those
groups once for each distinct member.
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from nnaug.rules import ConfigError

__all__ = ["GROUPS", "config_dir", "register_resolvers", "resolve", "affected_groups", "member_groups",
           "default_options"]

#: the block groups, in the order they are built; each is a ``_target_`` node
GROUPS = ("plant", "model", "controller", "compensator", "spr", "features", "approximator", "update_law", "scenario")


def config_dir() -> str:
    """The configs shipped in the package, or those of a source checkout."""
    here = Path(__file__).resolve().parent.parent
    for path in (here / "configs", here.parent / "configs"):
        if (path / "config.yaml").is_file():
            return str(path)
    raise FileNotFoundError(f"no configs/config.yaml next to {here}")


def _run_id() -> str:
    import secrets

    return secrets.token_hex(3)


def register_resolvers() -> None:
    """``${deg:20}`` (degrees to radians) and ``${run_id:}`` (six random hex digits, the same for the
    whole process, which makes default run directories exclusive); once a process, so that every entry point
    can call it."""
    if not OmegaConf.has_resolver("deg"):
        OmegaConf.register_new_resolver("deg", math.radians)
    if not OmegaConf.has_resolver("run_id"):
        OmegaConf.register_new_resolver("run_id", _run_id, use_cache=True)


def resolve(cfg: DictConfig) -> dict:
    """The configuration as plain containers, every interpolation resolved; refused in one line otherwise."""
    try:
        return OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)
    except OmegaConfBaseException as err:
        msg = str(err).splitlines()[0]
        raise ConfigError(f"{getattr(err, 'full_key', None) or 'config'}: cannot be resolved ({msg})") from None


def affected_groups(cfg: DictConfig, keys: list[str]) -> list[str]:
    """The block groups whose resolved values depend on any of ``keys``: those that hold one, and those that
    read one (or such a group) through an interpolation, to a fixed point."""
    raw = {g: OmegaConf.to_yaml(cfg[g], resolve=False) for g in GROUPS if g in cfg}
    out = {key.split(".")[0] for key in keys} & set(GROUPS)
    names = set(keys) | out
    while True:
        more = {g for g, text in raw.items() if g not in out and any(
            re.search(r"\$\{[^}]*\b" + re.escape(n) + r"\b", text) for n in names)}
        if not more:
            return [g for g in GROUPS if g in out]
        out |= more
        names |= more


def member_groups(cfg: DictConfig, columns: dict[str, list], groups: list[str]) -> tuple[list[dict], list[int]]:
    """For each distinct member of the batch ``columns`` (key -> one value a member), the resolved ``groups``;
    and the index of each member's distinct entry, in a second list."""
    work = copy.deepcopy(cfg)
    OmegaConf.set_struct(work, False)
    OmegaConf.set_readonly(work, False)
    n = len(next(iter(columns.values())))
    distinct: dict[tuple, int] = {}
    resolved, index = [], []
    for b in range(n):
        values = tuple(repr(columns[key][b]) for key in columns)
        if values not in distinct:
            for key in columns:
                OmegaConf.update(work, key, columns[key][b], merge=False)
            distinct[values] = len(resolved)
            resolved.append({g: resolve(work[g]) for g in groups})
        index.append(distinct[values])
    return resolved, index


def default_options() -> tuple[dict, dict[str, dict[str, dict]]]:
    """The resolved default configuration (with ``nnaug-tune``'s section ``tune``), and for each block group and
    sink, each option's resolved node (the group options under ``configs/<group>/``; the sinks of the default
    configuration)."""
    from hydra import compose, initialize_config_dir

    register_resolvers()
    root = Path(config_dir())
    options: dict[str, dict[str, dict]] = {}
    with initialize_config_dir(config_dir=str(root), version_base="1.3"):
        defaults = {**resolve(compose("config")), "tune": resolve(compose("tune"))["tune"]}
        for group in GROUPS:
            for path in sorted((root / group).glob("*.yaml")):
                options.setdefault(group, {})[path.stem] = resolve(compose("config", [f"{group}={path.stem}"]))[group]
    options["scenario"] = {"(each experiment's)": defaults["scenario"]}
    for name, node in defaults["sinks"].items():
        options.setdefault("sinks", {})[name] = node
    return defaults, options
