import pytest
import torch

from torchrl_il import keys
from torchrl_il.algorithms import BCTrainer
from torchrl_il.data import collect_demonstrations, split_by_episode
from torchrl_il.envs import make_env
from torchrl_il.evaluation import evaluate
from torchrl_il.experts import make_expert
from torchrl_il.objectives import BehaviorCloningLoss
from torchrl_il.policies import UniformRandomPolicy, make_policy

TASK = "cartpole_balance"


@pytest.fixture(scope="module")
def setup():
    env = make_env(TASK)
    expert = make_expert(TASK, action_spec=env.action_spec)
    demos = collect_demonstrations(TASK, expert, 6, seed=500, num_envs=6)
    return env, expert, demos


def _trainer(env, data, val=None, policy_options=None, **kwargs):
    torch.manual_seed(0)
    policy = make_policy("gaussian", env.observation_spec[keys.OBSERVATION], env.action_spec,
                         **(policy_options or {}))
    return policy, BCTrainer(BehaviorCloningLoss(policy), data, val_data=val, progress=False, **kwargs)


def test_bc_learns_far_above_random(setup):
    env, expert, demos = setup
    train, _ = split_by_episode(demos, 1)
    # The BC-against-demonstrations preset's head (GELU, scale bounded below by 0.3) on
    # five training demonstrations, where it reaches the expert's return
    # (docs/results.md#bc-demos); from three, with the defaults, the outcome varied
    # between machines.
    policy, trainer = _trainer(env, train, policy_options={"scale_lb": 0.3, "activation": "gelu"})
    trainer.train(1500)
    learner = evaluate(policy, TASK, episodes=4, seed=0, expert=expert)
    rand = evaluate(UniformRandomPolicy(env.action_spec, seed=0), TASK, episodes=4, seed=0)
    expert_ret = evaluate(make_expert(TASK, action_spec=env.action_spec, action_key=keys.ACTION),
                          TASK, episodes=4, seed=0)
    normalized = (learner.return_mean - rand.return_mean) / (expert_ret.return_mean - rand.return_mean)
    assert normalized > 0.8, (learner.return_mean, rand.return_mean, expert_ret.return_mean)
    assert learner.disagreement_rate < 0.5


def test_validation_loss_falls_and_checkpoint_roundtrips(setup, tmp_path):
    env, _, demos = setup
    train, val = split_by_episode(demos, 1)
    policy, trainer = _trainer(env, train, val=val, checkpoint_path=tmp_path / "ckpt.pt")
    before = trainer.validation_loss()
    metrics = trainer.train(300)
    assert metrics["train/val_loss"] < before - 0.5
    state = torch.load(tmp_path / "ckpt.pt", weights_only=True)
    assert state["step"] == 300
    policy2, trainer2 = _trainer(env, train, val=val)
    trainer2.load_state_dict(state)
    assert trainer2.step == 300
    for a, b in zip(policy.parameters(), policy2.parameters()):
        torch.testing.assert_close(a, b)
    assert trainer2.validation_loss() == pytest.approx(metrics["train/val_loss"], rel=1e-5)


def test_bad_arguments(setup):
    env, _, demos = setup
    with pytest.raises(ValueError, match="batch_size must be at least 1"):
        _trainer(env, demos.data, batch_size=0)
    _, trainer = _trainer(env, demos.data)
    with pytest.raises(ValueError, match="steps must be non-negative"):
        trainer.train(-1)
