"""The whole SAC update (actor, both critics, temperature, target networks) as one compiled graph.

TorchRL's ``SACLoss`` builds TensorDicts, distribution objects and vmapped functional
calls on every update; on a CPU with the usual 2x256 networks that bookkeeping costs
more than the arithmetic. :class:`CompiledSACStep` computes what ``SACLoss`` (version 2,
TD(0) target, ``l2`` critic loss, learned temperature) followed by
``torch.optim.Adam.step`` and ``SoftUpdate.step`` computes, as tensor operations on the
loss's own parameters: the losses and their gradients (``torch.func.grad`` over the
actor, the stacked critics and ``log_alpha``), Adam's update written into the
optimizer's own ``exp_avg``, ``exp_avg_sq`` and ``step`` tensors (so that a checkpoint is
the same ``torch.optim.Adam`` state either way) and the Polyak update of the target
critics, all in one ``torch.compile`` graph, in float32.

The step checks itself: where a loss or a gradient is not finite, nothing is written
(parameters, optimizer state and targets stay as they were) and the returned
``"finite"`` flag is false, as the eager loop refuses such an update before stepping.
It is tested against the eager ``SACLoss`` update (``tests/trainers/test_sac_step.py``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torch.nn.utils.stateless import _reparametrize_module
from torchrl.modules import ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_il import keys
from torchrl_il.policies.gaussian import tanh_normal_parts
from torchrl_il.trainers.fast_paths import adam_state_tensors, persistent_compile_cache

__all__ = ["CompiledSACStep", "sac_step_unsupported"]

#: what one update returns, besides the ``"finite"`` flag
OUTPUTS = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


def sac_step_unsupported(loss: SACLoss, optimizer: torch.optim.Optimizer, target_updater: SoftUpdate) -> str | None:
    """Why :class:`CompiledSACStep` cannot stand in for this loss's update, or ``None`` if it can."""
    if type(loss) is not SACLoss or loss._version != 2:
        return "the loss is not SACLoss version 2"
    if tanh_normal_parts(loss.actor_network) is None:
        return "the actor is not a plain params -> TanhNormal actor"
    if not isinstance(loss.qvalue_network, ValueOperator):
        return "the critic is not a ValueOperator"
    if loss.loss_function != "l2" or loss.min_log_alpha is not None or loss.max_log_alpha is not None:
        return "the critic loss is not l2, or the temperature is bounded"
    if loss.delay_actor or not loss.delay_qvalue or loss.skip_done_states:
        return "the loss uses a target actor, no target critics, or skips done states"
    if type(loss.value_estimator).__name__ != "TD0Estimator":
        return "the value estimator is not TD(0)"
    if not isinstance(optimizer, torch.optim.Adam) or any(
        g["weight_decay"] or g["amsgrad"] or g["maximize"] or isinstance(g["lr"], torch.Tensor)
        for g in optimizer.param_groups
    ):
        return "the optimizer is not plain torch.optim.Adam"
    if type(target_updater) is not SoftUpdate:
        return "the target update is not SoftUpdate"
    return None


def _adam_masked_(params, grads, exp_avgs, exp_avg_sqs, steps, hyper, ok) -> None:
    """``torch.optim.Adam``'s update in place, written only where ``ok`` (a bool tensor) holds."""
    for param, grad, exp_avg, exp_avg_sq, step, (lr, (beta1, beta2), eps) in zip(
        params, grads, exp_avgs, exp_avg_sqs, steps, hyper
    ):
        new_step = step + 1
        new_avg = exp_avg.lerp(grad, 1 - beta1)
        new_avg_sq = exp_avg_sq * beta2 + (1 - beta2) * grad * grad
        denom = new_avg_sq.sqrt() / (1 - beta2**new_step).sqrt() + eps
        new_param = param - lr / (1 - beta1**new_step) * new_avg / denom
        param.copy_(torch.where(ok, new_param, param))
        exp_avg.copy_(torch.where(ok, new_avg, exp_avg))
        exp_avg_sq.copy_(torch.where(ok, new_avg_sq, exp_avg_sq))
        step.copy_(torch.where(ok, new_step, step))


