"""DAgger's chunk labels: the expert's own rollout from each visited state, masked at the episode's end."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from torchrl_il import keys
from torchrl_il.collectors import (
    BetaMixtureRollouts,
    ChunkLabeller,
    ConstantBeta,
    MixturePolicy,
    RoundContext,
    add_primers,
    chunk_length,
)
from torchrl_il.collectors.chunk_labels import PHYSICS_STATE
from torchrl_il.envs import make_env
from torchrl_il.envs.registry import get_task
from torchrl_il.experts import make_expert
from torchrl_il.experts.base import EXPERT_STATE
from torchrl_il.objectives import make_loss
from torchrl_il.policies import make_policy

TASK = "cartpole_swingup"
CHUNK = 4


class _Recorder(TensorDictModuleBase):
    """Calls a policy, first keeping each environment's physics state and the expert state it is handed."""

    def __init__(self, policy, env) -> None:
        super().__init__()
        self.policy, self.env = policy, env
        self.in_keys, self.out_keys = policy.in_keys, policy.out_keys
        self.physics, self.expert_state = [], []

    def make_primer(self):
        return self.policy.make_primer()

    def forward(self, tensordict):
        self.physics.append([e.physics.get_state(PHYSICS_STATE) for e in self.env._envs])
        state = tensordict.get(EXPERT_STATE, None)
        self.expert_state.append(None if state is None else state.clone())
        return self.policy(tensordict)


def _expert(kind, spec):
    return make_expert(TASK, kind, action_spec=spec, delay=3, smoothing=0.7)


def _labelled_rollout(kind, *, steps, seed=3, beta=0.5):
    env = make_env(TASK, seed=seed, num_envs=2, max_episode_steps=steps)
    expert = _expert(kind, env.action_spec)
    torch.manual_seed(0)
    learner = make_policy("deterministic", env.observation_spec[keys.OBSERVATION], env.action_spec,
                          chunk=CHUNK, num_cells=(16,))
    mixture = MixturePolicy(expert, learner, action_spec=env.action_spec, beta=beta,
                            generator=torch.Generator().manual_seed(1))
    recorder = _Recorder(ChunkLabeller(expert, CHUNK).labelling(mixture, env), env)
    with torch.no_grad():
        data = add_primers(env, recorder).rollout(steps, recorder, break_when_any_done=False)
    return env, data, recorder


def _flat(observation) -> torch.Tensor:
    return torch.from_numpy(np.concatenate([np.asarray(v).ravel() for v in observation.values()]).astype(np.float32))


def _own_rollout(kind, seed, physics_state, expert_state, steps, spec):
    """The expert's own actions from a state: a fresh dm-control environment set to it, a fresh expert."""
    env = get_task(TASK).builder(seed)
    env.reset()  # the episode's task settings, as the collected episode's first
    env.physics.set_state(physics_state, PHYSICS_STATE)
    env.physics.forward()
    expert = _expert(kind, spec)
    observation = _flat(env.task.get_observation(env.physics))
    actions = []
    for _ in range(steps):
        td = TensorDict({keys.OBSERVATION: observation, keys.IS_INIT: torch.zeros(1, dtype=torch.bool)}, [])
        if expert_state is not None:
            td.set(EXPERT_STATE, expert_state)
        expert(td)
        action = td.get(keys.EXPERT_ACTION)
        actions.append(action)
        expert_state = td.get((keys.NEXT, EXPERT_STATE), None)
        observation = _flat(env.step(action.numpy().astype(np.float64)).observation)
    return torch.stack(actions)


@pytest.mark.parametrize("kind", ["scripted", "delayed", "smoothed"])
def test_chunk_label_is_the_experts_own_rollout_from_the_restored_state(kind):
    steps = 30
    env, data, recorder = _labelled_rollout(kind, steps=steps)
    chunks, acted = data.get(keys.EXPERT_ACTION_CHUNK), data.get(keys.EXPERT_ACTED)
    assert not bool(acted.all()) and bool(acted.any())  # the learner drove some steps, the expert others
    assert torch.equal(chunks[..., 0, :], data.get(keys.EXPERT_ACTION))
    for i in range(2):
        for t in (0, 4, 11, 19, 25):
            state = recorder.expert_state[t]
            own = _own_rollout(kind, 3 + i, recorder.physics[t][i], None if state is None else state[i],
                               CHUNK, make_env(TASK).action_spec)
            assert torch.allclose(chunks[i, t], own, atol=1e-6), (i, t)
            assert not data.get(keys.CHUNK_IS_PAD)[i, t].any()
    # Where the expert acted, its own next label is the episode's next one; where the
    # learner acted, it is not.
    expert_acted = acted[:, :-1].squeeze(-1)
    own_next, episode_next = chunks[:, :-1, 1], data.get(keys.EXPERT_ACTION)[:, 1:]
    assert torch.allclose(own_next[expert_acted], episode_next[expert_acted], atol=1e-6)
    assert not torch.allclose(own_next[~expert_acted], episode_next[~expert_acted], atol=1e-3)


