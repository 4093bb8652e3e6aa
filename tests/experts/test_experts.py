import pytest
import torch
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.envs import list_tasks, make_env
from torchrl_il.evaluation import evaluate
from torchrl_il.experts import has_scripted_expert, make_expert
from torchrl_il.testing import CountingExpert

# Mean return over 10 full episodes on seeds 0-9 that each scripted expert must reach.
THRESHOLDS = {
    "cartpole_balance": 980,
    "cartpole_swingup": 820,
    "pendulum_swingup": 780,
    "point_mass_easy": 850,
    "reacher_easy": 930,
    "reacher_hard": 900,
    # Pendulum-v1's returns are costs: about -140 from every start is near the best there is.
    "gym_pendulum": -200,
}


@pytest.mark.parametrize("task", sorted(THRESHOLDS))
def test_expert_reaches_threshold(task):
    spec = make_env(task).action_spec
    expert = make_expert(task, action_spec=spec, action_key=keys.ACTION)
    result = evaluate(expert, task, episodes=10, seed=0)
    assert result.episodes == 10
    assert result.return_mean >= THRESHOLDS[task], result.returns


@pytest.mark.parametrize("task", list_tasks())
def test_expert_labels_any_batch(task):
    env = make_env(task)
    kind = "scripted" if has_scripted_expert(task) else "learned"
    expert = make_expert(task, kind, action_spec=env.action_spec)
    obs_dim = env.observation_spec[keys.OBSERVATION].shape[-1]
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(4, 7, obs_dim, generator=gen) * 3
    td = expert(TensorDict({keys.OBSERVATION: obs}, [4, 7]))
    action = td.get(keys.EXPERT_ACTION)
    assert action.shape == (4, 7, *env.action_spec.shape[-1:])
    assert action.dtype == torch.float32
    assert torch.isfinite(action).all()
    assert (action >= env.action_spec.space.low).all() and (action <= env.action_spec.space.high).all()
    # Vectorized: the batch gives what each row gives alone.
    row = expert(TensorDict({keys.OBSERVATION: obs[2, 3]}, [])).get(keys.EXPERT_ACTION)
    torch.testing.assert_close(row, action[2, 3])


def test_unknown_expert_kind():
    with pytest.raises(ValueError, match="unknown expert kind 'oracle'; valid kinds: scripted"):
        make_expert("cartpole_balance", "oracle", action_spec=make_env("cartpole_balance").action_spec)


def test_stateful_expert_state_resets_per_env():
    """Two envs resetting at different times: each expert memory restarts at its own reset."""
    from torchrl.envs.utils import step_mdp

    env = make_env("cartpole_balance", num_envs=2, seed=0)
    expert = CountingExpert(env.action_spec, action_key=keys.ACTION)
    env = env.append_transform(expert.make_primer())
    td = env.reset()
    counts = []
    for t in range(8):
        td = expert(td)
        counts.append(torch.round(td.get(keys.ACTION)[:, 0] / expert.scale).tolist())
        td = step_mdp(env.step(td))
        if t == 2:  # only env 0 starts a new episode here
            td.set("_reset", torch.tensor([[True], [False]]))
            td = env.reset(td)
            assert td.get(keys.IS_INIT).squeeze(-1).tolist() == [True, False]
    assert [c[0] for c in counts] == [0, 1, 2, 0, 1, 2, 3, 4]
    assert [c[1] for c in counts] == [0, 1, 2, 3, 4, 5, 6, 7]


def test_gym_pendulum_expert_balances_from_every_start():
    """30 episodes on seeds 0-29: a random policy loses about -1200, a pendulum that never balances below -700."""
    spec = make_env("gym_pendulum").action_spec
    expert = make_expert("gym_pendulum", action_spec=spec, action_key=keys.ACTION)
    result = evaluate(expert, "gym_pendulum", episodes=30, seed=0)
    assert result.return_mean >= -170 and min(result.returns) >= -400, result.returns
