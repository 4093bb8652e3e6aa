"""Evaluation: returns over fixed seeds, normalized return, success, and disagreement.

The disagreement rate is the cost ``c(s, a)`` of the compounding-error analysis: the
fraction of the learner's own visited states where its action differs from the
expert's by more than a tolerance (max-norm, as a fraction of the action range), the
expert being queried on exactly those states.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase, set_interaction_type
from torchrl.data import TensorSpec
from torchrl.envs import EnvBase

from torchrl_il import keys
from torchrl_il.envs import EnvSource, action_bounds, as_env, get_task, rollout_steps
from torchrl_il.policies.mode_function import deterministic_action_fn
from torchrl_il.policies.seeding import reseed

__all__ = [
    "INTERACTIONS",
    "dataset_normalized_score",
    "EvalResult",
    "LabelledPolicy",
    "alive_mask",
    "disagreement",
    "episode_costs",
    "evaluate",
    "labelled_rollout",
    "normalized_return",
    "rollout",
]


@dataclass
class EvalResult:
    """What an evaluation measured.

    Attributes:
        return_mean: mean episode return.
        return_std: standard deviation of the episode return (population).
        episodes: how many episodes.
        returns: the episode returns, in seed order.
        success_rate: fraction of successful episodes, ``None`` where the task defines none.
        disagreement_rate: fraction of visited states with a disagreement, ``None``
            without an expert.
        cost_per_step: the disagreement indicator averaged over episodes, per step.
        outcomes: the task's per-episode outcomes (``TaskSpec.outcomes``), in seed
            order, ``None`` where the task defines none.
    """

    return_mean: float
    return_std: float
    episodes: int
    returns: list[float]
    success_rate: float | None = None
    disagreement_rate: float | None = None
    cost_per_step: list[float] | None = None
    outcomes: dict[str, list] | None = None

    def summary(self) -> dict:
        """The scalar fields, as written in ``results.json``."""
        out = asdict(self)
        out.pop("returns")
        out.pop("cost_per_step")
        return out


#: How a policy acts in evaluation: its deterministic rule, or plain sampling.
INTERACTIONS = {"deterministic": InteractionType.DETERMINISTIC, "random": InteractionType.RANDOM}


def _interaction(name: str) -> InteractionType:
    if name not in INTERACTIONS:
        raise ValueError(f"unknown interaction {name!r}; valid choices: {', '.join(INTERACTIONS)}")
    return INTERACTIONS[name]


def rollout(
    env: EnvBase,
    policy: TensorDictModuleBase,
    *,
    max_steps: int = 1000,
    interaction: str = "deterministic",
) -> TensorDictBase:
    """Runs one episode in each environment of the batch.

    ``interaction="deterministic"`` acts with the policy's deterministic rule (the
    mode of a unimodal head, a committed mode of a multimodal one); ``"random"``
    samples from the policy's distribution at every step.
    """
    with torch.no_grad(), set_interaction_type(_interaction(interaction)):
        return env.rollout(max_steps, policy, break_when_any_done=False)


def disagreement(
    learner_action: torch.Tensor,
    expert_action: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
    tolerance: float = 0.1,
) -> torch.Tensor:
    """``1.0`` where ``max_i |a_i - a*_i| / (high_i - low_i)`` exceeds ``tolerance``, else 0."""
    gap = ((learner_action - expert_action).abs() / (high - low)).amax(-1)
    return (gap > tolerance).float()


def normalized_return(learner: float, expert: float, random: float) -> float:
    """``(learner - random) / (expert - random)``, the D4RL convention."""
    return (learner - random) / (expert - random)


def dataset_normalized_score(learner: float, scores: dict[str, float]) -> float:
    """D4RL's normalized score against a dataset's reference scores, in percent.

    ``100 * (learner - min) / (max - min)`` with ``scores = {"min": ref_min_score, "max":
    ref_max_score}`` (a Minari dataset's, :func:`~torchrl_il.data.minari_format.reference_scores`):
    0 is the dataset's random policy, 100 its expert.

    Example:
        >>> dataset_normalized_score(-150.0, {"min": -1200.0, "max": -150.0})
        100.0
    """
    return 100.0 * (learner - scores["min"]) / (scores["max"] - scores["min"])


def _episodes_of(env: EnvBase) -> int:
    return env.batch_size.numel() if env.batch_size else 1


class LabelledPolicy(TensorDictModuleBase):
    """The evaluation's step: the policy acts, and the expert labels the state it acted on.

    The same work per step as the collection mixture with the learner in control:
    under the deterministic rule, a head of :mod:`torchrl_il.policies` acts through
    its plain mode function (:func:`~torchrl_il.policies.mode_function.deterministic_action_fn`,
    the same action without the TensorDict round trip); any other policy, and any
    policy when sampling, acts through its TensorDict interface.

    Args:
        policy: writes ``"action"``.
        expert: writes ``"expert_action"``, or ``None``.
        interaction: ``"deterministic"`` or ``"random"``.
    """

    def __init__(self, policy: TensorDictModuleBase, expert: TensorDictModuleBase | None = None, *,
                 interaction: str = "deterministic") -> None:
        super().__init__()
        self.policy = policy
        self.expert = expert
        self.interaction = _interaction(interaction)
        self._direct = deterministic_action_fn(policy) if self.interaction is InteractionType.DETERMINISTIC else None
        modules = [policy] if expert is None else [policy, expert]
        self.in_keys = list(dict.fromkeys(k for m in modules for k in m.in_keys))
        self.out_keys = [keys.ACTION] if expert is None else [keys.ACTION, keys.EXPERT_ACTION]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_interaction_type(self.interaction):
            if self._direct is not None:
                in_key, mode = self._direct
                tensordict.set(keys.ACTION, mode(tensordict.get(in_key)))
            else:
                self.policy(tensordict)
            if self.expert is not None:
                self.expert(tensordict)
        return tensordict


#: What an evaluation keeps of each step: the state, the actions, and what followed.
EVALUATION_KEYS = (keys.OBSERVATION, keys.ACTION, keys.EXPERT_ACTION, keys.IS_INIT, keys.STEP_COUNT,
                   (keys.NEXT, keys.OBSERVATION), (keys.NEXT, keys.REWARD), (keys.NEXT, keys.DONE),
                   (keys.NEXT, keys.TERMINATED), (keys.NEXT, keys.TRUNCATED))


def _side_by_side(env: EnvBase, policy: LabelledPolicy, max_steps: int) -> TensorDictBase:
    """``max_steps`` steps of every environment of the batch: ``[num_envs, max_steps]`` transitions.

    The loop of TorchRL's ``Collector`` and of ``env.rollout(max_steps,
    break_when_any_done=False)``: reset, then the policy and
    ``env.step_and_maybe_reset`` at every step (an environment that is done starts
    its next episode in place), so the same transitions. Only
    :data:`EVALUATION_KEYS` are kept, as tensors stacked once at the end, rather than
    a TensorDict per step written into a preallocated buffer of every entry.
    """
    batch = env.batch_size
    with torch.no_grad(), set_interaction_type(policy.interaction):
        tensordict = env.reset()
        steps: list[TensorDictBase] = []
        for _ in range(max_steps):
            tensordict = policy(tensordict)
            tensordict, next_tensordict = env.step_and_maybe_reset(tensordict)
            steps.append(tensordict)
            tensordict = next_tensordict
    wanted = [key for key in EVALUATION_KEYS if key in steps[0].keys(include_nested=True)]
    data = TensorDict({key: torch.stack([step.get(key) for step in steps], len(batch)) for key in wanted},
                      batch_size=(*batch, max_steps))
    return data if batch else data.unsqueeze(0)


def labelled_rollout(
    policy: TensorDictModuleBase,
    env: EnvSource | None = None,
    *,
    task: str | None = None,
    episodes: int | None = None,
    seed: int = 0,
    expert: TensorDictModuleBase | None = None,
    max_steps: int | None = None,
    interaction: str = "deterministic",
) -> tuple[TensorDictBase, TensorSpec]:
    """The policy's own episodes, one per environment of the batch, the expert labelling every state.

    With a task name, episode ``i`` runs on task seed ``seed + i`` (``episodes``
    environments, 10 by default); an environment or factory runs one episode per
    environment of its batch. See :func:`evaluate` for the arguments.

    Returns:
        ``([episodes, T] transitions, the action spec)``; with an expert they hold its
        ``"expert_action"`` on each visited state.
    """
    if env is None:
        env = task
    if env is None:
        raise ValueError("labelled_rollout needs an env, an env factory or a task name")
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    _interaction(interaction)
    if max_steps is None:
        max_steps = rollout_steps(task if task is not None else env if isinstance(env, str) else None)
    env, built = as_env(env, seed=seed, num_envs=10 if episodes is None else episodes)
    if episodes is not None and episodes != _episodes_of(env):
        raise ValueError(f"episodes={episodes}, but the environment runs {_episodes_of(env)} side by side "
                         "(one episode per environment of its batch)")
    # A policy's own generators (the diffusion head's held noise) restart from the evaluation
    # seed: the same weights on the same seeds give the same episodes.
    reseed(policy, seed)
    modules = [policy] if expert is None else [policy, expert]
    for module in modules:
        primer = getattr(module, "make_primer", lambda: None)()
        for transform in primer if isinstance(primer, (list, tuple)) else [primer]:
            if transform is not None:
                env = env.append_transform(transform)
    # The policy acts; the expert, after it, only labels the same states.
    data = _side_by_side(env, LabelledPolicy(policy, expert, interaction=interaction), max_steps)
    if built:
        env.close()
    return data, env.action_spec


def alive_mask(data: TensorDictBase) -> torch.Tensor:
    """``[episodes, T]``: True up to and including each episode's first done."""
    done = data.get((keys.NEXT, keys.DONE)).squeeze(-1)
    return (done.long().cumsum(-1) - done.long()) == 0


