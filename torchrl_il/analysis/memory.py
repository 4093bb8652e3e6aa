"""Why the cue task needs memory: a classifier that tells the goal from observations, cue or no cue.

On ``point_mass_cue`` (:mod:`torchrl_il.envs.point_mass_cue`) the goal is shown only
by the cue; :func:`post_cue_goal_accuracy` checks that after the cue the observations
of goal-agnostic episodes tell a linear classifier no more than a guess, so a Markov
policy cannot do better than half of the episodes: the premise of the memory study
(:func:`torchrl_il.analysis.nonmarkov.memory_section`).
"""

from __future__ import annotations

import torch

from torchrl_il import keys
from torchrl_il.envs.batched import BatchedDMControlEnv
from torchrl_il.envs.point_mass_cue import CUE, CUE_STEPS, EPISODE_STEPS, build_point_mass_cue

__all__ = ["post_cue_goal_accuracy"]


def _logistic_accuracy(
    features: torch.Tensor, labels: torch.Tensor, train: torch.Tensor, steps: int
) -> float:
    """Held-out accuracy of a logistic regression fitted on the ``train`` rows."""
    train_x, train_y = features[train], labels[train]
    mean, std = train_x.mean(0), train_x.std(0).clamp_min(1e-8)
    weight = torch.zeros(features.shape[-1], dtype=features.dtype, requires_grad=True)
    bias = torch.zeros((), dtype=features.dtype, requires_grad=True)
    optimizer = torch.optim.Adam([weight, bias], lr=0.05)
    for _ in range(steps):
        optimizer.zero_grad()
        logits = ((train_x - mean) / std) @ weight + bias
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, train_y)
        (loss + 1e-3 * weight.square().sum()).backward()
        optimizer.step()
    with torch.no_grad():
        predicted = ((features[~train] - mean) / std) @ weight + bias > 0
    return (predicted == labels[~train].bool()).float().mean().item()


def post_cue_goal_accuracy(
    num_episodes: int = 400,
    *,
    seed: int = 0,
    num_envs: int = 20,
    post_steps: int = 20,
    actions: str = "random",
    train_fraction: float = 0.5,
    fit_steps: int = 300,
) -> dict[str, float]:
    """How well a linear classifier tells the goal from observations, cue or no cue.

    Runs ``num_episodes`` episodes, consecutive episodes of ``num_envs`` environments
    side by side (task seeds ``seed .. seed + num_envs - 1``), under goal-agnostic
    actions, the same sequence in every episode: one uniform random
    sequence drawn from ``seed`` (``actions="random"``), or zeros (``"zero"``). From
    each episode it takes three feature vectors: the first observation (the cue is
    shown), the release observation (the first without the cue), and the release and
    the next ``post_steps - 1`` observations, concatenated. For each, a logistic
    regression (standardized features, ``fit_steps`` full-batch Adam steps) is fitted
    to the goal on the first ``train_fraction`` of the episodes and scored on the
    rest. With the cue the goal is read off; after it, the observations are those of
    the same physical trajectory for both goals, and the accuracy is that of a guess.

    Args:
        num_episodes: how many episodes, train and held-out together.
        seed: the first task seed, and the seed of the random actions.
        num_envs: how many environments run the episodes (a batch is cheap to step,
            not to build).
        post_steps: how many post-cue observations the last feature vector spans.
        actions: ``"random"`` or ``"zero"``.
        train_fraction: the fraction of the episodes the classifiers are fitted on.
        fit_steps: optimizer steps of each fit.

    Returns:
        Held-out accuracies: ``"cue"``, ``"release"`` and ``"post_cue"``, and
        ``"chance"``, that of always guessing the goal most frequent in training.

    Raises:
        ValueError: an unknown ``actions``, or too few episodes, environments or steps.

    Example:
        >>> accuracy = post_cue_goal_accuracy(40, post_steps=5, fit_steps=50)
        >>> accuracy["cue"]
        1.0
    """
    if actions not in ("random", "zero"):
        raise ValueError(f"actions must be 'random' or 'zero', got {actions!r}")
    if not 1 <= post_steps <= EPISODE_STEPS - CUE_STEPS:
        raise ValueError(f"post_steps must be in [1, {EPISODE_STEPS - CUE_STEPS}], got {post_steps}")
    n_train = int(num_episodes * train_fraction)
    if not 2 <= n_train <= num_episodes - 1:
        raise ValueError(
            f"need at least 2 training and 1 held-out episodes, got {num_episodes} x {train_fraction}"
        )
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    steps = CUE_STEPS + post_steps - 1
    if actions == "random":
        generator = torch.Generator().manual_seed(seed)
        sequence = torch.rand(steps, 2, generator=generator) * 2 - 1
    else:
        sequence = torch.zeros(steps, 2)
    num_envs = min(num_envs, num_episodes)
    env = BatchedDMControlEnv(build_point_mass_cue, num_envs, seed=seed)
    episodes = []
    for _ in range(-(-num_episodes // num_envs)):
        # Each reset starts a new episode in every environment, a new goal drawn.
        td = env.reset()
        observations = [td.get(keys.OBSERVATION)]
        for t in range(steps):
            td.set(keys.ACTION, sequence[t].expand(num_envs, 2).clone())
            td = env.step(td).get(keys.NEXT)
            observations.append(td.get(keys.OBSERVATION))
        episodes.append(torch.stack(observations, 1))
    env.close()
    # [episodes, steps + 1, 6]
    observations = torch.cat(episodes)[:num_episodes].to(torch.float64)
    labels = (observations[:, 0, CUE][:, 0] > 0).to(torch.float64)
    post = observations[:, CUE_STEPS:]
    features = {
        "cue": observations[:, 0],
        "release": post[:, 0],
        "post_cue": post.reshape(num_episodes, -1),
    }
    train = torch.arange(num_episodes) < n_train
    accuracy = {name: _logistic_accuracy(x, labels, train, fit_steps) for name, x in features.items()}
    guess = float(labels[train].mean() >= 0.5)
    accuracy["chance"] = (labels[~train] == guess).to(torch.float64).mean().item()
    return accuracy
