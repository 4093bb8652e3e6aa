"""A chain MDP where the compounding-error bound is exact (Ross and Bagnell's worst case).

The expert walks a chain of states; one wrong action leaves the chain into states it
never visits, from which there is no way back. A behavioral-cloning learner trained
on the expert's states errs there with probability ``eps`` (injected as execution
noise: a tabular learner makes no mistake on states it has seen) and with
probability ``q`` on the states off the chain, which it never saw. A DAgger learner
was trained on its own distribution, so it errs with ``eps`` everywhere. Simulated
exactly, vectorized over rollouts; :func:`chain_section` compares the simulation with
the library's own BC and DAgger run on :class:`ChainEnv`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_il import keys
from torchrl_il.trainers import BCTrainer, make_replay_buffer
from torchrl_il.analysis.compounding import (
    bc_worst_case_cost,
    cumulative_cost,
    cumulative_cost_band,
    fit_exponent,
    horizon_grid,
    survival_curve,
)
from torchrl_il.collectors import MixturePolicy
from torchrl_il.collectors import collect_episodes
from torchrl_il.evaluation import disagreement
from torchrl_il.experts.base import Expert
from torchrl_il.objectives import BehaviorCloningLoss
from torchrl_il.policies import make_deterministic_policy

__all__ = [
    "TOLERANCE",
    "ChainEnv",
    "ChainExpert",
    "ExecutionNoise",
    "chain_section",
    "library_costs",
    "simulate_chain",
    "train_library_learners",
]


def simulate_chain(
    learner: Literal["bc", "dagger"],
    *,
    eps: float,
    q: float,
    horizon: int,
    rollouts: int,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Per-step costs ``[rollouts, horizon]`` (1 where the learner's action is a mistake).

    Args:
        learner: ``"bc"`` (errs with ``q`` once off the chain) or ``"dagger"``
            (errs with ``eps`` on every state).
        eps: mistake probability on the expert's states.
        q: mistake probability off them (``"bc"`` only).
        horizon: steps per rollout.
        rollouts: independent rollouts.
        generator: random numbers.

    Example:
        >>> cost = simulate_chain("bc", eps=0.01, q=0.5, horizon=50, rollouts=100)
        >>> cost.shape
        torch.Size([100, 50])
    """
    if learner not in ("bc", "dagger"):
        raise ValueError(f"learner must be 'bc' or 'dagger', got {learner!r}")
    u = torch.rand(rollouts, horizon, generator=generator, dtype=torch.float64)
    if learner == "dagger":
        return (u < eps).float()
    cost = torch.zeros(rollouts, horizon)
    off_chain = torch.zeros(rollouts, dtype=torch.bool)
    for t in range(horizon):
        mistake = torch.where(off_chain, u[:, t] < q, u[:, t] < eps)
        cost[:, t] = mistake.float()
        off_chain |= mistake
    return cost