class CompiledSACStep:
    """One update of ``loss`` under ``optimizer`` and ``target_updater``, compiled whole.

    Args:
        loss: TorchRL's ``SACLoss`` (see :func:`sac_step_unsupported` for the forms it covers).
        optimizer: the ``torch.optim.Adam`` over the actor's, the critics' and the
            temperature's parameters (any grouping).
        target_updater: the ``SoftUpdate`` of the target critics.

    Keyword Args:
        compile: compile the step; ``False`` runs the same function eagerly (what the
            benchmark's bare PyTorch update and the tests compare with).

    Calling it with a sampled batch (``"observation"``, ``"action"``, ``("next", ...)``
    entries ``"observation"``, ``"reward"``, ``"terminated"``) performs the update and
    returns the losses, ``"alpha"``, ``"entropy"`` and ``"finite"``; it returns ``None``
    where the graph fails to compile (after a warning, once), and the caller then runs
    the eager update.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators
        >>> from torchrl_il.trainers.sac import make_sac_actor, make_sac_qvalue
        >>> spec = Bounded(-1, 1, shape=(1,))
        >>> loss = SACLoss(make_sac_actor(3, spec, (8,)), make_sac_qvalue(3, 1, (8,)), loss_function="l2",
        ...                action_spec=spec)
        >>> _ = loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
        >>> step = CompiledSACStep(loss, torch.optim.Adam(loss.parameters()), SoftUpdate(loss, tau=0.005),
        ...                        compile=False)
        >>> batch = TensorDict({"observation": torch.randn(4, 3), "action": torch.rand(4, 1) * 2 - 1,
        ...     "next": {"observation": torch.randn(4, 3), "reward": torch.randn(4, 1),
        ...              "terminated": torch.zeros(4, 1, dtype=torch.bool)}}, [4])
        >>> sorted(step(batch))
        ['alpha', 'entropy', 'finite', 'loss_actor', 'loss_alpha', 'loss_qvalue']
    """

    def __init__(
        self,
        loss: SACLoss,
        optimizer: torch.optim.Optimizer,
        target_updater: SoftUpdate,
        *,
        compile: bool = True,
    ) -> None:
        reason = sac_step_unsupported(loss, optimizer, target_updater)
        if reason is not None:
            raise ValueError(f"CompiledSACStep cannot compute this update: {reason}")
        self.loss = loss
        self.optimizer = optimizer
        self.actor_net, self.actor_key, low, high = tanh_normal_parts(loss.actor_network)
        self.action_mid = ((high + low) / 2).tolist()
        self.action_half = ((high - low) / 2).tolist()
        actor = loss.actor_network_params.flatten_keys(".")
        critic = loss.qvalue_network_params.flatten_keys(".")
        target = loss.target_qvalue_network_params.flatten_keys(".")
        self.actor_names = list(actor.keys())
        self.critic_names = list(critic.keys())
        self.actor_params = list(actor.values())
        self.critic_params = list(critic.values())
        self.target_params = [target[name] for name in self.critic_names]
        self.num_critics = loss.num_qvalue_nets
        self.params = [*self.actor_params, *self.critic_params, loss.log_alpha]
        group_of = {id(p): g for g in optimizer.param_groups for p in g["params"]}
        missing = [p for p in self.params if id(p) not in group_of]
        if missing:
            raise ValueError("CompiledSACStep: the optimizer does not hold every parameter of the loss")
        self.hyper = [(group_of[id(p)]["lr"], tuple(group_of[id(p)]["betas"]), group_of[id(p)]["eps"])
                      for p in self.params]
        self.gamma = float(loss.value_estimator.gamma)
        self.target_entropy = float(loss.target_entropy)
        self.tau = 1.0 - float(target_updater.eps)
        self._adam_cache: tuple[list[torch.Tensor], ...] | None = None
        self._function: Callable = self._step
        self._compiled_once = False
        if compile:
            persistent_compile_cache()
            options = {"guard_filter_fn": torch.compiler.skip_guard_on_all_nn_modules_unsafe}
            self._function = torch.compile(self._step, dynamic=False, fullgraph=True, options=options)
        self.compiled = compile

    # -- the update as tensor operations ---------------------------------------------------

    def _policy(self, actor_values, observation):
        """A reparameterized action and its log-density, as ``TanhNormal.rsample_and_log_prob``."""
        with _reparametrize_module(self.loss.actor_network, dict(zip(self.actor_names, actor_values))):
            loc, scale = self.actor_net(observation)
        pre_tanh = loc + scale * torch.randn_like(loc)
        lim = 1.0 - torch.finfo(pre_tanh.dtype).resolution
        squashed = torch.tanh(pre_tanh)
        # TorchRL's safe tanh: the value is clamped, the gradient is tanh's.
        squashed = squashed + (squashed.clamp(-lim, lim) - squashed).detach()
        half = torch.tensor(self.action_half)
        action = torch.tensor(self.action_mid) + half * squashed
        normal = -((pre_tanh - loc) ** 2) / (2 * scale**2) - scale.log() - math.log(math.sqrt(2 * math.pi))
        jacobian = 2.0 * (math.log(2.0) - pre_tanh - torch.nn.functional.softplus(-2.0 * pre_tanh)) + half.log()
        return action, (normal - jacobian).sum(-1)

    def _critics(self, critic_values, observation, action):
        """``[num_critics, batch, 1]``: each critic, its parameters one slice of the stacked ones."""
        values = []
        for i in range(self.num_critics):
            with _reparametrize_module(self.loss.qvalue_network,
                                       {n: v[i] for n, v in zip(self.critic_names, critic_values)}):
                values.append(self.loss.qvalue_network.module(observation, action))
        return torch.stack(values)

    def losses(self, actor_values, critic_values, log_alpha, target_values, batch):
        """The summed loss and the detached outputs of ``SACLoss`` on ``batch`` (a tuple of tensors)."""
        observation, action, next_observation, reward, terminated = batch
        alpha = log_alpha.detach().exp()
        # The critics' target, as SACLoss computes it: no gradient, the target critics.
        next_action, next_log_prob = self._policy([v.detach() for v in actor_values], next_observation)
        next_q = self._critics(target_values, next_observation, next_action)
        next_value = (next_q - alpha * next_log_prob.detach().unsqueeze(-1)).min(0)[0]
        target = (reward + self.gamma * (~terminated).to(reward.dtype) * next_value).squeeze(-1).detach()
        predicted = self._critics(critic_values, observation, action).squeeze(-1)
        loss_qvalue = ((predicted - target.expand_as(predicted)) ** 2).sum(0).mean()
        # The actor's loss through detached critics, then the temperature's.
        new_action, log_prob = self._policy(actor_values, observation)
        min_q = self._critics([v.detach() for v in critic_values], observation, new_action).min(0)[0].squeeze(-1)
        loss_actor = (alpha * log_prob - min_q).mean()
        loss_alpha = (-log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        out = {"loss_actor": loss_actor.detach(), "loss_qvalue": loss_qvalue.detach(),
               "loss_alpha": loss_alpha.detach(), "alpha": alpha, "entropy": -log_prob.detach().mean()}
        return loss_actor + loss_qvalue + loss_alpha, out

    def _step(self, params, exp_avgs, exp_avg_sqs, steps, target_values, batch):
        n_actor, n_critic = len(self.actor_names), len(self.critic_names)

        def summed(values):
            return self.losses(values[:n_actor], values[n_actor:n_actor + n_critic], values[-1],
                               target_values, batch)

        grads, out = torch.func.grad(summed, has_aux=True)(params)
        norms = torch.stack([torch.linalg.vector_norm(g) for g in grads])
        ok = torch.isfinite(out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]) & torch.isfinite(norms).all()
        _adam_masked_(params, grads, exp_avgs, exp_avg_sqs, steps, self.hyper, ok)
        for target, source in zip(target_values, params[n_actor:n_actor + n_critic]):
            target.copy_(torch.where(ok, target.lerp(source, self.tau), target))
        return {**out, "finite": ok}

    # -- calling it --------------------------------------------------------------------------

    def __call__(self, batch: TensorDictBase) -> dict[str, torch.Tensor] | None:
        """Performs one update on ``batch``; ``None`` where the graph could not compile."""
        self._adam_cache = adam_state_tensors(self.optimizer, self.params, self._adam_cache)
        params, exp_avgs, exp_avg_sqs, steps = self._adam_cache
        tensors = (batch.get(keys.OBSERVATION), batch.get(keys.ACTION), batch.get((keys.NEXT, keys.OBSERVATION)),
                   batch.get((keys.NEXT, keys.REWARD)), batch.get((keys.NEXT, keys.TERMINATED)).bool())
        targets = [t.detach() for t in self.target_params]
        try:
            with torch.no_grad():
                out = self._function(params, exp_avgs, exp_avg_sqs, steps, targets, tensors)
        except Exception as err:  # noqa: BLE001 - any compiler failure falls back
            if self._compiled_once or not self.compiled:
                raise
            warnings.warn(f"torch.compile failed on the SAC update ({type(err).__name__}: "
                          f"{str(err).splitlines()[0]}); updating eagerly", stacklevel=2)
            return None
        self._compiled_once = True
        return out