def _held_after_end(values: torch.Tensor, alive: torch.Tensor) -> torch.Tensor:
    """``[episodes, T, ...]`` values with each episode's last alive step repeated after it."""
    last = alive.sum(-1, keepdim=True) - 1
    index = torch.minimum(torch.arange(alive.shape[-1], device=alive.device), last)
    index = index.reshape(*index.shape, *([1] * (values.ndim - index.ndim))).expand_as(values)
    return values.gather(1, index)


def episode_costs(data: TensorDictBase, action_spec: TensorSpec, tolerance: float = 0.1) -> torch.Tensor:
    """The cost ``c(s_t, a_t)`` of every step of labelled episodes, ``[episodes, T]``.

    :func:`disagreement` of the executed ``"action"`` and the ``"expert_action"``, zero
    after an episode's end. This is the one definition of the cost, used by
    :func:`evaluate` and by the compounding-error analysis.
    """
    low, high = action_bounds(action_spec)
    cost = disagreement(data.get(keys.ACTION), data.get(keys.EXPERT_ACTION), low, high, tolerance)
    return cost * alive_mask(data)


def evaluate(
    policy: TensorDictModuleBase,
    env: EnvSource | None = None,
    *,
    task: str | None = None,
    episodes: int | None = None,
    seed: int = 0,
    expert: TensorDictModuleBase | None = None,
    tolerance: float = 0.1,
    max_steps: int | None = None,
    interaction: str = "deterministic",
) -> EvalResult:
    """Evaluates a policy on fixed seeds: with a task name, episode ``i`` runs on task seed ``seed + i``.

    All episodes run side by side in one batched environment, one per environment.
    With an ``expert`` (writing ``"expert_action"``), it is queried on every state the
    policy visits and the disagreement rate is measured.

    Args:
        policy: writes ``"action"``.
        env: a registered task name (built as ``make_env(env, seed=seed,
            num_envs=episodes)``), a TorchRL environment (left open, with the
            policy's and the expert's state entries appended where they have any),
            or a factory of one; ``None`` takes ``task``.
        task: the registered task whose success test and outcomes are reported;
            defaults to ``env`` when it is a name (without one, ``success_rate``
            and ``outcomes`` are ``None``).
        episodes: how many episodes: 10 by default with a task name; an environment
            runs one per environment of its batch (``episodes``, if given, must agree).
        seed: with a task name, the first seed; also the seed every generator the
            policy keeps of its own restarts from (:func:`~torchrl_il.policies.reseed`:
            the diffusion head's held noise), so that two evaluations of the same
            weights on the same seeds are the same.
        expert: the expert to compare against, or ``None``.
        tolerance: the disagreement threshold, a fraction of the action range.
        max_steps: the episode length cap; ``None``, the task's
            :func:`~torchrl_il.envs.rollout_steps` (1000, or a TorchRL task's shorter episodes).
        interaction: ``"deterministic"`` (the policy's deterministic rule) or
            ``"random"`` (plain sampling); see :func:`rollout`.

    Example:
        >>> from torchrl_il.envs import make_env
        >>> from torchrl_il.experts import make_expert
        >>> spec = make_env("cartpole_balance").action_spec
        >>> expert = make_expert("cartpole_balance", action_spec=spec, action_key="action")
        >>> evaluate(expert, "cartpole_balance", episodes=2).return_mean > 900
        True
        >>> env = make_env("cartpole_balance", seed=0, num_envs=2)
        >>> evaluate(expert, env, task="cartpole_balance").returns == evaluate(
        ...     expert, "cartpole_balance", episodes=2).returns
        True
    """
    if isinstance(env, str):
        task = env if task is None else task
    data, action_spec = labelled_rollout(policy, env, task=task, episodes=episodes, seed=seed, expert=expert,
                                         max_steps=max_steps, interaction=interaction)
    alive = alive_mask(data)
    rewards = data.get((keys.NEXT, keys.REWARD)).squeeze(-1) * alive
    returns = rewards.sum(-1)
    result = EvalResult(
        return_mean=returns.mean().item(),
        return_std=returns.std(unbiased=False).item(),
        episodes=data.shape[0],
        returns=returns.tolist(),
    )
    if task is None:
        return _with_disagreement(result, data, action_spec, alive, expert, tolerance)
    spec = get_task(task)
    observations = None
    if spec.success_from == "observations" or spec.outcomes is not None:
        observations = _held_after_end(data.get((keys.NEXT, keys.OBSERVATION)), alive)
    if spec.success is not None:
        judged = observations if spec.success_from == "observations" else rewards
        result.success_rate = spec.success(judged).float().mean().item()
    if spec.outcomes is not None:
        result.outcomes = {name: value.tolist() for name, value in spec.outcomes(observations).items()}
    return _with_disagreement(result, data, action_spec, alive, expert, tolerance)


def _with_disagreement(result: EvalResult, data: TensorDictBase, action_spec: TensorSpec, alive: torch.Tensor,
                       expert: TensorDictModuleBase | None, tolerance: float) -> EvalResult:
    if expert is not None:
        cost = episode_costs(data, action_spec, tolerance)
        result.disagreement_rate = (cost.sum() / alive.sum()).item()
        result.cost_per_step = (cost.sum(0) / alive.sum(0).clamp_min(1)).tolist()
    return result

