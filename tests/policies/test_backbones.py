"""Backbones: history windows, recurrent cells, and their training and acting paths agree."""

import math

import pytest
import torch
from dm_control import suite
from dm_control.rl import control
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.collectors import Collector
from torchrl.data import Bounded, Unbounded
from torchrl.modules import set_recurrent_mode

from torchrl_il import keys
from torchrl_il.trainers import BCTrainer, make_replay_buffer
from torchrl_il.collectors import MixturePolicy, add_primers, collect_rollouts
from torchrl_il.envs import BatchedDMControlEnv, make_env
from torchrl_il.experts import make_expert
from torchrl_il.objectives import make_loss
from torchrl_il.policies.backbones import (
    FEATURES,
    BackbonePolicy,
    LearnerInputs,
    RecurrentBackbone,
    WindowBackbone,
    build_policy,
)

GAUSSIAN = OmegaConf.create({"_target_": "torchrl_il.policies.make_gaussian_policy", "name": "gaussian"})
OBS, ACT = 3, 1


def two_episodes(lengths=(4, 6), obs_dim=OBS, seed=0) -> TensorDict:
    """Flat transitions of consecutive episodes, with is_init, step_count and episode ids."""
    g = torch.Generator().manual_seed(seed)
    n = sum(lengths)
    episode = torch.cat([torch.full((length,), i) for i, length in enumerate(lengths)])
    step = torch.cat([torch.arange(length) for length in lengths])
    return TensorDict({
        keys.OBSERVATION: torch.randn(n, obs_dim, generator=g) + 1.0,
        keys.ACTION: torch.rand(n, ACT, generator=g) * 2 - 1,
        keys.EXPERT_ACTION: torch.rand(n, ACT, generator=g) * 2 - 1,
        keys.EPISODE: episode,
        keys.STEP_COUNT: step.unsqueeze(-1),
        keys.IS_INIT: (step == 0).unsqueeze(-1),
    }, [n])


def test_history_windows_are_zero_padded_and_stay_in_their_episode():
    data = two_episodes()
    backbone = WindowBackbone(LearnerInputs(OBS, ACT), length=3)
    windows = backbone.prepare(data).get(FEATURES).reshape(-1, 3, OBS)
    obs = data.get(keys.OBSERVATION)
    # First step of each episode: two zero frames, then the current observation.
    for start in (0, 4):
        assert torch.equal(windows[start, :2], torch.zeros(2, OBS))
        assert torch.equal(windows[start, 2], obs[start])
    # Second step of episode 1: nothing of episode 0 leaks in.
    assert torch.equal(windows[5], torch.stack([torch.zeros(OBS), obs[4], obs[5]]))
    assert torch.equal(windows[9], obs[7:10])


def test_history_acting_matches_the_windows_built_from_data():
    """Two environments stepped together, resetting at different steps."""
    first, second = two_episodes((4, 6), seed=1), two_episodes((7, 3), seed=2)
    backbone = WindowBackbone(LearnerInputs(OBS, ACT, previous_action=True), length=4)
    expected = [backbone.prepare(d).get(FEATURES) for d in (first, second)]
    state = None
    for t in range(10):
        td = TensorDict({k: torch.stack([first[t][k], second[t][k]]) for k in (keys.OBSERVATION, keys.IS_INIT)}, [2])
        td.set(keys.PREV_ACTION, torch.stack([
            torch.zeros(ACT) if bool(d[t][keys.IS_INIT]) else d[t - 1][keys.ACTION] for d in (first, second)]))
        if state is not None:
            td.set(("policy_state", "history"), state)
        out = backbone(td)
        state = out.get(("next", "policy_state", "history"))
        for env, exp in enumerate(expected):
            assert torch.equal(out.get(FEATURES)[env], exp[t])


def test_positions_refuse_shuffled_data():
    data = two_episodes()
    with pytest.raises(ValueError, match="ordered by episode"):
        WindowBackbone(LearnerInputs(OBS, ACT), length=2).prepare(data[torch.randperm(10, generator=torch.Generator().manual_seed(0))])