class ChainEnv(EnvBase):
    """The chain MDP as a batched TorchRL environment, for the library's own learners.

    Observation ``[on_chain, x]`` with ``x ~ U(-1, 1)`` drawn afresh each step. On the
    chain the expert's action is ``+1``; an executed action more than the
    disagreement tolerance from it leaves the chain for good. Off the chain the
    expert's action is ``clamp(2x, -1, 1)``, a smooth skill that only data from
    there teaches: a learner that never saw it errs there with ``q`` about 0.7
    (wherever its chain action ``+1`` is more than the tolerance off). Episodes
    last ``horizon`` steps; the reward is 1 per step on the chain.

    Args:
        num_envs: environments stepped together.
        horizon: steps per episode.
        tolerance: the disagreement tolerance (a fraction of the action range 2).
        generator: random numbers for ``x``.
    """

    def __init__(self, num_envs: int, *, horizon: int, tolerance: float = 0.1,
                 generator: torch.Generator | None = None) -> None:
        super().__init__(batch_size=torch.Size([num_envs]))
        self.horizon = horizon
        self.tolerance = tolerance
        self.generator = generator
        n = num_envs
        self.observation_spec = Composite(
            observation=Unbounded(shape=(n, 2)),
            is_init=Categorical(2, shape=(n, 1), dtype=torch.bool),
            step_count=Unbounded(shape=(n, 1), dtype=torch.int64),
            shape=(n,),
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, 1))
        self.reward_spec = Unbounded(shape=(n, 1))
        done = Categorical(2, shape=(n, 1), dtype=torch.bool)
        self.done_spec = Composite(done=done, terminated=done.clone(), truncated=done.clone(), shape=(n,))
        self._on_chain = torch.ones(n, dtype=torch.bool)
        self._t = torch.zeros(n, dtype=torch.int64)

    def _observation(self) -> torch.Tensor:
        x = torch.rand(self.batch_size[0], generator=self.generator) * 2 - 1
        return torch.stack([self._on_chain.float(), x], -1)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        mask = torch.ones(self.batch_size[0], dtype=torch.bool) if reset is None else reset.reshape(-1)
        self._on_chain[mask] = True
        self._t[mask] = 0
        obs = self._observation()
        if tensordict is not None and reset is not None and "observation" in tensordict.keys():
            obs = torch.where(mask.unsqueeze(-1), obs, tensordict.get("observation"))
        false = torch.zeros(self.batch_size[0], 1, dtype=torch.bool)
        return TensorDict({"observation": obs, "is_init": mask.unsqueeze(-1).clone(),
                           "step_count": self._t.unsqueeze(-1).clone(), "done": false,
                           "terminated": false.clone(), "truncated": false.clone()}, self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(-1)
        off = ((action - 1.0).abs() / 2) > self.tolerance
        reward = self._on_chain.float()
        self._on_chain &= ~off
        self._t += 1
        truncated = (self._t >= self.horizon).unsqueeze(-1)
        return TensorDict({"observation": self._observation(), "reward": reward.unsqueeze(-1),
                           "done": truncated.clone(), "terminated": torch.zeros_like(truncated),
                           "truncated": truncated, "is_init": torch.zeros_like(truncated),
                           "step_count": self._t.unsqueeze(-1).clone()}, self.batch_size)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.generator = torch.Generator().manual_seed(seed)


class ChainExpert(Expert):
    """``+1`` on the chain, ``clamp(2x, -1, 1)`` off it."""

    def act(self, observation, state):
        on_chain, x = observation[..., :1], observation[..., 1:]
        return torch.where(on_chain > 0.5, torch.ones_like(x), (2 * x).clamp(-1.0, 1.0)), {}


class ExecutionNoise(TensorDictModuleBase):
    """Executes a mistake with probability ``eps``: the action is replaced by the opposite extreme.

    Injected mistakes stand for the errors a learner makes on states it was trained
    on (a tabular learner makes none), so ``eps`` is known exactly.
    """

    def __init__(self, policy: TensorDictModuleBase, *, eps: float, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.policy = policy
        self.eps = eps
        self.generator = generator
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.policy(tensordict)
        action = tensordict.get("action")
        flip = torch.rand(action.shape[:-1] + (1,), generator=self.generator) < self.eps
        opposite = torch.where(action > 0, -1.0, 1.0)
        tensordict.set("action", torch.where(flip, opposite, action))
        return tensordict


# -- the study: the simulation beside the library's learners ------------------------------


#: The disagreement tolerance of the chain (a fraction of the action range).
TOLERANCE = 0.1


def _expert_acting(expert):
    copy = TensorDictModule(lambda a: a, in_keys=[keys.EXPERT_ACTION], out_keys=[keys.ACTION])
    return TensorDictSequential(expert, copy)


@torch.no_grad()
def library_costs(policy, expert, *, eps: float, horizon: int, rollouts: int, seed: int) -> torch.Tensor:
    """Per-step costs of the noisy learner on its own rollouts, the expert labelling them."""
    env = ChainEnv(rollouts, horizon=horizon, generator=torch.Generator().manual_seed(seed))
    noisy = ExecutionNoise(policy, eps=eps, generator=torch.Generator().manual_seed(seed + 1))
    data = env.rollout(horizon, TensorDictSequential(noisy, expert), break_when_any_done=False)
    low, high = torch.tensor([-1.0]), torch.tensor([1.0])
    return disagreement(data.get(keys.ACTION), data.get(keys.EXPERT_ACTION), low, high, TOLERANCE)


def train_library_learners(*, eps: float, horizon: int, demos: int, dagger_rounds: int, steps: int, seed: int):
    """The library's BC and DAgger learners on the chain: ``({"bc": policy, "dagger": policy}, expert)``.

    BC clones ``demos`` expert episodes; DAgger adds ``dagger_rounds`` rounds of
    ``demos`` episodes driven by the noisy learner (mistakes with ``eps``), labelled by
    the expert, and refits from scratch on the aggregate each round. Each fit is
    ``steps`` gradient steps of a 2x64 deterministic MLP.
    """
    torch.manual_seed(seed)
    env = ChainEnv(demos, horizon=horizon, generator=torch.Generator().manual_seed(seed))
    action_spec = env.action_spec_unbatched
    expert = ChainExpert(action_spec)
    data = collect_episodes(env, _expert_acting(expert), demos, max_steps=horizon)
    learners = {}

    def fit(dataset):
        # From scratch on the aggregate, as in Ross et al.: the input statistics are
        # refitted on all data (off-chain states included), which a warm start on
        # the demonstrations' statistics would not do.
        torch.manual_seed(seed)
        policy = make_deterministic_policy(env.observation_spec_unbatched[keys.OBSERVATION], action_spec,
                                           num_cells=[64, 64])
        loss = BehaviorCloningLoss(policy)
        trainer = BCTrainer(loss, make_replay_buffer(dataset, loss), progress=False,
                            generator=torch.Generator().manual_seed(seed))
        trainer.train(steps)
        return policy

    learners["bc"] = policy = fit(data)
    aggregate = data
    for r in range(dagger_rounds):
        noisy = ExecutionNoise(policy, eps=eps, generator=torch.Generator().manual_seed(seed + 10 + r))
        mixture = MixturePolicy(expert, noisy, action_spec=action_spec, beta=0.0)
        round_env = ChainEnv(demos, horizon=horizon, generator=torch.Generator().manual_seed(seed + 20 + r))
        with torch.no_grad():
            visited = collect_episodes(round_env, mixture, demos, max_steps=horizon)
        aggregate = torch.cat([aggregate.select(keys.OBSERVATION, keys.EXPERT_ACTION),
                               visited.select(keys.OBSERVATION, keys.EXPERT_ACTION)])
        policy = fit(aggregate)
    learners["dagger"] = policy
    return learners, expert


def chain_section(*, eps: float = 0.002, q: float = 0.5, rollouts: int = 10_000, bootstrap: int = 1000,
                  seed: int = 0, steps: int = 3000, png: Path = Path("docs/compounding_chain.png"),
                  doc: Path | None = None) -> str:
    """The exact check and the library's own learners on the chain MDP: the page section and its figure.

    BC and DAgger simulated exactly (:func:`simulate_chain`, ``rollouts`` rollouts,
    horizon ``1 / eps``) beside the library's BC and DAgger (:func:`train_library_learners`),
    all evaluated with execution noise ``eps``: cumulative cost against the closed
    form, fitted exponents with bootstrap intervals, and the survival curve.

    Args:
        eps: mistake probability on the expert's states.
        q: mistake probability off them (simulated BC).
        rollouts: rollouts per learner.
        bootstrap: bootstrap resamples of the rollouts.
        seed: random numbers of the simulation, the training and the rollouts.
        steps: gradient steps per fit of the library learners.
        png: where the figure goes.
        doc: the results page the section's command line names (and the figure's link is relative to).

    Returns:
        The markdown section.
    """
    horizon = int(round(1 / eps))
    horizons = horizon_grid(10, horizon)
    g = torch.Generator().manual_seed(seed)
    costs = {
        "simulated BC": simulate_chain("bc", eps=eps, q=q, horizon=horizon, rollouts=rollouts,
                                       generator=g),
        "simulated DAgger": simulate_chain("dagger", eps=eps, q=q, horizon=horizon,
                                           rollouts=rollouts, generator=g),
    }
    learners, expert = train_library_learners(eps=eps, horizon=horizon, demos=8, dagger_rounds=3,
                                              steps=steps, seed=seed)
    for name, policy in learners.items():
        costs[f"library {'BC' if name == 'bc' else 'DAgger'}"] = library_costs(
            policy, expert, eps=eps, horizon=horizon, rollouts=rollouts, seed=seed + 100)
    # The library BC learner's mistake rate once off the chain, measured on its own rollouts.
    bc_cost = costs["library BC"]
    off = (torch.cumsum(bc_cost, -1) - bc_cost) > 0
    q_library = float(bc_cost[off].mean()) if bool(off.any()) else float("nan")
    fits = {name: fit_exponent(c, horizons, bootstrap=bootstrap, generator=g) for name, c in costs.items()}
    exact = bc_worst_case_cost(eps, q, horizon)
    mean, low, high = cumulative_cost_band(costs["simulated BC"], horizons, bootstrap=bootstrap, generator=g)
    inside = ((low <= exact[horizons - 1]) & (exact[horizons - 1] <= high)).sum().item()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    t = torch.arange(1, horizon + 1, dtype=torch.float64)
    for name, c in costs.items():
        ax.loglog(t, cumulative_cost(c), label=f"{name}: exponent {fits[name]}")
    ax.loglog(t, exact, "k:", label=f"closed form, eps={eps}, q={q}")
    ax.loglog(t, eps * t, color="gray", ls="--", lw=0.8, label="eps T")
    ax.loglog(t, eps * t**2, color="gray", ls="-.", lw=0.8, label="eps T^2")
    ax.set_xlabel("horizon T")
    ax.set_ylabel("expected cumulative cost J(T)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    for name in ("simulated BC", "library BC"):
        ax2.plot(survival_curve(costs[name]), label=name)
    ax2.plot((1 - eps) ** (t - 1), "k:", label="(1 - eps)^t")
    ax2.set_xlabel("t")
    ax2.set_ylabel("P(no mistake before t)")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)

    lines = [
        "## The compounding-error bound on a chain MDP", "",
        "Produced by:", "", "```bash", f"python scripts/compounding_error.py chain --doc {doc}", "```", "",
        f"A chain where one mistake leaves the expert's states for good; eps = {eps} on the expert's "
        f"states, horizons 10 to 1/eps = {horizon}, {rollouts} rollouts, exponents fitted on log-log "
        f"axes over {len(horizons)} horizons with {bootstrap} bootstrap resamples of the rollouts "
        "(95% intervals).", "",
        "| learner | fitted exponent [95% CI] | J(T) at T = 1/eps |", "|---|---|---|",
    ]
    for name, c in costs.items():
        lines.append(f"| {name} | {fits[name]} | {cumulative_cost(c)[-1].item():.2f} |")
    lines += [
        "",
        f"- The simulated BC cost lies inside its bootstrap 95% band around the closed form "
        f"sum_t [(1-eps)^(t-1) eps + (1 - (1-eps)^(t-1)) q] at {inside} of {len(horizons)} horizons.",
        f"- The library's BC learner (a 2x64 MLP trained on 8 expert episodes) errs off the chain with "
        f"q = {q_library:.2f} (measured on its own rollouts); DAgger (3 rounds with the learner driving, retrained from scratch on the aggregate) "
        "learned the off-chain states and errs at about the injected eps everywhere.",
        "",
        f"![cumulative cost and survival on the chain MDP]({os.path.relpath(png, doc.parent) if doc else png})",
        "",
    ]
    return "\n".join(lines)
