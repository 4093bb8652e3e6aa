import inspect
import re

import pytest
from hydra import compose, initialize
from omegaconf import OmegaConf
from hydra.errors import ConfigCompositionException
from omegaconf.errors import ConfigKeyError, ValidationError

from torchrl_il.config import (
    ConfigError,
    DeterministicPolicyConfig,
    GaussianPolicyConfig,
    instantiate,
    register_configs,
    validate,
)
from torchrl_il.config.schemas import BetaScheduleConfig, ConstantBetaConfig, ExponentialBetaConfig, LinearBetaConfig
from torchrl_il.envs import make_env

register_configs()


def _compose(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize("schema", [GaussianPolicyConfig, DeterministicPolicyConfig, BetaScheduleConfig,
                                    ConstantBetaConfig, LinearBetaConfig, ExponentialBetaConfig])
def test_schema_fields_match_target_signature(schema):
    """Every schema field but the bookkeeping ones is a keyword of its target, with the same default."""
    import hydra.utils

    node = OmegaConf.structured(schema)
    target = hydra.utils.get_method(node._target_)
    params = inspect.signature(target).parameters
    # The chunking options (chunk, execute, temporal_ensemble) configure the wrapper around
    # the head: tests/config/test_schema_defaults.py checks them against make_chunked_policy.
    bookkeeping = ("_target_", "name", "execute", "temporal_ensemble")
    fields = {k: v for k, v in OmegaConf.to_container(node).items() if k not in bookkeeping}
    for name, default in fields.items():
        assert name in params, f"{schema.__name__}.{name} is not an argument of {node._target_}"
        expected = params[name].default
        assert list(default) == list(expected) if isinstance(default, list) else default == expected


def test_default_config_composes_and_validates():
    cfg = _compose()
    validate(cfg)
    assert cfg.env.name == "cartpole_swingup"
    assert cfg.policy.name == "gaussian" and cfg.algo.name == "bc" and cfg.logger.kind == "wandb"
    assert cfg.logger.mode == "offline"


@pytest.mark.parametrize("group", ["env", "policy", "backbone", "algo", "logger", "expert"])
def test_unknown_choice_names_valid_ones(group):
    with pytest.raises(ConfigCompositionException) as err:
        _compose(f"{group}=nope")
    assert "Available options" in str(err.value.__cause__ or err.value) or "Available options" in str(err.value)


def test_wrong_key_and_type_refused():
    with pytest.raises((ConfigCompositionException, ConfigKeyError)):
        _compose("train.stepz=3")
    with pytest.raises((ConfigCompositionException, ValidationError)):
        _compose("train.steps=many")


@pytest.mark.parametrize(
    "override, message",
    [
        ("data.num_demos=-1", "data.num_demos must be at least 1, got -1"),
        ("train.steps=-5", "train.steps must be at least 0, got -5"),
        ("eval.episodes=0", "eval.episodes must be at least 1, got 0"),
        ("logger.mode=sometimes", "unknown logger.mode 'sometimes'; valid choices: offline, online, disabled"),
    ],
)
def test_validation_messages(override, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        validate(_compose(override))


@pytest.mark.parametrize("policy", ["gaussian", "deterministic"])
def test_instantiate_policy(policy):
    cfg = _compose(f"policy={policy}", "policy.num_cells=[32]")
    env = make_env("cartpole_swingup")
    # The policy node also holds the chunking options, which the one builder of a run's
    # policy (build_policy) takes off before it instantiates the head's factory.
    from torchrl_il.policies.backbones import build_policy

    actor = build_policy(cfg.policy, env.observation_spec["observation"], env.action_spec)
    assert sum(p.numel() for p in actor.parameters()) > 0
    assert type(actor) is type(instantiate(OmegaConf.masked_copy(cfg.policy, ["_target_", "name", "num_cells"]),
                                           observation_spec=env.observation_spec["observation"],
                                           action_spec=env.action_spec))


@pytest.mark.parametrize("experiment", ["interactive", "imperfect", "compounding"])
def test_experiment_presets_compose_and_validate(experiment):
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=[f"+experiment={experiment}"], return_hydra_config=True)
    validate(cfg)
    assert cfg.algo.rounds == 10 and cfg.algo.labels_per_round == 1000 and cfg.train.threads == 1
    assert cfg.policy.name == "gaussian" and cfg.policy.scale_lb == 0.3  # the defaults: no head named
    params = cfg.hydra.sweeper.params
    assert "dagger" in params.algo and params.seed
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher")


@pytest.mark.parametrize("algo", ["bc", "bc_corrective", "dart", "dagger", "ensemble_dagger", "hg_dagger",
                                  "hg_dagger_ensemble"])
def test_every_algo_composes_and_validates(algo):
    cfg = _compose(f"algo={algo}")
    validate(cfg)
    assert cfg.algo.name == algo


@pytest.mark.parametrize("override,message", [
    ("algo.beta_schedule._target_=torchrl_il.io.atomic_write_json",
     "algo.beta_schedule._target_ 'torchrl_il.io.atomic_write_json' is not a beta schedule; valid targets: "
     "torchrl_il.collectors.schedules.ConstantBeta"),
    ("algo.beta_schedule._target_=os.system", "algo.beta_schedule._target_ 'os.system' is refused: it is outside"),
    ("algo.rounds=0", "algo.rounds must be at least 1 for algo=dagger"),
    ("algo.mix_mode=round", "valid choices: step, episode"),
    ("algo/beta_schedule=linear algo.beta_schedule.beta0=1.5", "algo.beta_schedule.beta0 must be in [0, 1]"),
    ("algo/beta_schedule=exponential algo.beta_schedule.p=-0.1", "algo.beta_schedule.p must be in [0, 1]"),
    ("algo/beta_schedule=linear algo.beta_schedule.rounds_to_zero=-1",
     "algo.beta_schedule.rounds_to_zero must be at least 0"),
    ("algo.labels_per_round=0", "algo.labels_per_round must be at least 1"),
])
def test_dagger_options_are_checked(override, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        validate(_compose("algo=dagger", *override.split()))


@pytest.mark.parametrize("choice,options,expected", [
    ("first_round", [], [1.0, 0.0, 0.0]),
    ("constant", ["algo.beta_schedule.beta=0.3"], [0.3, 0.3, 0.3]),
    ("linear", ["algo.beta_schedule.beta0=0.8", "algo.beta_schedule.rounds_to_zero=2"], [0.8, 0.4, 0.0]),
    ("exponential", ["algo.beta_schedule.p=0.5"], [1.0, 0.5, 0.25]),
])
def test_beta_schedule_is_a_config_node_built_by_instantiate(choice, options, expected):
    from torchrl_il.collectors import BetaSchedule

    cfg = _compose("algo=dagger", f"algo/beta_schedule={choice}", *options)
    validate(cfg)
    schedule = instantiate(cfg.algo.beta_schedule)
    assert isinstance(schedule, BetaSchedule)
    assert [schedule(i) for i in range(3)] == pytest.approx(expected)


def test_gate_options_are_checked():
    with pytest.raises(ConfigError, match="valid choices: expert, ensemble"):
        validate(_compose("algo=hg_dagger", "algo.gate=human"))
    with pytest.raises(ConfigError, match="ensemble_size of at least 2"):
        validate(_compose("algo=hg_dagger_ensemble", "algo.ensemble_size=1"))


@pytest.mark.parametrize("overrides,message", [
    (("backbone=history", "algo=hg_dagger"), "needs whole episodes in the dataset"),
    (("backbone=mlp", "backbone.previous_action=true", "algo=bc_corrective"), "needs whole episodes"),
    (("loss.action_dropout=0.5",), "loss.action_dropout needs backbone.previous_action=true"),
    (("backbone.previous_action=true", "loss.action_dropout=1.0"), "loss.action_dropout must be in [0, 1)"),
    (("backbone=history", "backbone.length=0"), "backbone.length must be at least 1, got 0"),
    (("backbone=lstm", "backbone.slice_from=middle"), "valid choices: random, episode_start"),
    (("backbone.observation=pixels",), "valid choices: full, no_velocity"),
    (("backbone.angles=degrees",), "valid choices: raw, sincos"),
    (("backbone=gru", "algo=hg_dagger_ensemble"), "not available with algo.gate=ensemble"),
])
def test_backbone_options_are_checked(overrides, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        validate(_compose(*overrides))


@pytest.mark.parametrize("overrides,message", [
    (("policy.ddim_steps=0",), "policy.ddim_steps must be in [1, policy.diffusion_steps=100], got 0"),
    (("policy.diffusion_steps=20", "policy.ddim_steps=50"),
     "policy.ddim_steps must be in [1, policy.diffusion_steps=20], got 50"),
    (("policy.diffusion_steps=0",), "policy.diffusion_steps must be at least 1, got 0"),
    (("policy.ema=1.0",), "policy.ema must be in [0, 1), got 1.0"),
    (("policy.ema=-0.5",), "policy.ema must be in [0, 1), got -0.5"),
    (("policy.activation=swish",), "unknown policy.activation 'swish'; valid choices: relu, tanh, elu, gelu"),
])
def test_diffusion_options_are_checked_in_one_line(overrides, message):
    validate(_compose("policy=diffusion"))
    with pytest.raises(ConfigError) as err:
        validate(_compose("policy=diffusion", *overrides))
    assert str(err.value) == message


@pytest.mark.parametrize("overrides,message", [
    (("policy.hidden_dim=15",), "policy.hidden_dim must be an even number of at least 2, got 15"),
    (("policy.num_heads=3",), "policy.num_heads must divide policy.hidden_dim=64, got 3"),
    (("policy.num_heads=0",), "policy.num_heads must be at least 1, got 0"),
    (("policy.decoder_layers=0",), "policy.decoder_layers must be at least 1, got 0"),
    (("policy.latent_dim=0",), "policy.latent_dim must be at least 1, got 0"),
    (("policy.dropout=1.0",), "policy.dropout must be in [0, 1), got 1.0"),
    (("policy.activation=swish",), "unknown policy.activation 'swish'; valid choices: relu, tanh, elu, gelu"),
    (("loss.kl_weight=-1.0",), "loss.kl_weight must be at least 0, got -1.0"),
    (("policy.chunk=4", "policy.execute=5"), "policy.execute must be in [1, policy.chunk=4], got 5"),
    (("algo=bc_corrective",), "policy.chunk=8 needs the steps that follow each labelled state"),
])
def test_act_options_are_checked_in_one_line(overrides, message):
    cfg = _compose("policy=act")
    validate(cfg)
    assert cfg.policy.chunk == 8 and cfg.loss.kl_weight == 10.0  # ACT predicts chunks by default
    validate(_compose("policy=act", "policy.chunk=1", "algo=bc_corrective"))
    with pytest.raises(ConfigError) as err:
        validate(_compose("policy=act", *overrides))
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


@pytest.mark.parametrize("experiment", ["memory", "nonmarkov", "nonmarkov_recurrent", "copycat", "copycat_mitigation"])
def test_nonmarkov_presets_compose_and_validate(experiment):
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=[f"+experiment={experiment}"], return_hydra_config=True)
    validate(cfg)
    assert cfg.train.threads == 1 and cfg.hydra.sweeper.params.seed


def test_bc_demos_preset_sweeps_the_six_tasks_and_four_budgets():
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=["+experiment=bc_demos"], return_hydra_config=True)
    validate(cfg)
    assert cfg.algo.name == "bc" and cfg.policy.name == "gaussian" and cfg.policy.scale_lb == 0.3
    assert cfg.train.steps == 3000
    with initialize(version_base=None, config_path="../../conf"):
        reacher = compose("config", overrides=["+experiment=bc_demos", "env=reacher_easy"])
    assert (cfg.backbone.angles, reacher.backbone.angles) == ("raw", "sincos")  # the tasks' defaults
    params = cfg.hydra.sweeper.params
    assert len(params.env.split(",")) == 6 and params["data.num_demos"] == "1,5,10,25" and params.seed == "0,1,2,3,4"


def test_the_mixture_head_brings_its_own_learning_rate_and_an_override_wins():
    assert _compose("policy=mog").train.lr == pytest.approx(3e-4)
    assert _compose("policy=mog", "train.lr=1e-3").train.lr == pytest.approx(1e-3)
    assert _compose("policy=mog", "+experiment=multimodal").train.lr == pytest.approx(3e-4)
    for head in ("gaussian", "deterministic", "cvae", "svgd", "realnvp", "autoregressive"):
        assert _compose(f"policy={head}").train.lr == pytest.approx(1e-3), head
    assert _compose("policy=mog").policy.name == "mog"
