"""What the learner sees, built the same way from an environment step and from a dataset.

The expert always reads the full ``"observation"``. The learner may see less (the
velocities hidden, to make the state partly observed) and more (the previous
executed action, ``"prev_action"``, a nuisance that correlates with the expert's
next action and invites copycat behaviour). :class:`LearnerInputs` builds that
input vector from a TensorDict; :func:`shift_in_episode` builds the past of any
entry from a flat dataset ordered by episode and time, which is how history windows
and previous actions are made for training.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase

from torchrl_il import keys
from torchrl_il.envs.transforms import PreviousAction

__all__ = ["LearnerInputs", "add_previous_action", "episode_positions", "shift_in_episode"]


def episode_positions(data: TensorDictBase) -> torch.Tensor:
    """The step of each transition within its stretch of consecutive steps, ``[N]``, for data ordered by episode.

    Transitions of one episode must be contiguous and in time order (what the
    collectors and the aggregated datasets store). Where the data holds a
    ``"step_count"``, it is checked: a step that does not come after the one before it
    in the same episode is refused rather than silently mixed, and a gap in the steps
    (the expert's takeovers of expert-gated DAgger, labelled from mid-episode on) starts
    a new stretch, whose history begins there.
    """
    episode = data.get(keys.EPISODE).reshape(-1)
    n = episode.shape[0]
    index = torch.arange(n)
    start = torch.ones(n, dtype=torch.bool)
    start[1:] = episode[1:] != episode[:-1]
    step = data.get(keys.STEP_COUNT, None)
    if step is not None:
        step = step.reshape(-1).long()
        if bool((~start[1:] & (step[1:] <= step[:-1])).any()):
            raise ValueError("transitions must be ordered by episode and by time within each episode "
                             "(a step_count does not follow the one before it in its episode)")
        start[1:] |= step[1:] != step[:-1] + 1
    first = torch.where(start, index, torch.zeros_like(index)).cummax(0).values
    return index - first


def shift_in_episode(x: torch.Tensor, position: torch.Tensor, lag: int) -> torch.Tensor:
    """``x`` from ``lag`` steps earlier in the same episode; zeros before the episode starts."""
    if lag == 0:
        return x
    shifted = torch.zeros_like(x)
    shifted[lag:] = x[:-lag]
    valid = (position >= lag).reshape(-1, *([1] * (x.ndim - 1)))
    return torch.where(valid, shifted, torch.zeros((), dtype=x.dtype))


def add_previous_action(data: TensorDictBase, position: torch.Tensor | None = None) -> TensorDictBase:
    """Sets ``"prev_action"``: the action executed one step earlier, zero at episode starts.

    The same entry as :class:`~torchrl_il.envs.PreviousAction` writes during a rollout.
    """
    if keys.PREV_ACTION in data.keys():
        return data
    position = episode_positions(data) if position is None else position
    data.set(keys.PREV_ACTION, shift_in_episode(data.get(keys.ACTION).float(), position, 1))
    return data


class LearnerInputs:
    """The learner's input vector: chosen observation dims, then the previous action.

    Args:
        obs_dim: size of the full observation.
        act_dim: size of the action.

    Keyword Args:
        observation_dims: the observation dims the learner sees (``None``: all).
        previous_action: append ``"prev_action"``.
        sincos_dims: observation dims (angles) the learner sees as ``(cos, sin)``, in
            place, so that an angle past +-pi looks like the same angle inside.

    Example:
        >>> inputs = LearnerInputs(3, 1, sincos_dims=[0])
        >>> inputs.combine(torch.tensor([[0.0, 5.0, 6.0]])).tolist(), inputs.dim
        ([[1.0, 0.0, 5.0, 6.0]], 4)
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        observation_dims: Sequence[int] | None = None,
        previous_action: bool = False,
        sincos_dims: Sequence[int] = (),
    ) -> None:
        dims = list(range(obs_dim)) if observation_dims is None else [int(d) for d in observation_dims]
        if not dims:
            raise ValueError("the learner must see at least one observation dim")
        if any(not 0 <= d < obs_dim for d in dims):
            raise ValueError(f"observation dims {dims} out of range for an observation of size {obs_dim}")
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.observation_dims = dims
        self.previous_action = previous_action
        self._select = None if dims == list(range(obs_dim)) else torch.tensor(dims)
        angles = {int(a) for a in sincos_dims}
        self.sincos_dims = [d for d in dims if d in angles]
        # Positions, within the selected dims, of the angles.
        positions = [dims.index(d) for d in self.sincos_dims]
        self._angles = torch.tensor(positions, dtype=torch.long) if positions else None
        self._others = torch.tensor([i for i in range(len(dims)) if i not in positions], dtype=torch.long)

    @property
    def is_identity(self) -> bool:
        """Whether the learner sees exactly the observation."""
        return self._select is None and not self.previous_action and self._angles is None

    @property
    def dim(self) -> int:
        return (len(self.observation_dims) + len(self.sincos_dims)
                + (self.act_dim if self.previous_action else 0))

    @property
    def in_keys(self) -> list[str]:
        return [keys.OBSERVATION] + ([keys.PREV_ACTION] if self.previous_action else [])

    def action_mask(self) -> torch.Tensor:
        """``[dim]``: True on the entries that hold the previous action."""
        mask = torch.zeros(self.dim, dtype=torch.bool)
        if self.previous_action:
            mask[self.dim - self.act_dim:] = True
        return mask

    def combine(self, observation: torch.Tensor, prev_action: torch.Tensor | None = None) -> torch.Tensor:
        """The input vector from the full observation (and the previous action)."""
        x = observation if self._select is None else observation.index_select(-1, self._select)
        if self._angles is not None:
            angles = x.index_select(-1, self._angles)
            x = torch.cat([angles.cos(), angles.sin(), x.index_select(-1, self._others)], -1)
        if self.previous_action:
            x = torch.cat([x, prev_action.to(x.dtype)], -1)
        return x

    def __call__(self, tensordict: TensorDictBase) -> torch.Tensor:
        prev = tensordict.get(keys.PREV_ACTION) if self.previous_action else None
        return self.combine(tensordict.get(keys.OBSERVATION), prev)

    def env_transforms(self) -> list:
        """The environment transforms these inputs read (the previous-action recorder)."""
        if not self.previous_action:
            return []
        return [PreviousAction()]

    def describe(self) -> dict:
        return {"observation_dims": self.observation_dims, "previous_action": self.previous_action,
                "sincos_dims": self.sincos_dims}
