"""Validation of the configuration (nnaug.validate): every rule refuses its bad values in one line
that names the key, the value and what is allowed; the shipped configurations pass; random
overrides are either refused that way or start a run, and never crash."""

import re
from fnmatch import fnmatchcase
from pathlib import Path

import pytest
from hydra.errors import HydraException
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf.errors import OmegaConfBaseException

from nnaug import app
from nnaug.validate import RULES, ConfigError, _walk, resolve, validate

CONFIG_DIR = Path(app.config_dir())
OPTIONS = sorted((p.parent.name, p.stem) for p in CONFIG_DIR.glob("*/*.yaml") if p.parent.name != "experiment")
EXPERIMENTS = sorted(p.stem for p in (CONFIG_DIR / "experiment").glob("*.yaml"))
#: a refusal: ``key=value: what is allowed`` or ``key: why``, on one line
REFUSAL = re.compile(r"^[\w.\[\]@-]+(=[^\n]*)?: [^\n]+$")


def refusal(compose_cfg, overrides) -> str:
    with pytest.raises(ConfigError) as err:
        validate(compose_cfg(list(overrides)))
    msg = str(err.value)
    assert REFUSAL.match(msg), msg
    return msg


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_is_valid(compose_cfg, experiment):
    validate(compose_cfg([f"experiment={experiment}"]))


@pytest.mark.parametrize("group, option", OPTIONS)
def test_every_group_option_is_valid(compose_cfg, group, option):
    validate(compose_cfg([f"{group}={option}"]))


@pytest.mark.parametrize("group, option", [("experiment", e) for e in EXPERIMENTS] + OPTIONS)
def test_every_config_value_has_a_rule(compose_cfg, group, option):
    """No key escapes validation: each value of each shipped option matches a rule of RULES."""
    c = resolve(compose_cfg([f"{group}={option}"]))
    missing = [k for k, v in _walk(c) if not isinstance(v, dict) and not any(fnmatchcase(k, p) for p in RULES)]
    assert not missing, f"no rule in nnaug.validate.RULES for {missing}"