@pytest.mark.parametrize("cell", ["lstm", "gru"])
def test_recurrent_mode_over_a_sequence_matches_step_by_step(cell):
    torch.manual_seed(0)
    backbone = RecurrentBackbone(LearnerInputs(OBS, ACT), cell=cell, hidden_size=8)
    data = torch.stack([two_episodes((4, 6), seed=3), two_episodes((7, 3), seed=4)])  # [2, 10]
    with set_recurrent_mode(True):
        sequence = backbone(data.clone()).get(FEATURES)
    td = data[:, 0].clone()
    steps = []
    for t in range(10):
        step = data[:, t].clone()
        for key in backbone.state_keys:
            if t:
                step.set(key, td.get(("next", key)))
        td = backbone(step)
        steps.append(td.get(FEATURES))
    torch.testing.assert_close(torch.stack(steps, 1), sequence, rtol=1e-5, atol=1e-5)


def test_recurrent_training_resets_the_hidden_state_at_episode_starts():
    """A slice holding the end of one episode and the start of the next: the second
    episode's features are those of that episode alone, from a zero state."""
    torch.manual_seed(0)
    policy = build_policy(GAUSSIAN, Unbounded(shape=(OBS,)), Bounded(-1, 1, shape=(ACT,)),
                          backbone={"name": "lstm", "hidden_size": 8, "sequence_length": 10})
    loss = make_loss(policy)
    data = loss.prepare(two_episodes((4, 6)))
    batch = data.select(*loss.in_keys).unsqueeze(0)  # [1, 10], what the trainer hands the loss

    def features(td):
        with set_recurrent_mode(True):
            return policy.backbone(td.clone()).get(FEATURES)

    alone = features(batch[:, 4:])
    torch.testing.assert_close(features(batch)[:, 4:], alone)
    # The reset is what makes them equal: without is_init the state leaks across.
    leaked = batch.clone()
    leaked.set(keys.IS_INIT, torch.zeros_like(leaked.get(keys.IS_INIT)))
    assert not torch.allclose(features(leaked)[:, 4:], alone, atol=1e-4)
    # And no hidden state from the data is ever read: the loss does not even ask for it.
    assert not any("recurrent_state" in str(k) for k in loss.in_keys)


def test_trainer_slices_stay_inside_episodes():
    torch.manual_seed(0)
    policy = build_policy(GAUSSIAN, Unbounded(shape=(OBS,)), Bounded(-1, 1, shape=(ACT,)),
                          backbone={"name": "gru", "hidden_size": 8, "sequence_length": 4})
    data = torch.cat([two_episodes((5, 9, 3), seed=s) for s in range(2)])
    data.set(keys.EPISODE, torch.cat([data.get(keys.EPISODE)[:17], data.get(keys.EPISODE)[17:] + 3]))
    loss = make_loss(policy)
    trainer = BCTrainer(loss, make_replay_buffer(data, loss, batch_size=16), progress=False)
    for _ in range(20):
        batch = trainer._sample_sequences()
        assert batch.shape == (4, 4)
        episode = batch.get(keys.EPISODE)
        assert (episode == episode[:, :1]).all()
        assert (batch.get(keys.STEP_COUNT).squeeze(-1).diff(dim=1) == 1).all()
    # The three-step episodes are too short for a slice and never sampled.
    trainer.slice_from = "episode_start"
    batch = trainer._sample_sequences()
    assert (batch.get(keys.STEP_COUNT)[:, 0] == 0).all()
    with pytest.raises(ValueError, match="sequence_length"):
        loss = make_loss(build_policy(GAUSSIAN, Unbounded(shape=(OBS,)), Bounded(-1, 1, shape=(ACT,)),
                                      backbone={"name": "lstm", "sequence_length": 50}))
        BCTrainer(loss, make_replay_buffer(data, loss), progress=False)