def test_chunk_labels_are_masked_at_the_episode_end():
    steps = 10
    _, data, _ = _labelled_rollout("delayed", steps=steps, beta=0.0)
    pad, chunks = data.get(keys.CHUNK_IS_PAD), data.get(keys.EXPERT_ACTION_CHUNK)
    step = data.get(keys.STEP_COUNT)  # steps taken before the state
    expected = step + torch.arange(CHUNK) >= steps
    assert torch.equal(pad, expected)
    # Past the end, the label repeats the last one the rollout reached.
    assert torch.equal(chunks[0, steps - 1], chunks[0, steps - 1, :1].expand(CHUNK, -1))
    assert torch.equal(chunks[0, steps - 2, 2:], chunks[0, steps - 2, 1:2].expand(2, -1))
    assert ChunkLabeller.expert_actions(data) == int((~expected).sum()) == 2 * (steps * CHUNK - 6)


def test_the_chunk_loss_trains_on_the_stored_chunk_labels():
    _, data, _ = _labelled_rollout("scripted", steps=12)
    flat = data.reshape(-1)
    flat.set(keys.EPISODE, torch.arange(2).repeat_interleave(12))
    policy = make_policy("deterministic", make_env(TASK).observation_spec[keys.OBSERVATION],
                         make_env(TASK).action_spec, chunk=CHUNK, num_cells=(16,))
    prepared = make_loss(policy).prepare(flat)
    assert torch.equal(prepared.get(keys.EXPERT_ACTION_CHUNK), flat.get(keys.EXPERT_ACTION_CHUNK))
    assert torch.equal(prepared.get(keys.CHUNK_IS_PAD), flat.get(keys.CHUNK_IS_PAD))
    other = make_policy("deterministic", make_env(TASK).observation_spec[keys.OBSERVATION],
                        make_env(TASK).action_spec, chunk=2, num_cells=(16,))
    with pytest.raises(ValueError, match="chunk labels of 4 steps; the policy predicts chunks of 2"):
        make_loss(other).prepare(flat)


def _round(learner, beta):
    env = make_env(TASK)
    context = RoundContext(index=0, seed=10, task=TASK, expert=make_expert(TASK, action_spec=env.action_spec),
                           learner=learner, action_spec=env.action_spec, labels=40, episode_steps=20,
                           episodes=2, num_envs=2)
    return BetaMixtureRollouts(ConstantBeta(beta)).collect(context)


@pytest.mark.parametrize("beta", [0.0, 1.0])
def test_dagger_rounds_of_a_chunked_learner_carry_chunk_labels_and_count_the_expert_actions(beta):
    env = make_env(TASK)
    learner = make_policy("deterministic", env.observation_spec[keys.OBSERVATION], env.action_spec,
                          chunk=CHUNK, num_cells=(16,))
    assert chunk_length(learner) == CHUNK
    data = _round(learner, beta)
    pad = data.transitions.get(keys.CHUNK_IS_PAD)
    assert data.labels == 40 and pad.shape == (40, CHUNK)
    # Each episode's last three states are padded: 1, 2, then 3 of their steps.
    assert int(pad.sum()) == 2 * 6
    # Where the learner drove, every label is an expert action computed; the expert's own
    # episode holds its chunks already.
    assert data.expert_queries == (40 * CHUNK - 12 if beta < 1 else 40)
    assert data.env_steps == 40


def test_dagger_rounds_of_a_single_action_learner_have_no_chunk_labels():
    env = make_env(TASK)
    learner = make_policy("deterministic", env.observation_spec[keys.OBSERVATION], env.action_spec, num_cells=(16,))
    data = _round(learner, 0.0)
    assert keys.EXPERT_ACTION_CHUNK not in data.transitions.keys()
    assert data.expert_queries == data.labels == 40


def test_chunk_labels_need_the_collecting_process():
    env = make_env(TASK)
    expert = make_expert(TASK, action_spec=env.action_spec)
    learner = make_policy("deterministic", env.observation_spec[keys.OBSERVATION], env.action_spec,
                          chunk=CHUNK, num_cells=(16,))
    context = RoundContext(index=0, seed=10, task=TASK, expert=expert, learner=learner,
                           action_spec=env.action_spec, labels=40, episode_steps=20, episodes=2, num_envs=2,
                           workers=2)
    with pytest.raises(ValueError, match="algo.workers=0"):
        context.rollouts(context.mixture(beta=0.0), labeller=ChunkLabeller(expert, CHUNK))
    with pytest.raises(ValueError, match="chunk of at least 2"):
        ChunkLabeller(expert, 1)


@pytest.mark.parametrize("kind", ["noisy", "smoothed"])
def test_labelling_leaves_the_collection_as_it_was(kind):
    def collect(label):
        env = make_env(TASK, seed=5, num_envs=2, max_episode_steps=15)
        expert = make_expert(TASK, kind, action_spec=env.action_spec, seed=2)
        torch.manual_seed(0)
        learner = make_policy("deterministic", env.observation_spec[keys.OBSERVATION], env.action_spec,
                              chunk=CHUNK, num_cells=(16,))
        policy = MixturePolicy(expert, learner, action_spec=env.action_spec, beta=0.5,
                               generator=torch.Generator().manual_seed(1))
        if label:
            policy = ChunkLabeller(expert, CHUNK).labelling(policy, env)
        with torch.no_grad():
            return add_primers(env, policy).rollout(15, policy, break_when_any_done=False)

    plain, labelled = collect(False), collect(True)
    for key in plain.keys(True, True):
        assert torch.equal(plain.get(key), labelled.get(key)), key