BAD = [  # (override, expected start of the one-line refusal)
    ("sim.dt=-0.001", "sim.dt=-0.001: must be a finite number > 0"),
    ("sim.dt=0", "sim.dt=0: must be a finite number > 0"),
    ("sim.dt=abc", "sim.dt='abc': must be a finite number > 0"),
    ("sim.dt=true", "sim.dt=true: must be a finite number > 0"),
    ("sim.dt=nan", "sim.dt=nan: must be a finite number > 0"),
    ("sim.dt=inf", "sim.dt=inf: must be a finite number > 0"),
    ("sim.dt=[0.001]", "sim.dt=[0.001]: must be a finite number > 0"),
    ("sim.dt=0.05", "sim.dt=0.05: must be <= 0.018 s, i.e. 0.5 / 27.71 rad/s (the fastest plant pole)"),
    ("sim.t_final=0", "sim.t_final=0: must be a finite number > 0"),
    ("sim.t_final=0.0001", "sim.t_final=0.0001: must be >= sim.dt=0.001"),
    ("sim.t_final=1e5", "sim.t_final=100000.0: must be <= 10000 s"),
    ("sim.dtype=float16", "sim.dtype='float16': must be one of 'float64', 'float32'"),
    ("sim.device=tpu", "sim.device='tpu': must be cpu, or cuda[:i] where CUDA is available"),
    ("actuator.limit=0", "actuator.limit=0: must be a finite number > 0, or null"),
    ("hedge.enabled=1", "hedge.enabled=1: must be true or false"),
    ("sim.threads=-1", "sim.threads=-1: must be an integer in [0, 1024]"),
    ("sim.divergence_bound=0", "sim.divergence_bound=0: must be a number > 0, or null"),
    ("seed=-1", "seed=-1: must be an integer in [0, 9223372036854775807]"),
    ("seed=1.5", "seed=1.5: must be an integer"),
    ("name=''", "name='': must be a non-empty string"),
    ("adaptive.enabled=3", "adaptive.enabled=3: must be true or false"),
    ("baseline=null", "baseline=null: must be true or false"),
    ("metrics.frequencies=[-1]", "metrics.frequencies=[-1]: must be a list, each a finite number > 0"),
    ("metrics.frequencies=[5000]", "metrics.frequencies=[5000]: each must be below pi/sim.dt = 3142 rad/s"),
    ("tensorboard.every=0", "tensorboard.every=0: must be a finite number > 0"),
    ("checks.strict=maybe", "checks.strict='maybe': must be true or false"),
    ("checks.r=0", "checks.r=0: must be an integer in [1, 10]"),
    ("plant.J=0", "plant.J=0: must be a finite number > 0, or a list of 3 such"),
    ("plant.J=[0.01,0.02]", "plant.J=[0.01, 0.02]: must be a finite number > 0, or a list of 3 such"),
    ("plant.K=-2.6", "plant.K=-2.6: must be a finite number > 0"),
    ("plant.B=-1", "plant.B=-1: must be a finite number >= 0"),
    ("plant.K_vt=0", "plant.K_vt=0: must be a finite number != 0"),
    ("plant.coulomb=-0.1", "plant.coulomb=-0.1: must be a finite number >= 0"),
    ("plant.stiction=0.001", "plant.stiction=0.001: must be >= plant.coulomb=0.006"),
    ("plant.output_disk=4", "plant.output_disk=4: must be one of 1, 2, 3"),
    ("plant.output_disk=true", "plant.output_disk=true: must be one of 1, 2, 3"),
    ("plant.integrator=euler", "plant.integrator='euler': must be one of 'rk4', 'zoh'"),
    ("plant.J=1e-320", "plant: its dynamics are not finite"),
    ("model.K_n=0", "model.K_n=0: must be a finite number != 0"),
    ("model.c=-1", "model.c=-1: must be a finite number >= 0"),
    ("controller.K1=-1", "controller.K1=-1: must be a finite number >= 0"),
    ("controller.a1=0", "controller.a1=0: must be a finite number > 0"),
    ("compensator.den=[0,1]", "compensator.den=[0, 1]: must be a list of finite numbers, the first != 0"),
    ("compensator.num_dc=[1,2,3]", "compensator.num_dc=[1, 2, 3]: must have at most 2 coefficients"),
    ("spr.T=[1]", "spr.T=[1]: must be a list of 2 or more finite numbers"),
    ("features.delay=0.1005", "features.delay=0.1005: must be a positive multiple of sim.dt=0.001"),
    ("features.delay=0", "features.delay=0: must be a finite number > 0"),
    ("features.n_u=-1", "features.n_u=-1: must be an integer in [0, 1000]"),
    ("features.delay=20000", "features.delay=20000: must be <= 1666.67 s: the window of 6 delays holds at most"),
    ("features.n_y=1.5", "features.n_y=1.5: must be an integer"),
    ("features.scale_x_m=[1,1,1]", "features.scale_x_m=[1, 1, 1]: must have at most one entry per model state (2)"),
    ("features.scale_u=0", "features.scale_u=0: must be a finite number > 0"),
    ("approximator.n_centers=0", "approximator.n_centers=0: must be an integer in [1, 10000]"),
    ("approximator.width=0", "approximator.width=0: must be a finite number > 0"),
    ("update_law.gamma=-1", "update_law.gamma=-1: must be a finite number >= 0"),
    ("update_law.gamma=[50,100]", "update_law.gamma=[50, 100]: must be one value, or one a member (1: sim.batch"),
    ("sim.batch=0", "sim.batch=0: must be an integer in [1, 10000000]"),
    ("sim.batch=400", "sim.batch=400: must be <= 333: at most 1e+07 recorded samples of all members"),
    ("sim.record_every=0", "sim.record_every=0: must be an integer in [1, 10000000]"),
    ("batch.mode=cross", "batch.mode='cross': must be one of 'grid', 'zip'"),
    ("+batch.values={plant.K:[1,2]}", "batch.values.plant.K: not a per-member parameter"),
    ("batch.rank_phase=nope", "batch.rank_phase='nope': must be null or a phase of the scenario: all, last_period"),
    ("update_law.sigma=-0.5", "update_law.sigma=-0.5: must be a finite number >= 0"),
    ("update_law.integrator=rk4", "update_law.integrator='rk4': must be one of 'exact', 'euler'"),
    ("scenario.linear_on=-1", "scenario.linear_on=-1: must be a finite number >= 0"),
    ("scenario.adaptive_windows=[[5,1]]", "scenario.adaptive_windows=[[5, 1]]: must be a list of intervals"),
    ("scenario.phases.all=[3,1]", "scenario.phases.all=[3, 1]: must be an interval"),
    ("scenario.command.period=0", "scenario.command.period=0: must be a finite number > 0"),
    ("scenario.command.high=inf", "scenario.command.high=inf: must be a finite number, a string"),
    ("sim.dt=${oops}", "sim.dt: cannot be resolved (Interpolation key 'oops' not found)"),
    ("sim.dt=???", "sim.dt: cannot be resolved (Missing mandatory value"),
    ("~sim.dt", "sim.dt: missing; it must be a finite number > 0"),
    ("+plant.foo=1", "plant: cannot be built (TypeError: TorsionalPendulum.__init__() got an unexpected keyword"),
]


@pytest.mark.parametrize("override, expected", BAD, ids=[o for o, _ in BAD])
def test_bad_value_is_refused_in_one_line(compose_cfg, override, expected):
    msg = refusal(compose_cfg, ["experiment=fig6", override])
    assert msg.startswith(expected), msg


FIG7_BAD = [
    ("scenario.disturbance.signals.0.frequencies=[nan]",
     "scenario.disturbance.signals.0.frequencies=[nan]: must be a list, each a finite number"),
    ("scenario.disturbance.breaks=[30,22]", "scenario.disturbance.breaks=[30, 22]: must be a list of increasing"),
]