def _varied_length_cartpole(seed: int) -> control.Environment:
    """Cartpole swing-up whose episodes last ``5 + 2 * seed`` steps."""
    return suite.load("cartpole", "swingup", task_kwargs={"random": seed, "time_limit": 0.01 * (5 + 2 * seed) - 1e-6})


@pytest.mark.parametrize("cell", ["lstm", "gru"])
def test_collector_carries_the_recurrent_state_through_resets_in_a_batch(cell):
    """DAgger's collector (the mixture) over three environments whose episodes end at
    different steps: every learner action is what the policy gives when run over its
    own episode alone from a zero state."""
    torch.manual_seed(0)
    spec_env = make_env("cartpole_swingup")
    policy = build_policy(GAUSSIAN, spec_env.observation_spec[keys.OBSERVATION], spec_env.action_spec,
                          backbone={"name": cell, "hidden_size": 16, "previous_action": True})
    expert = make_expert("cartpole_swingup", action_spec=spec_env.action_spec)
    mixture = MixturePolicy(expert, policy, action_spec=spec_env.action_spec, beta=0.5,
                            generator=torch.Generator().manual_seed(0))
    env = add_primers(BatchedDMControlEnv(_varied_length_cartpole, 3, seed=0), mixture)
    collector = Collector(env, mixture, frames_per_batch=3 * 24, total_frames=3 * 24, trust_policy=True)
    data = next(iter(collector)).reshape(3, 24)
    collector.shutdown()
    done = data.get((keys.NEXT, keys.DONE)).squeeze(-1)
    assert len({int(row.nonzero()[0]) for row in done}) == 3  # the envs reset at different steps
    assert bool(data.get(keys.EXPERT_ACTED).any()) and bool((~data.get(keys.EXPERT_ACTED)).any())
    for env_data in data:
        starts = env_data.get(keys.IS_INIT).squeeze(-1).nonzero().squeeze(-1).tolist() + [24]
        for a, b in zip(starts[:-1], starts[1:]):
            episode = env_data[a:b].select(keys.OBSERVATION, keys.PREV_ACTION, keys.IS_INIT).clone()
            # prev_action is the executed (mixed) action, zero at the episode start.
            executed = env_data[a:b].get(keys.ACTION)
            assert torch.equal(episode.get(keys.PREV_ACTION)[0], torch.zeros(1))
            assert torch.equal(episode.get(keys.PREV_ACTION)[1:], executed[:-1])
            with set_recurrent_mode(True), set_interaction_type(InteractionType.DETERMINISTIC), torch.no_grad():
                replay = policy(episode.unsqueeze(0)).get(keys.ACTION)[0]
            torch.testing.assert_close(replay, env_data[a:b].get(keys.LEARNER_ACTION), rtol=1e-4, atol=1e-5)


def test_collected_transitions_hold_no_recurrent_state():
    spec_env = make_env("cartpole_swingup")
    policy = build_policy(GAUSSIAN, spec_env.observation_spec[keys.OBSERVATION], spec_env.action_spec,
                          backbone={"name": "lstm", "hidden_size": 8, "previous_action": True})
    data = collect_rollouts("cartpole_swingup", policy, 2, episode_steps=20, num_envs=2)
    assert keys.PREV_ACTION in data.keys()
    assert not any("recurrent_state" in str(k) for k in data.keys(True, True))


@pytest.mark.parametrize("head", ["gaussian", "mog", "cvae", "realnvp", "svgd", "autoregressive", "diffusion",
                                  "deterministic", "act"])
@pytest.mark.parametrize("backbone", [{"name": "history", "length": 3}, {"name": "gru", "hidden_size": 8,
                                                                       "sequence_length": 4}])
