"""build_learner: one builder of the policy and loss a run's config names."""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize

from torchrl_il import keys
from torchrl_il.config import register_configs
from torchrl_il.envs import make_env
from torchrl_il.objectives import BackboneLoss, CVAELoss, EnsembleBCLoss, build_learner
from torchrl_il.policies import EnsemblePolicy
from torchrl_il.policies.backbones import BackbonePolicy


def _compose(*overrides: str):
    register_configs()
    with initialize(version_base=None, config_path="../../conf"):
        return compose(config_name="config", overrides=list(overrides))


def _specs(task: str):
    env = make_env(task)
    return env.observation_spec[keys.OBSERVATION], env.action_spec


def test_ensemble_members_sit_behind_the_configured_backbone():
    cfg = _compose("env=reacher_easy", "algo=hg_dagger_ensemble", "algo.ensemble_size=3", "backbone.angles=sincos",
                   "policy.num_cells=[16]")
    observation_spec, action_spec = _specs("reacher_easy")
    policy, loss = build_learner(cfg, observation_spec, action_spec, ensemble_size=cfg.algo.ensemble_size)
    assert isinstance(policy, EnsemblePolicy) and len(policy.members) == 3
    # The reacher's two raw angles become (cos, sin) pairs: 6 observation dims, 8 features.
    assert all(isinstance(m, BackbonePolicy) and m.backbone.feature_dim == 8 for m in policy.members)
    assert isinstance(loss, EnsembleBCLoss) and all(isinstance(m, BackboneLoss) for m in loss.member_losses)
    angles = torch.tensor([[torch.pi / 2, 0.0, 0, 0, 0, 0]])
    features = policy.members[0].backbone.inputs.combine(angles, None)
    torch.testing.assert_close(features[0, :4], torch.tensor([0.0, 1.0, 1.0, 0.0]), atol=1e-6, rtol=0)


def test_the_loss_node_reaches_the_loss():
    cfg = _compose("env=point_mass_obstacle", "policy=cvae", "loss.kl_weight=0.5", "loss.label_margin=0.01",
                   "policy.num_cells=[16]")
    policy, loss = build_learner(cfg, *_specs("point_mass_obstacle"))
    assert isinstance(loss, CVAELoss) and loss.kl_weight == 0.5 and loss.label_margin == 0.01


def test_an_option_of_another_heads_loss_is_refused():
    with pytest.raises(Exception, match="kl_weight"):
        _compose("policy=gaussian", "loss.kl_weight=0.5")


def test_an_ensemble_behind_a_backbone_trains():
    from tensordict import TensorDict

    from torchrl_il.trainers import BCTrainer, make_replay_buffer

    cfg = _compose("env=reacher_easy", "algo=hg_dagger_ensemble", "algo.ensemble_size=2", "backbone.angles=sincos",
                   "policy.num_cells=[16]")
    observation_spec, action_spec = _specs("reacher_easy")
    policy, loss = build_learner(cfg, observation_spec, action_spec)
    assert len(policy.members) == 2  # the size read from the config
    n = 64
    data = TensorDict({keys.OBSERVATION: torch.randn(n, 6), keys.EXPERT_ACTION: torch.rand(n, 2) * 2 - 1,
                       keys.EPISODE: torch.zeros(n, dtype=torch.long), keys.STEP_COUNT: torch.arange(n)[:, None],
                       keys.IS_INIT: (torch.arange(n) == 0)[:, None]}, [n])
    trainer = BCTrainer(loss, make_replay_buffer(data, loss, batch_size=16), progress=False)
    out = trainer.train(5)
    assert torch.isfinite(torch.tensor(out["train/loss_bc"]))
    # Each member's input statistics were fitted on the (cos, sin) features, not left at identity.
    for member in policy.members:
        normalizer = next(m for m in member.head.modules() if type(m).__name__ == "InputNormalizer")
        assert normalizer.loc.shape[-1] == 8 and not torch.allclose(normalizer.loc, torch.zeros(8))