@pytest.mark.parametrize("override, expected", FIG7_BAD, ids=[o for o, _ in FIG7_BAD])
def test_bad_scenario_value_is_refused(compose_cfg, override, expected):
    assert refusal(compose_cfg, ["experiment=fig7", override]).startswith(expected)


GOOD = ["sim.dt=0.002", "sim.dt=0.01", "sim.divergence_bound=null", "sim.divergence_bound=inf", "sim.dtype=float32",
        "sim.t_final=1e4", "seed=123456789", "actuator.limit=0.3", "actuator.limit=null", "plant.J=[0.01,0.02,0.03]",
        "plant.output_disk=2", "controller.K1=0", "checks.r=1", "spr.T=[1,-1]", "features.n_u=0",
        "features.scale_x_m=[1.0]", "update_law.gamma=1e12", "update_law.gamma=[100]", "update_law.gamma=0",
        "sim.batch=2", "update_law.gamma=[50,100] sim.batch=2", "+batch.values={update_law.gamma:[50,100,200]}",
        "scenario.adaptive_windows=[[0,inf]]"]


@pytest.mark.parametrize("override", GOOD)
def test_legal_value_is_accepted(compose_cfg, override):
    """Absurd or badly designed but legal values are results (or design-check failures), not bad input."""
    validate(compose_cfg(["experiment=fig6", *override.split()]))


def test_dt_limit_follows_the_plant(compose_cfg):
    """A stiffer shaft raises the fastest pole, so the largest dt shrinks with it."""
    validate(compose_cfg(["sim.dt=0.01"]))
    msg = refusal(compose_cfg, ["sim.dt=0.01", "plant.K=100"])
    assert msg.startswith("sim.dt=0.01: must be <=") and "rad/s (the fastest plant pole)" in msg


# --- random overrides -----------------------------------------------------------------------------

def leaf_values(overrides) -> dict:
    """Every key with a value (not a group) of a composed configuration, ``_target_`` left out."""
    from helpers import hydra_compose

    with hydra_compose(overrides) as cfg:
        c = resolve(cfg)
    return {k: v for k, v in _walk(c) if not isinstance(v, dict) and not k.endswith("_target_")}


#: the values the property test overrides: every value of fig6
DEFAULTS = leaf_values(["experiment=fig6"])
KEYS = sorted(DEFAULTS)


def override_text(value) -> str:
    """A value in Hydra's override grammar."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return f"'{value}'"
    if isinstance(value, list):
        return "[" + ",".join(override_text(v) for v in value) + "]"
    return repr(value)


SCALARS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(min_value=-10, max_value=10),
    st.floats(min_value=1e-4, max_value=0.1),
    st.integers(min_value=-5, max_value=200),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.booleans(),
    st.none(),
    st.sampled_from(["abc", "cpu", "cuda", "rk4", "zoh", "exact", "euler", "float32", "float64", "grid", ""]),
)
ANY = st.one_of(SCALARS, st.lists(st.one_of(st.floats(-100, 100), st.integers(-3, 30)), max_size=4))
FACTOR = st.one_of(st.floats(0.1, 10), st.floats(-2, 2), st.sampled_from([0.0, 1e-9, 1e9]))


def scaled(value):
    """The default value scaled by a random factor (each entry of a list): mostly legal, sometimes not."""
    if isinstance(value, bool) or not isinstance(value, (int, float, list)):
        return ANY
    if isinstance(value, list):
        return st.tuples(*[scaled(v) for v in value]).map(list) if value else ANY
    return FACTOR.map(lambda f: type(value)(value * f) if isinstance(value, float) else round(value * f))


#: one override: a value of any kind (1 in 4), or the default scaled
OVERRIDE = st.sampled_from(KEYS).flatmap(lambda k: st.tuples(st.just(k), st.one_of(ANY, *[scaled(DEFAULTS[k])] * 3)))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                 HealthCheck.too_slow])
@given(overrides=st.lists(OVERRIDE, min_size=1, max_size=3))
def test_random_overrides_are_refused_or_run(compose_cfg, tmp_path, overrides):
    """Whatever the overrides: Hydra refuses them itself, or the validator refuses them with one line,
    or the checks and a short run start (a failed check or a divergence is a result). Nothing crashes."""
    text = [f"{k}={override_text(v)}" for k, v in overrides]
    try:
        cfg = compose_cfg(["experiment=fig6", *text])
    except (HydraException, OmegaConfBaseException):
        return  # Hydra's own error (a value its grammar or a typed node refuses)
    try:
        validate(cfg)
    except ConfigError as err:
        msg = str(err)
        assert REFUSAL.match(msg), msg
        return
    app.check_design(cfg)
    cfg.sim.t_final = min(cfg.sim.t_final, 20 * cfg.sim.dt)
    loop = app.build_loop(cfg)
    loop.script = False  # compiling each of many short runs costs more than running them
    traj, _ = app.simulate(cfg, loop, adaptive=cfg.adaptive.enabled)
    assert traj.status[0] in ("ok", "diverged") and len(traj.signals["t"]) >= 1