def test_every_head_trains_and_acts_behind_every_backbone(head, backbone):
    torch.manual_seed(0)
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from torchrl_il.config import register_configs

    register_configs()
    with initialize_config_dir(str(Path(__file__).parents[2] / "conf"), version_base=None):
        cfg = compose("config", overrides=[f"policy={head}"])
    policy = build_policy(cfg.policy, Unbounded(shape=(OBS,)), Bounded(-1, 1, shape=(ACT,)), backbone=backbone)
    assert isinstance(policy, BackbonePolicy)
    loss = make_loss(policy)
    trainer = BCTrainer(loss, make_replay_buffer(two_episodes((6, 8)), loss, batch_size=8), progress=False)
    trainer.train(2)
    td = two_episodes((3,))[:1].clone()
    with torch.no_grad():
        action = policy(td).get(keys.ACTION)
    assert action.shape == (1, ACT) and bool(action.abs().le(1).all())


def test_sincos_inputs_encode_the_angles_in_place_of_the_raw_dims():
    inputs = LearnerInputs(4, 2, observation_dims=[0, 1, 3], previous_action=True, sincos_dims=[1, 2])
    # dim 2 is hidden, so only dim 1 is encoded: [cos x1, sin x1, x0, x3, prev_action]
    assert inputs.sincos_dims == [1] and inputs.dim == 3 + 1 + 2 and not inputs.is_identity
    obs = torch.tensor([[0.5, 7.0, -1.0, 2.0]])
    prev = torch.tensor([[0.1, -0.2]])
    x = inputs.combine(obs, prev)
    torch.testing.assert_close(x, torch.tensor([[math.cos(7.0), math.sin(7.0), 0.5, 2.0, 0.1, -0.2]]))
    assert inputs.action_mask().tolist() == [False] * 4 + [True] * 2
    assert inputs.describe()["sincos_dims"] == [1]


def test_sincos_angles_make_the_policy_periodic_on_reacher_and_change_nothing_elsewhere():
    from torchrl_il.envs import angle_dims

    assert angle_dims("reacher_hard") == [0, 1] and angle_dims("cartpole_swingup") == []
    env = make_env("reacher_hard")
    torch.manual_seed(0)
    policy = build_policy(GAUSSIAN, env.observation_spec["observation"], env.action_spec,
                          backbone={"name": "mlp", "angles": "sincos"}, task="reacher_hard")
    assert isinstance(policy, BackbonePolicy) and policy.backbone.feature_dim == 8
    obs = torch.randn(5, 6)
    turned = obs.clone()
    turned[:, :2] += 2 * math.pi * torch.tensor([3.0, -1.0])  # a shoulder spun three turns round
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        a = policy(TensorDict({keys.OBSERVATION: obs}, [5])).get(keys.ACTION)
        b = policy(TensorDict({keys.OBSERVATION: turned}, [5])).get(keys.ACTION)
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    # A task without raw angles gets the plain head, built exactly as without the option.
    cart = make_env("cartpole_swingup")
    torch.manual_seed(0)
    plain = build_policy(GAUSSIAN, cart.observation_spec["observation"], cart.action_spec, task="cartpole_swingup")
    torch.manual_seed(0)
    same = build_policy(GAUSSIAN, cart.observation_spec["observation"], cart.action_spec,
                        backbone={"name": "mlp", "angles": "sincos"}, task="cartpole_swingup")
    assert not isinstance(same, BackbonePolicy)
    for p, q in zip(plain.parameters(), same.parameters()):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="needs the task"):
        build_policy(GAUSSIAN, cart.observation_spec["observation"], cart.action_spec,
                     backbone={"name": "mlp", "angles": "sincos"})


def test_a_gap_in_the_steps_starts_a_new_stretch_of_history():
    """Labelled takeovers begin mid-episode: each stretch of consecutive steps is its own history."""
    from tensordict import TensorDict

    from torchrl_il.policies.backbones.inputs import episode_positions

    data = TensorDict({keys.EPISODE: torch.tensor([0, 0, 0, 0, 1, 1]),
                       keys.STEP_COUNT: torch.tensor([3, 4, 7, 8, 0, 1])}, batch_size=[6])
    assert episode_positions(data).tolist() == [0, 1, 0, 1, 0, 1]
    data.set(keys.STEP_COUNT, torch.tensor([3, 4, 4, 8, 0, 1]))
    with pytest.raises(ValueError, match="does not follow the one before it"):
        episode_positions(data)
