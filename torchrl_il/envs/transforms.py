"""Transforms that add entries for the study of causal confusion.

A learner that sees the action executed at the previous step (strongly correlated
with the expert's next action) may learn to copy it. :class:`PreviousAction` makes
that nuisance available as its own entry, ``"prev_action"``, next to the clean
``"observation"`` that the expert reads; what the learner sees is assembled from
both elsewhere.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from torchrl_il import keys

__all__ = ["PreviousAction"]


class PreviousAction(Transform):
    """Writes the action executed at the previous step, zeros at each episode start.

    After a step, ``("next", "prev_action")`` is the ``"action"`` that was just
    executed (detached, cast to float32); after a reset, ``"prev_action"`` is zero
    for the environments that reset and left as it was for the others. An
    environment counts as reset where the reset mask (``"_reset"``) says so or,
    when a reset tracker ran before this transform, where ``"is_init"`` is set; with
    no mask, all of a batch resets. The previous action therefore never crosses an
    episode boundary, also under the partial resets of ``rollout`` and collectors.

    The entry is declared in the observation spec as an unbounded float32 tensor of
    the action's shape (batch dimensions included).

    Args:
        action_key: the action entry to record.
        out_key: the entry written.
        init_key: the reset tracker read as a reset mask, if present.

    Example:
        >>> from torchrl.envs import DMControlEnv, TransformedEnv
        >>> env = TransformedEnv(DMControlEnv("cartpole", "swingup"), PreviousAction())
        >>> rollout = env.rollout(3)
        >>> rollout["prev_action"].shape
        torch.Size([3, 1])
        >>> bool((rollout["prev_action"][1:] == rollout["action"][:-1].float()).all())
        True
    """

    invertible = False

    def __init__(
        self,
        action_key: NestedKey = keys.ACTION,
        out_key: NestedKey = keys.PREV_ACTION,
        init_key: NestedKey = keys.IS_INIT,
    ) -> None:
        super().__init__(in_keys=[action_key], out_keys=[out_key])
        self.action_key = action_key
        self.out_key = out_key
        self.init_key = init_key

    @property
    def reset_key(self) -> NestedKey:
        """The parent's reset mask entry (``"_reset"`` for a single-group env)."""
        reset_key = self.__dict__.get("_reset_key")
        if reset_key is None:
            if self.parent is None:
                raise RuntimeError("PreviousAction needs a parent env to find its reset key")
            reset_keys = self.parent._filtered_reset_keys
            if len(reset_keys) != 1:
                raise RuntimeError(
                    f"PreviousAction supports envs with one reset key, got {reset_keys}"
                )
            reset_key = self.__dict__["_reset_key"] = reset_keys[0]
        return reset_key

    def set_container(self, container) -> None:
        self.__dict__.pop("_reset_key", None)
        return super().set_container(container)

    def _action_shape(self) -> torch.Size:
        return self.parent.full_action_spec[self.action_key].shape

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_key] = Unbounded(
            shape=self._action_shape(), dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec

    def _step(
        self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
    ) -> TensorDictBase:
        # A copy: the entry must not change if the policy later writes into the
        # action tensor in place.
        action = tensordict.get(self.action_key).detach()
        next_tensordict.set(self.out_key, action.to(torch.float32, copy=True))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        batch_shape = tensordict_reset.batch_size
        device = tensordict_reset.device
        reset = tensordict.get(self.reset_key, None)
        if reset is None:
            # A full reset.
            reset = torch.ones(batch_shape, dtype=torch.bool, device=device)
        else:
            # "_reset" has the done shape ([*batch, 1]) or the batch shape.
            reset = reset.reshape(*batch_shape, -1).any(-1)
            is_init = tensordict_reset.get(self.init_key, None)
            if is_init is not None:
                reset = reset | is_init.reshape(*batch_shape, -1).any(-1)
        zeros = torch.zeros(self._action_shape(), dtype=torch.float32, device=device)
        previous = tensordict.get(self.out_key, None)
        if previous is None or bool(reset.all()):
            # TransformedEnv hands transforms only the reset mask (and state entries),
            # and EnvBase.reset keeps the input's entries where the mask is False; so
            # zeros everywhere are right whenever the previous values are not given.
            value = zeros
        else:
            mask = reset.reshape(*batch_shape, *([1] * (zeros.ndim - len(batch_shape))))
            value = torch.where(mask, zeros, previous.to(torch.float32))
        tensordict_reset.set(self.out_key, value)
        return tensordict_reset

    def _reset_on_native_autoreset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._reset(tensordict, tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "PreviousAction runs inside an env (TransformedEnv): it needs the action of "
            "the previous step and the reset masks."
        )
