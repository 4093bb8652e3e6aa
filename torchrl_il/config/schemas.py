"""Typed schemas of the Hydra config, registered in the ``ConfigStore``.

The YAML files under ``conf/`` only select and override; every key and type is
declared here, so a misspelt key or a wrong type is refused before anything runs.
Nodes that build an object carry ``_target_``, the callable they are instantiated
with (see :func:`torchrl_il.config.instantiate`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, ClassVar
from hydra.core.config_store import ConfigStore
from omegaconf import II, MISSING

from torchrl_il.instantiate import ConfigError
from torchrl_il.trainers.settings import SACSettings

__all__ = [
    "ACTLossConfig",
    "ACTPolicyConfig",
    "AlgoConfig",
    "AutoregressiveLossConfig",
    "BackboneConfig",
    "BetaScheduleConfig",
    "ConstantBetaConfig",
    "ExponentialBetaConfig",
    "LinearBetaConfig",
    "CVAELossConfig",
    "HEAD_LOSS_CONFIGS",
    "LossConfig",
    "SVGDLossConfig",
    "CorrectiveConfig",
    "DAggerConfig",
    "DARTConfig",
    "HGDAggerConfig",
    "AIRLConfig",
    "AdversarialConfig",
    "GAILConfig",
    "OFF_POLICY_ALGOS",
    "OffPolicyConfig",
    "SQILConfig",
    "Config",
    "DataConfig",
    "DeterministicPolicyConfig",
    "DiffusionPolicyConfig",
    "EnvConfig",
    "EvalConfig",
    "ExpertConfig",
    "GaussianPolicyConfig",
    "LoggerConfig",
    "PolicyConfig",
    "TrainConfig",
    "CollectConfig",
    "SACSettings",
    "TrainExpertConfig",
    "register_collect_config",
    "register_train_expert_config",
    "register_configs",
]


def _at_least(node: Any, group: str, minima: dict[str, float]) -> None:
    for key, lowest in minima.items():
        value = node.get(key)
        if value is not None and value < lowest:
            raise ConfigError(f"{group}.{key} must be at least {lowest}, got {value}")


def _one_of(node: Any, group: str, choices: dict[str, tuple]) -> None:
    for key, valid in choices.items():
        value = node.get(key)
        if value is not None and value not in valid:
            raise ConfigError(f"unknown {group}.{key} {value!r}; valid choices: {', '.join(map(str, valid))}")


def _in_unit_interval(node: Any, group: str, names: tuple[str, ...]) -> None:
    for key in names:
        value = node.get(key)
        if value is not None and not 0 <= value <= 1:
            raise ConfigError(f"{group}.{key} must be in [0, 1], got {value}")



@dataclass
class EnvConfig:
    """The task: a registered task name, how many environments collect at once, and its defaults.

    ``expert``, ``angles`` and ``episode_steps`` are the task's defaults
    (:meth:`~torchrl_il.envs.TaskSpec.defaults`, stated in ``conf/env/<task>.yaml``):
    the default of ``expert.kind`` (the task's own expert), of ``backbone.angles`` and of
    ``algo.episode_steps``. Setting those options directly overrides them.
    """

    name: str = MISSING
    num_envs: int = 16
    expert: str = "scripted"
    angles: str = "raw"
    episode_steps: int = 250

    @staticmethod
    def check(node: Any) -> None:
        """Refuses an unregistered task, fewer than one environment and unknown defaults."""
        from torchrl_il.envs import list_tasks  # the registries load when a config is checked, not composed

        if node.name not in list_tasks():
            raise ConfigError(f"unknown env.name {node.name!r}; valid choices: {', '.join(list_tasks())}")
        _at_least(node, "env", {"num_envs": 1, "episode_steps": 1})
        _one_of(node, "env", {"expert": ("scripted", "learned"), "angles": ("raw", "sincos")})


@dataclass
class ExpertConfig:
    """The expert: by default the task's own (``env.expert``); ``scripted`` is a
    hand-designed controller of the task, ``learned`` a shipped SAC actor.

    The other kinds make the scripted expert imperfect, to study label quality, and
    each reads one option: ``delayed`` acts ``delay`` steps late, ``noisy`` adds
    Gaussian noise of std ``noise_std`` times half the action range, and ``smoothed``
    outputs an exponential moving average of its actions with weight ``smoothing`` on
    the previous one. The defaults are those of :func:`torchrl_il.experts.make_expert`.
    """

    kind: str = II("env.expert")
    delay: int = 4
    noise_std: float = 0.2
    smoothing: float = 0.8
    #: ``learned`` only: an exported expert's ``.pt`` file; ``None`` uses the one shipped for the task.
    path: str | None = None

    @staticmethod
    def check(node: Any) -> None:
        """Refuses an unknown kind, a negative or fractional delay, negative noise, smoothing outside [0, 1)."""
        delay = node.get("delay")
        if delay is not None and (isinstance(delay, bool) or not isinstance(delay, int) or delay < 0):
            raise ConfigError(f"expert.delay must be an integer of at least 0, got {delay}")
        noise_std = node.get("noise_std")
        if noise_std is not None and not noise_std >= 0:
            raise ConfigError(f"expert.noise_std must be at least 0, got {noise_std}")
        smoothing = node.get("smoothing")
        if smoothing is not None and not 0 <= smoothing < 1:
            raise ConfigError(f"expert.smoothing must be in [0, 1), got {smoothing}")
        from torchrl_il.experts import EXPERT_KINDS

        _one_of(node, "expert", {"kind": EXPERT_KINDS})


@dataclass
class PolicyConfig:
    """A policy head over an MLP; ``_target_`` is its factory.

    ``chunk``, ``execute`` and ``temporal_ensemble`` are not the factory's: they
    configure the action chunks (:func:`~torchrl_il.policies.make_chunked_policy`).
    ``chunk = k > 1`` (``gaussian``, ``deterministic``, ``diffusion``, ``act``) makes the head
    predict the next ``k`` actions; they are executed by receding horizon, ``execute``
    of them before planning again (unset: all ``k``), or, with ``temporal_ensemble =
    m``, by ACT's temporal ensembling (a chunk planned at every step; never beside
    ``execute``).
    """

    _target_: str = MISSING
    name: str = MISSING
    num_cells: list[int] = field(default_factory=lambda: [256, 256])
    activation: str = "relu"
    chunk: int = 1
    execute: int | None = None
    temporal_ensemble: float | None = None

    @staticmethod
    def check(node: Any) -> None:
        """Refuses chunking options that do not go together, and chunks for a head that cannot predict them."""
        from torchrl_il.policies.chunking import check_chunking  # the stack loads when a config is checked

        try:
            check_chunking(node.get("name"), node.get("chunk", 1), node.get("execute"), node.get("temporal_ensemble"),
                           prefix="policy.")
        except ValueError as err:
            raise ConfigError(str(err)) from None


@dataclass
class GaussianPolicyConfig(PolicyConfig):
    """The default head; ``scale_lb`` bounds its scale below (:func:`~torchrl_il.policies.make_gaussian_policy`)."""

    _target_: str = "torchrl_il.policies.make_gaussian_policy"
    name: str = "gaussian"
    scale_lb: float = 0.3


@dataclass
class DeterministicPolicyConfig(PolicyConfig):
    _target_: str = "torchrl_il.policies.make_deterministic_policy"
    name: str = "deterministic"


@dataclass
class MoGPolicyConfig(PolicyConfig):
    _target_: str = "torchrl_il.policies.multimodal.make_mog_policy"
    name: str = "mog"
    num_components: int = 5
    scale_lb: float = 1e-3


@dataclass
class CVAEPolicyConfig(PolicyConfig):
    _target_: str = "torchrl_il.policies.multimodal.CVAEPolicy"
    name: str = "cvae"
    latent_dim: int = 2
    scale_lb: float = 1e-3


@dataclass
class RealNVPPolicyConfig(PolicyConfig):
    _target_: str = "torchrl_il.policies.multimodal.make_realnvp_policy"
    name: str = "realnvp"
    num_couplings: int = 4
    coupling_cells: list[int] = field(default_factory=lambda: [128, 128])
    max_log_scale: float = 2.0
    num_action_samples: int = 32


@dataclass
class SVGDPolicyConfig(PolicyConfig):
    _target_: str = "torchrl_il.policies.multimodal.SVGDPolicy"
    name: str = "svgd"
    latent_dim: int = 2
    num_particles: int = 16
    scale_lb: float = 1e-3


@dataclass
class AutoregressivePolicyConfig(PolicyConfig):
    _target_: str = "torchrl_il.policies.multimodal.make_autoregressive_policy"
    name: str = "autoregressive"
    #: Odd, so that a bin is centred on the middle of the range (zero torque on a
    #: symmetric range): with an even count, acting at bin centres never outputs it.
    num_bins: int = 33
    num_action_samples: int = 32


@dataclass
class DiffusionPolicyConfig(PolicyConfig):
    """``policy=diffusion``: a denoising diffusion head (:func:`~torchrl_il.policies.multimodal.make_diffusion_policy`).

    Trained on ``diffusion_steps`` noise levels, acting by ``ddim_steps`` DDIM steps
    with the moving average (decay ``ema``) of its weights, from noise held per
    episode (drawn from a generator seeded by ``seed``).
    """

    _target_: str = "torchrl_il.policies.multimodal.make_diffusion_policy"
    name: str = "diffusion"
    diffusion_steps: int = 100
    ddim_steps: int = 10
    ema: float = 0.995
    seed: int = 0

    @staticmethod
    def check(node: Any) -> None:
        """Refuses fewer than one diffusion step, DDIM steps outside [1, diffusion_steps], a decay outside [0, 1),
        and what :meth:`PolicyConfig.check` refuses."""
        PolicyConfig.check(node)
        steps = node.get("diffusion_steps")
        if steps is not None and steps < 1:
            raise ConfigError(f"policy.diffusion_steps must be at least 1, got {steps}")
        ddim = node.get("ddim_steps")
        if ddim is not None and steps is not None and not 1 <= ddim <= steps:
            raise ConfigError(f"policy.ddim_steps must be in [1, policy.diffusion_steps={steps}], got {ddim}")
        ema = node.get("ema")
        if ema is not None and not 0 <= ema < 1:
            raise ConfigError(f"policy.ema must be in [0, 1), got {ema}")
        from torchrl_il.policies.networks import ACTIVATIONS

        _one_of(node, "policy", {"activation": tuple(ACTIVATIONS)})


@dataclass
class ACTPolicyConfig(PolicyConfig):
    """``policy=act``: Action Chunking with Transformers (:func:`~torchrl_il.policies.multimodal.make_act_policy`).

    A CVAE over chunks of the next ``chunk`` actions (8 by default: the head predicts
    chunks unless ``policy.chunk=1``), acting from the prior's mean. The observation's
    features come from an MLP of ``num_cells``; the transformer has width
    ``hidden_dim``, ``num_heads`` attention heads, ``encoder_layers`` layers in each of
    its two encoders, ``decoder_layers`` in its decoder, feed-forward blocks of
    ``feedforward_dim`` and ``dropout`` (in training only); the style latent has
    ``latent_dim`` dimensions. Small by default, for CPU runs; ACT's own sizes are 512
    wide, 8 heads, 4 and 7 layers, a latent of 32.
    """

    _target_: str = "torchrl_il.policies.multimodal.make_act_policy"
    name: str = "act"
    num_cells: list[int] = field(default_factory=lambda: [128])
    chunk: int = 8
    hidden_dim: int = 64
    num_heads: int = 4
    encoder_layers: int = 1
    decoder_layers: int = 1
    feedforward_dim: int = 256
    latent_dim: int = 8
    dropout: float = 0.1

    @staticmethod
    def check(node: Any) -> None:
        """Refuses an odd or too small width, heads that do not divide it, sizes below one, a dropout
        outside [0, 1), an unknown activation, and what :meth:`PolicyConfig.check` refuses."""
        PolicyConfig.check(node)
        width = node.get("hidden_dim")
        if width is not None and (width < 2 or width % 2):
            raise ConfigError(f"policy.hidden_dim must be an even number of at least 2, got {width}")
        _at_least(node, "policy", {"num_heads": 1, "encoder_layers": 1, "decoder_layers": 1, "feedforward_dim": 1,
                                   "latent_dim": 1})
        heads = node.get("num_heads")
        if width is not None and heads is not None and width % heads:
            raise ConfigError(f"policy.num_heads must divide policy.hidden_dim={width}, got {heads}")
        dropout = node.get("dropout")
        if dropout is not None and not 0 <= dropout < 1:
            raise ConfigError(f"policy.dropout must be in [0, 1), got {dropout}")
        from torchrl_il.policies.networks import ACTIVATIONS

        _one_of(node, "policy", {"activation": tuple(ACTIVATIONS)})


@dataclass
class LossConfig:
    """The loss's options (the ``loss`` node), the keyword arguments of :func:`torchrl_il.objectives.make_loss`.

    ``label_margin``: the fraction of the half-range that labels are moved inside the
    action bounds (a tanh-squashed likelihood is infinite on them); ``action_dropout``:
    with ``backbone.previous_action=true``, the fraction of training examples whose
    previous action is zeroed. A head whose loss takes options of its own extends this
    node (its ``policy`` group file selects the extension).
    """

    label_margin: float = 1e-3
    action_dropout: float = 0.0

    @staticmethod
    def check(node: Any) -> None:
        """Refuses an action dropout outside [0, 1)."""
        dropout = node.get("action_dropout")
        if dropout is not None and not 0 <= dropout < 1:
            raise ConfigError(f"loss.action_dropout must be in [0, 1), got {dropout}")


@dataclass
class CVAELossConfig(LossConfig):
    """``policy=cvae``: the KL weight of :class:`~torchrl_il.objectives.CVAELoss` (1: the ELBO)."""

    kl_weight: float = 0.25


@dataclass
class SVGDLossConfig(LossConfig):
    """``policy=svgd``: the kernel bandwidth of :class:`~torchrl_il.objectives.SVGDLoss` (``None``: the median heuristic)."""

    bandwidth: float | None = None


@dataclass
class AutoregressiveLossConfig(LossConfig):
    """``policy=autoregressive``: the label smoothing, in bins, of :class:`~torchrl_il.objectives.AutoregressiveLoss`."""

    label_smoothing: float = 2.0


@dataclass
class ACTLossConfig(LossConfig):
    """``policy=act``: the KL weight of :class:`~torchrl_il.objectives.ACTLoss` (ACT's 10)."""

    kl_weight: float = 10.0

    @staticmethod
    def check(node: Any) -> None:
        """Refuses a negative KL weight, and what :meth:`LossConfig.check` refuses."""
        LossConfig.check(node)
        weight = node.get("kl_weight")
        if weight is not None and not weight >= 0:
            raise ConfigError(f"loss.kl_weight must be at least 0, got {weight}")

#: The ``loss`` schema of each policy head (the heads left out take :class:`LossConfig`).
HEAD_LOSS_CONFIGS = {"cvae": CVAELossConfig, "svgd": SVGDLossConfig, "autoregressive": AutoregressiveLossConfig,
                     "act": ACTLossConfig}


@dataclass
class BackboneConfig:
    """What sits between the observation and the policy head (the ``backbone`` group).

    ``mlp`` feeds the head the current inputs, ``history`` a window of the last
    ``length`` steps (zero-padded before an episode's start), ``lstm`` / ``gru`` the
    output of a recurrent cell of ``hidden_size`` trained on slices of
    ``sequence_length`` steps (``train.batch_size // sequence_length`` slices per
    step) drawn anywhere inside episodes (``slice_from: random``) or at their
    starts (``episode_start``). What the learner sees: ``observation: full`` or
    ``no_velocity`` (the task's velocity entries hidden), with the previous
    executed action appended (``previous_action``; ``loss.action_dropout`` zeroes it
    in a fraction of the training examples). ``angles: sincos`` shows the
    task's raw hinge angles (reacher's joints) as ``(cos, sin)``; a no-op on tasks
    without any (``TaskSpec.angle_dims``).
    """

    name: str = "mlp"
    observation: str = "full"
    previous_action: bool = False
    angles: str = II("env.angles")
    length: int = 1
    hidden_size: int = 128
    num_layers: int = 1
    sequence_length: int = 32
    slice_from: str = "random"

    @staticmethod
    def check(node: Any) -> None:
        """Refuses sizes below one and unknown inputs or slice starts."""
        _at_least(node, "backbone", {"length": 1, "hidden_size": 1, "num_layers": 1, "sequence_length": 1})
        _one_of(node, "backbone", {"observation": ("full", "no_velocity"), "angles": ("raw", "sincos"),
                                   "slice_from": ("random", "episode_start")})


@dataclass
class AlgoConfig:
    """The algorithm, and the rounds it collects and trains in.

    Interactive algorithms run ``rounds`` rounds; each collects about ``labels_per_round``
    expert labels in episodes cut to ``episode_steps`` steps, adds them to the
    aggregated dataset, and trains ``steps_per_round`` gradient steps, from the
    previous round's weights (``warm_start``) or from scratch. A warm-started learner's
    input normalizers keep the statistics of the first round's data unless
    ``refit_normalizers`` fits them again on the aggregate each round (a learner
    trained from scratch fits them on the aggregate anyway). For ``bc``,
    ``rounds: 0`` trains once on ``data.num_demos`` full demonstrations for
    ``train.steps`` steps; ``rounds > 0`` collects expert demonstrations round by
    round on the same budget as the interactive algorithms. ``workers > 0``
    collects in that many processes, through the TorchRL collector ``collector``
    names: ``multi_sync`` (``MultiSyncCollector``, worker processes of this one)
    or ``distributed`` (``torchrl.collectors.distributed.DistributedCollector`` with its
    ``mp`` launcher: worker processes joined by ``torch.distributed``). Whatever the
    collector and the number of workers, a batch of episodes runs on the same
    ``env.num_envs`` environments in all (split between the workers), each on its own
    task seed and with its own mixture coins, so the aggregated dataset has the same
    content as one collected in this process (``docs/cluster.md``).
    """

    name: str = "bc"
    rounds: int = 0
    labels_per_round: int = 1000
    episode_steps: int = II("env.episode_steps")
    steps_per_round: int = 600
    warm_start: bool = True
    refit_normalizers: bool = False
    workers: int = 0
    collector: str = "multi_sync"

    #: Whether the algorithm runs in rounds (``algo.rounds`` of at least 1).
    interactive = False

    @classmethod
    def check(cls, node: Any) -> None:
        """Refuses an unknown algorithm and counts out of range."""
        from torchrl_il.algorithms import ALGORITHMS

        if node.name not in ALGORITHMS:
            raise ConfigError(f"unknown algo.name {node.name!r}; valid choices: {', '.join(ALGORITHMS)}")
        _at_least(node, "algo", {"rounds": 0, "labels_per_round": 1, "episode_steps": 1, "steps_per_round": 0,
                                 "workers": 0})
        from torchrl_il.collectors import COLLECTORS

        _one_of(node, "algo", {"collector": COLLECTORS})
        if cls.interactive and node.rounds < 1:
            raise ConfigError(f"algo.rounds must be at least 1 for algo={node.name}, got {node.rounds}")


@dataclass
class CorrectiveConfig(AlgoConfig):
    """``bc_corrective``: demonstrations plus expert labels on perturbed physics states.

    A ``corrective_fraction`` of each round's labels are perturbed states near the
    round's demonstrations: joint positions moved by ``position_scale`` and
    velocities by ``velocity_scale`` standard deviations (in the joints' units).
    """

    name: str = "bc_corrective"
    rounds: int = 10
    corrective_fraction: float = 0.5
    position_scale: float = 0.1
    velocity_scale: float = 0.5

    interactive = True

    @classmethod
    def check(cls, node: Any) -> None:
        super().check(node)
        _at_least(node, "algo", {"position_scale": 0, "velocity_scale": 0})
        _in_unit_interval(node, "algo", ("corrective_fraction",))


_SCHEDULES = "torchrl_il.collectors.schedules"


@dataclass
class BetaScheduleConfig:
    """DAgger's beta schedule, a :class:`~torchrl_il.collectors.BetaSchedule`; ``first_round`` as it is.

    The other schedules extend it with their options: choose one with
    ``algo/beta_schedule=constant|linear|exponential|first_round``.
    """

    _target_: str = f"{_SCHEDULES}.FirstRoundBeta"


@dataclass
class ConstantBetaConfig(BetaScheduleConfig):
    """``constant``: ``beta`` every round."""

    _target_: str = f"{_SCHEDULES}.ConstantBeta"
    beta: float = 1.0


@dataclass
class LinearBetaConfig(BetaScheduleConfig):
    """``linear``: ``beta0`` in round 0, falling linearly to 0 at ``rounds_to_zero``."""

    _target_: str = f"{_SCHEDULES}.LinearBeta"
    beta0: float = 1.0
    rounds_to_zero: int = 5


@dataclass
class ExponentialBetaConfig(BetaScheduleConfig):
    """``exponential``: ``p ** i`` in round ``i``."""

    _target_: str = f"{_SCHEDULES}.ExponentialBeta"
    p: float = 0.5


@dataclass
class DAggerConfig(AlgoConfig):
    """``dagger``: the expert acts with probability beta (per ``mix_mode``), labels always.

    ``beta_schedule`` is a config node with a ``_target_`` (:class:`BetaScheduleConfig`),
    chosen from the ``algo/beta_schedule`` group: ``first_round`` (the default),
    ``constant`` (``beta``), ``linear`` (``beta0`` to 0 over ``rounds_to_zero``
    rounds) or ``exponential`` (``p ** i``).
    """

    name: str = "dagger"
    rounds: int = 10
    beta_schedule: BetaScheduleConfig = field(default_factory=BetaScheduleConfig)
    mix_mode: str = "step"

    interactive = True

    @classmethod
    def check(cls, node: Any) -> None:
        super().check(node)
        _one_of(node, "algo", {"mix_mode": ("step", "episode")})
        schedule = node.get("beta_schedule")
        if schedule is not None:
            _at_least(schedule, "algo.beta_schedule", {"rounds_to_zero": 0})
            _in_unit_interval(schedule, "algo.beta_schedule", ("beta", "beta0", "p"))


@dataclass
class DARTConfig(AlgoConfig):
    """``dart``: the expert drives with Gaussian noise on its executed action.

    ``noise_std`` is the first round's standard deviation, a fraction of the half
    action range. ``noise_fit: learner_error`` then sets each round's covariance
    (diagonal) to ``noise_gain`` times the trained learner's squared error on
    ``held_out_episodes`` episodes of the noisy expert it was not trained on (Laskey
    et al., 2017), labelled but not stored (queries, not labels); ``fixed`` keeps
    ``noise_std``.
    """

    name: str = "dart"
    rounds: int = 10
    noise_std: float = 0.2
    noise_fit: str = "learner_error"
    noise_gain: float = 1.0
    held_out_episodes: int = 1

    interactive = True

    @classmethod
    def check(cls, node: Any) -> None:
        super().check(node)
        _at_least(node, "algo", {"noise_std": 0, "noise_gain": 0, "held_out_episodes": 1})
        _one_of(node, "algo", {"noise_fit": ("learner_error", "fixed")})


@dataclass
class HGDAggerConfig(AlgoConfig):
    """``hg_dagger``: the learner drives and the expert takes over while a gate fires.

    ``gate: expert`` fires where the learner's action is more than ``threshold``
    (fraction of the action range, max-norm) from the expert's; ``gate: ensemble``
    (``hg_dagger_ensemble``) where the spread of ``ensemble_size`` learner heads
    exceeds ``threshold``, the spread alone (``ensemble_dagger`` is the full rule). The
    expert keeps control ``hold`` steps after the gate last fired. A round drives
    until ``labels_per_round`` takeover labels are in or ``max_steps_factor`` times
    that many environment steps have run.
    """

    name: str = "hg_dagger"
    rounds: int = 10
    gate: str = "expert"
    threshold: float = 0.1
    hold: int = 10
    ensemble_size: int = 5
    max_steps_factor: int = 10

    interactive = True

    @classmethod
    def check(cls, node: Any) -> None:
        super().check(node)
        _at_least(node, "algo", {"hold": 0, "ensemble_size": 1, "max_steps_factor": 1})
        _one_of(node, "algo", {"gate": ("expert", "ensemble")})
        if node.name == "hg_dagger_ensemble" and node.gate != "ensemble":
            raise ConfigError("algo=hg_dagger_ensemble needs algo.gate=ensemble")
        if node.gate == "ensemble" and node.ensemble_size < 2:
            raise ConfigError(f"algo.gate=ensemble needs algo.ensemble_size of at least 2, got {node.ensemble_size}")


@dataclass
class EnsembleDAggerConfig(AlgoConfig):
    """``ensemble_dagger``: EnsembleDAgger (Menda et al., 2019).

    An ensemble of ``ensemble_size`` learner heads drives while the spread of their
    actions is at most ``spread_threshold`` and their mean action is within
    ``threshold`` of the expert's (both fractions of the action range, max over
    action dimensions); otherwise the expert acts, for at least ``hold`` steps after
    the gate last fired. The expert labels every visited state, and the rounds are
    aggregated as DAgger's are.
    """

    name: str = "ensemble_dagger"
    rounds: int = 10
    gate: str = "ensemble_dagger"
    threshold: float = 0.1
    spread_threshold: float = 0.05
    hold: int = 0
    ensemble_size: int = 5

    interactive = True

    @classmethod
    def check(cls, node: Any) -> None:
        super().check(node)
        _at_least(node, "algo", {"hold": 0, "ensemble_size": 2, "threshold": 0, "spread_threshold": 0})
        _one_of(node, "algo", {"gate": ("ensemble_dagger",)})


#: the algorithms that train a SAC learner on a reward made of the demonstrations
OFF_POLICY_ALGOS = ("gail", "airl", "sqil")


@dataclass
class OffPolicyConfig(AlgoConfig):
    """What ``gail``, ``airl`` and ``sqil`` share: a SAC learner on a reward made of the demonstrations.

    The learner runs ``env_steps`` environment steps (summed over ``env.num_envs``
    environments), the first ``init_random_steps`` with uniform random actions, with
    ``updates_per_frame`` SAC updates per step after them; ``compile`` (default) runs each
    update as one compiled graph, 1.9x TorchRL's eager ``SACLoss`` loop (``docs/benchmarks.md``),
    eager where it cannot compile (``false``: ``SACLoss``, eagerly). ``bc_steps > 0``
    first trains the actor by BC on the same demonstrations. The actor is the ``policy``
    (``gaussian``); the critics are ``critic_num_cells`` MLPs.
    """

    name: str = MISSING
    env_steps: int = 100_000
    init_random_steps: int = 5_000
    frames_per_batch: int = 128
    updates_per_frame: float = 1.0
    buffer_size: int = 1_000_000
    critic_num_cells: list[int] = field(default_factory=lambda: [256, 256])
    sac_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    alpha_init: float = 0.1
    compile: bool = True
    bc_steps: int = 0
    eval_every: int = 10_000
    checkpoint_every: int = 10_000

    @classmethod
    def check(cls, node: Any) -> None:
        super().check(node)
        _at_least(node, "algo", {"env_steps": 1, "frames_per_batch": 1, "eval_every": 1,
                                 "init_random_steps": 0, "bc_steps": 0, "checkpoint_every": 0})


@dataclass
class AdversarialConfig(OffPolicyConfig):
    """``gail`` and ``airl``: one discriminator update every ``disc_every`` steps, with the
    gradient penalty on its logits (weight ``grad_penalty``), the reward clipped to
    ``[-reward_clip, reward_clip]``."""

    disc_num_cells: list[int] = field(default_factory=lambda: [256, 256])
    disc_lr: float = 3e-4
    disc_every: int = 8
    grad_penalty: float = 1.0
    reward_clip: float = 10.0

    @classmethod
    def check(cls, node: Any) -> None:
        super().check(node)
        _at_least(node, "algo", {"disc_every": 1, "grad_penalty": 0})


@dataclass
class GAILConfig(AdversarialConfig):
    """``gail``: a discriminator ``D(s, a)`` between expert and learner transitions
    (``GAILLoss``), SAC on its log-odds."""

    name: str = "gail"


@dataclass
class AIRLConfig(AdversarialConfig):
    """``airl`` (Fu et al., 2018): ``f = g(s) + gamma h(s') - h(s)``, ``D = exp(f) / (exp(f) + pi(a|s))``,
    SAC on ``log D - log(1 - D) = f - log pi(a|s)``."""

    name: str = "airl"


@dataclass
class SQILConfig(OffPolicyConfig):
    """``sqil`` (Reddy et al., 2020): demonstrations with reward 1, the learner's transitions
    with reward 0, each batch ``demo_fraction`` demonstrations."""

    name: str = "sqil"
    demo_fraction: float = 0.5

    @classmethod
    def check(cls, node: Any) -> None:
        super().check(node)
        if not 0.0 < node.demo_fraction < 1.0:
            raise ConfigError(f"algo.demo_fraction must be in (0, 1), got {node.demo_fraction}")


@dataclass
class LoggerConfig:
    """``wandb`` (offline unless ``mode=online``), ``csv`` or ``none``."""

    kind: str = "wandb"
    mode: str = "offline"
    project: str = "torchrl_il"

    @staticmethod
    def check(node: Any) -> None:
        from torchrl_il.loggers import LOGGER_KINDS

        _one_of(node, "logger", {"kind": LOGGER_KINDS, "mode": ("offline", "online", "disabled")})


@dataclass
class DataConfig:
    """Demonstrations: collected on the fly, or read from ``path`` (or the local Minari dataset ``id``).

    ``format``: ``auto`` recognises a project, Minari or LeRobot v3 folder
    (docs/datasets.md); ``id`` names a dataset under ``MINARI_DATASETS_PATH`` and
    needs ``format=minari``.
    """

    num_demos: int = 10
    val_episodes: int = 2
    path: str | None = None
    format: str = "auto"
    id: str | None = None
    seed: int = 100_000

    #: ``torchrl_il.data.interchange.FORMATS``, spelled here so that checking a config loads no torch.
    FORMATS: ClassVar[tuple[str, ...]] = ("auto", "native", "minari", "lerobot")

    @staticmethod
    def check(node: Any) -> None:
        _at_least(node, "data", {"num_demos": 1, "val_episodes": 0})
        _one_of(node, "data", {"format": DataConfig.FORMATS})
        if node.get("id") is not None:
            if node.get("format") != "minari":
                raise ConfigError(f"data.id names a local Minari dataset and needs data.format=minari, "
                                  f"got data.format={node.get('format')!r}")
            if node.get("path"):
                raise ConfigError("data.path and data.id both name a dataset; give one of them")


@dataclass
class TrainConfig:
    steps: int = 3000
    batch_size: int = 256
    lr: float = 1e-3
    val_every: int = 500
    eval_every: int = 0
    compile: bool = False
    matmul_precision: str = "float32"
    #: the most global gradient norm of a step (larger gradients are rescaled); 0: no clipping.
    grad_clip: float = 0.0
    #: ``constant``; ``cosine``: annealed within each training call (BC's one run, each
    #: round of a run in rounds) from ``lr`` to ``lr * lr_final``; ``auto``: cosine for a
    #: run in rounds, constant for BC's one training (docs/defaults.md measures both).
    lr_schedule: str = "auto"
    lr_final: float = 0.0
    progress: bool = True
    #: where the learner trains (its parameters, its optimizer state, its minibatches):
    #: ``auto`` (a GPU where one is present, else the CPU), ``cpu`` or ``cuda``. Collection
    #: and evaluation stay on the CPU, with the trained weights copied there after each
    #: round; checkpoints load on either device.
    device: str = "auto"
    #: torch's intra-op threads for the run; 0 keeps torch's default (one per core).
    #: The networks here are small: a second thread costs more than it gives (a default
    #: DAgger run on 2 cores: 30.6 s with one, 40.3 s with two), parallel sweeps want one
    #: per job, and a single run's spare core evaluates beside it (``eval.background``).
    threads: int = 1

    @staticmethod
    def check(node: Any) -> None:
        """Refuses counts out of range, a non-positive learning rate, an unknown precision and
        ``device=cuda`` where torch sees no GPU."""
        _at_least(node, "train", {"steps": 0, "batch_size": 1, "val_every": 0, "eval_every": 0, "threads": 0,
                                  "grad_clip": 0})
        if not 0 < node.lr:
            raise ConfigError(f"train.lr must be positive, got {node.lr}")
        from torchrl_il.trainers.device import DEVICES, resolve_device

        _one_of(node, "train", {"matmul_precision": ("float32", "bfloat16"), "lr_schedule": ("auto", "constant", "cosine"),
                                "device": DEVICES})
        if node.get("device") is not None:
            try:
                resolve_device(node.device)
            except ValueError as err:
                raise ConfigError(str(err)) from None
        if not 0 <= node.lr_final <= 1:
            raise ConfigError(f"train.lr_final must be in [0, 1], got {node.lr_final}")


@dataclass
class EvalConfig:
    """Evaluation seeds ``seed .. seed + episodes - 1``; disagreement tolerance.

    ``episodes`` is the final evaluation's; the evaluations along a run (each round of
    an interactive run, BC's and GAIL's periodic ones) take the first
    ``min(round_episodes, episodes)`` of those seeds, to keep runs cheap. Each is
    normalized by the expert's and the random policy's returns on its own seeds.

    ``sample``: the final evaluation is also run with the learner sampling its
    actions (``results.json``'s ``eval_sample``), beside its deterministic rule.

    ``background``: where a run in rounds evaluates its learners: ``auto`` in a
    worker process on a spare core, beside the next round, for a single run (not
    the jobs of a multirun) and the evaluations that draw no random numbers, with
    the same results; ``always`` whenever possible; ``never`` in the run's process
    (:mod:`torchrl_il.evaluation.background`).
    """

    episodes: int = 30
    round_episodes: int = 10
    seed: int = 0
    tolerance: float = 0.1
    sample: bool = True
    background: str = "auto"

    @staticmethod
    def check(node: Any) -> None:
        from torchrl_il.evaluation.background import BACKGROUND_CHOICES

        _at_least(node, "eval", {"episodes": 1, "round_episodes": 1})
        if node.background not in BACKGROUND_CHOICES:
            raise ConfigError(f"eval.background must be one of {', '.join(BACKGROUND_CHOICES)}, "
                              f"got {node.background!r}")
        if not 0 <= node.tolerance <= 1:
            raise ConfigError(f"eval.tolerance must be in [0, 1], got {node.tolerance}")


@dataclass
class Config:
    env: EnvConfig = MISSING
    expert: ExpertConfig = MISSING
    policy: PolicyConfig = MISSING
    backbone: BackboneConfig = MISSING
    loss: LossConfig = field(default_factory=LossConfig)
    algo: AlgoConfig = MISSING
    logger: LoggerConfig = MISSING
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    seed: int = 0


def _quiet_launcher_schema_matching() -> None:
    """``conf/hydra/launcher/{joblib,submitit_local,submitit_slurm}.yaml`` are named after the plugins' schemas,
    so Hydra 1.3 checks them against those (its "automatic schema matching", which warns that it is
    deprecated): the check is wanted, the warning is not. The files are complete (with ``_target_``), so
    they work the same where a later Hydra no longer matches them."""
    warnings.filterwarnings("ignore", message=r"\n'hydra/launcher/(joblib|submitit_local|submitit_slurm)' is validated against "
                            "ConfigStore schema", category=UserWarning)


# At import as well: a joblib worker composes each job's config again, in a process that
# imported the library to unpickle the task but never called register_configs.
_quiet_launcher_schema_matching()


def register_configs() -> None:
    """Stores the schemas; YAML group files extend them through their ``defaults``.

    The schemas sit at the root of the store (``schema_<group>[_<name>]``), outside the
    config groups, so that they are no choice of a group: ``env=schema_env`` does not
    exist, and Hydra's list of a group's options holds only the real ones. A group
    file extends its schema with ``- /schema_env@_here_``.
    """
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    _quiet_launcher_schema_matching()
    for name, node in (
        ("schema_env", EnvConfig),
        ("schema_expert", ExpertConfig),
        ("schema_policy_gaussian", GaussianPolicyConfig),
        ("schema_policy_deterministic", DeterministicPolicyConfig),
        ("schema_policy_mog", MoGPolicyConfig),
        ("schema_policy_cvae", CVAEPolicyConfig),
        ("schema_policy_realnvp", RealNVPPolicyConfig),
        ("schema_policy_svgd", SVGDPolicyConfig),
        ("schema_policy_autoregressive", AutoregressivePolicyConfig),
        ("schema_policy_diffusion", DiffusionPolicyConfig),
        ("schema_policy_act", ACTPolicyConfig),
        ("schema_backbone", BackboneConfig),
        ("schema_loss", LossConfig),
        ("schema_loss_cvae", CVAELossConfig),
        ("schema_loss_svgd", SVGDLossConfig),
        ("schema_loss_autoregressive", AutoregressiveLossConfig),
        ("schema_loss_act", ACTLossConfig),
        ("schema_algo", AlgoConfig),
        ("schema_algo_corrective", CorrectiveConfig),
        ("schema_algo_dagger", DAggerConfig),
        ("schema_beta_schedule", BetaScheduleConfig),
        ("schema_beta_schedule_constant", ConstantBetaConfig),
        ("schema_beta_schedule_linear", LinearBetaConfig),
        ("schema_beta_schedule_exponential", ExponentialBetaConfig),
        ("schema_algo_dart", DARTConfig),
        ("schema_algo_hg_dagger", HGDAggerConfig),
        ("schema_algo_ensemble_dagger", EnsembleDAggerConfig),
        ("schema_algo_gail", GAILConfig),
        ("schema_algo_airl", AIRLConfig),
        ("schema_algo_sqil", SQILConfig),
        ("schema_logger", LoggerConfig),
    ):
        cs.store(name=name, node=node)


@dataclass
class CollectConfig:
    """``scripts/collect_demos.py``: expert episodes of a task written to ``out``."""

    env: EnvConfig = MISSING
    expert: ExpertConfig = MISSING
    episodes: int = 25
    seed: int = 100_000
    out: str = MISSING


def register_collect_config() -> None:
    register_configs()
    ConfigStore.instance().store(name="base_collect", node=CollectConfig)


@dataclass
class TrainExpertConfig:
    """``scripts/train_expert.py``: train a SAC expert on ``env`` and export it to ``out``.

    ``resume=true`` continues from the checkpoint in the run directory ``run_dir``.
    ``out`` defaults to ``<run_dir>/expert/<task>.pt``.
    """

    env: EnvConfig = MISSING
    logger: LoggerConfig = MISSING
    sac: SACSettings = field(default_factory=SACSettings)
    seed: int = 0
    threads: int = 1
    run_dir: str = MISSING
    resume: bool = False
    out: str | None = None
    #: final evaluation of the exported actor: episodes on seeds 0 .. final_episodes - 1
    final_episodes: int = 10
    #: short episodes replayed by the tests: their length and how many (seeds 0 ..)
    check_steps: int = 100
    check_episodes: int = 3


def register_train_expert_config() -> None:
    register_configs()
    ConfigStore.instance().store(name="base_train_expert", node=TrainExpertConfig)
