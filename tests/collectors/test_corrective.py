import pytest
import torch
from tensordict import TensorDict

from torchrl_il import keys
from torchrl_il.collectors import collect_corrective, collect_demonstrations
from torchrl_il.data.sources import CORRECTIVE, DEMONSTRATION
from torchrl_il.envs import make_env
from torchrl_il.experts import make_expert
from torchrl_il.testing import CountingExpert

TASKS = ["cartpole_swingup", "reacher_easy"]
EPISODES = 3
NUM_ENVS = 2  # fewer envs than episodes: episode 2 is env 0's second episode
STEPS = 100
LABELS = 64
SEED = 7


def _expert(task):
    return make_expert(task, action_spec=make_env(task).action_spec)


def _collect(task, position_scale, velocity_scale, generator_seed=0):
    return collect_corrective(
        task, _expert(task), EPISODES, seed=SEED, episode_steps=STEPS, num_labels=LABELS,
        position_scale=position_scale, velocity_scale=velocity_scale,
        generator_seed=generator_seed, num_envs=NUM_ENVS,
    )


def _demo_observation_at(demos, corrective):
    """The demonstration observation each corrective state was perturbed from."""
    step = corrective.get(keys.STEP_COUNT).squeeze(-1)
    index = corrective.get(keys.EPISODE) * STEPS + step
    # The demo transition found is the one perturbed: same episode, same step.
    assert torch.equal(demos.get(keys.EPISODE)[index], corrective.get(keys.EPISODE))
    assert torch.equal(demos.get(keys.STEP_COUNT)[index].squeeze(-1), step)
    return demos.get(keys.OBSERVATION)[index]


@pytest.fixture(scope="module", params=TASKS)
def unperturbed(request):
    return request.param, *_collect(request.param, 0.0, 0.0)


@pytest.fixture(scope="module", params=TASKS)
def perturbed(request):
    return request.param, *_collect(request.param, 0.1, 0.1)


def test_counts_and_episodes(perturbed):
    _, demos, corrective = perturbed
    assert demos.shape == (EPISODES * STEPS,)
    assert corrective.shape == (LABELS,)
    assert demos.get(keys.EPISODE).tolist() == [e for e in range(EPISODES) for _ in range(STEPS)]
    for e in range(EPISODES):
        ep = demos[demos.get(keys.EPISODE) == e]
        assert ep.get((keys.NEXT, keys.STEP_COUNT)).squeeze(-1).tolist() == list(range(1, STEPS + 1))
        assert ep.get(keys.IS_INIT)[0].item() and not ep.get(keys.IS_INIT)[1:].any()
        # Cut short as by a time limit: only the last step is done, and truncated.
        done = ep.get((keys.NEXT, keys.DONE)).squeeze(-1)
        assert done[-1].item() and not done[:-1].any()
        assert ep.get((keys.NEXT, keys.TRUNCATED))[-1].item()
        assert not ep.get((keys.NEXT, keys.TERMINATED)).any()
    torch.testing.assert_close(demos.get(keys.ACTION), demos.get(keys.EXPERT_ACTION))
    assert (demos.get(keys.SOURCE) == DEMONSTRATION).all()
    assert corrective.get(keys.EPISODE).unique().tolist() == list(range(EPISODES))
    step = corrective.get(keys.STEP_COUNT)
    assert step.shape == (LABELS, 1) and step.min() >= 0 and step.max() < STEPS


def test_labels_are_the_experts_actions(perturbed):
    task, _, corrective = perturbed
    obs = corrective.get(keys.OBSERVATION)
    obs_dim = make_env(task).observation_spec[keys.OBSERVATION].shape[-1]
    assert obs.dtype == torch.float32 and obs.shape == (LABELS, obs_dim)
    relabelled = _expert(task)(TensorDict({keys.OBSERVATION: obs.clone()}, batch_size=[LABELS]))
    assert torch.equal(corrective.get(keys.EXPERT_ACTION), relabelled.get(keys.EXPERT_ACTION))
    source = corrective.get(keys.SOURCE)
    assert source.dtype == torch.int64 and source.shape == (LABELS,)
    assert (source == CORRECTIVE).all()


def test_zero_noise_restores_the_demonstration_state(unperturbed):
    # Exact equality covers every episode, including the one env 0 ran second: the
    # reacher's target lives in the model, so it must be that episode's target.
    _, demos, corrective = unperturbed
    assert torch.equal(corrective.get(keys.OBSERVATION), _demo_observation_at(demos, corrective))
    assert (corrective.get(keys.EPISODE) == EPISODES - 1).any()


def test_difference_grows_with_the_noise_scale(perturbed):
    task, demos, corrective = perturbed
    reference = _demo_observation_at(demos, corrective)
    gaps = []
    for scale in (0.01, 0.1, 0.5):
        _, other = _collect(task, scale, scale)
        # The same seed draws the same steps at every scale.
        assert torch.equal(other.get(keys.EPISODE), corrective.get(keys.EPISODE))
        assert torch.equal(other.get(keys.STEP_COUNT), corrective.get(keys.STEP_COUNT))
        difference = (other.get(keys.OBSERVATION) - reference).abs()
        assert (difference.amax(-1) > 0).all()
        gaps.append(difference.mean().item())
    assert gaps[0] < gaps[1] < gaps[2], gaps


def test_velocity_noise_leaves_positions(unperturbed):
    # Both tasks lay out their observation as position entries then velocity ones;
    # noise on qvel alone must leave every position-derived entry (for the reacher
    # that includes the finger-to-target vector) as in the demonstration.
    task, demos, _ = unperturbed
    _, corrective = _collect(task, 0.0, 0.1)
    layout = make_env(task, num_envs=1)._obs_layout
    reference = _demo_observation_at(demos, corrective)
    obs = corrective.get(keys.OBSERVATION)
    for key, columns, _ in layout:
        same = torch.equal(obs[:, columns], reference[:, columns])
        assert same == (key != "velocity"), key


def test_reproducible_under_a_seed(perturbed):
    task, demos, corrective = perturbed
    demos_again, again = _collect(task, 0.1, 0.1)
    assert torch.equal(demos_again.get(keys.OBSERVATION), demos.get(keys.OBSERVATION))
    for key in (keys.OBSERVATION, keys.EXPERT_ACTION, keys.EPISODE, keys.STEP_COUNT):
        assert torch.equal(again.get(key), corrective.get(key)), key
    _, other = _collect(task, 0.1, 0.1, generator_seed=1)
    assert not torch.equal(other.get(keys.OBSERVATION), corrective.get(keys.OBSERVATION))


def test_demonstrations_match_collect_demonstrations():
    task = "reacher_easy"
    expert = _expert(task)
    reference = collect_demonstrations(task, expert, EPISODES, seed=SEED, num_envs=NUM_ENVS).data
    demos, _ = collect_corrective(task, expert, EPISODES, seed=SEED, num_labels=8, num_envs=NUM_ENVS)
    for key in reference.keys(True, True):
        assert torch.equal(demos.get(key), reference.get(key)), key
    # Cut short, the first episode of each environment is the start of the full one.
    short, _ = collect_corrective(
        task, expert, NUM_ENVS, seed=SEED, episode_steps=STEPS, num_labels=8, num_envs=NUM_ENVS
    )
    for e in range(NUM_ENVS):
        full = reference[reference.get(keys.EPISODE) == e][:STEPS]
        cut = short[short.get(keys.EPISODE) == e]
        for key in (keys.OBSERVATION, keys.EXPERT_ACTION, (keys.NEXT, keys.OBSERVATION)):
            assert torch.equal(cut.get(key), full.get(key)), key


def test_stateful_expert_is_refused():
    expert = CountingExpert(make_env("cartpole_swingup").action_spec)
    with pytest.raises(ValueError, match="Markov \\(stateless\\) expert"):
        collect_corrective("cartpole_swingup", expert, 1, seed=0, episode_steps=10, num_labels=4)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_labels": -1}, "num_labels"),
        ({"num_labels": 4, "episode_steps": 0}, "episode_steps"),
        ({"num_labels": 4, "position_scale": -0.1}, "noise scales"),
    ],
)
def test_bad_arguments_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        collect_corrective("cartpole_swingup", _expert("cartpole_swingup"), 1, seed=0, **kwargs)


def test_a_corrective_round_reads_back_from_its_round_folder(tmp_path):
    # Corrective labels carry the episode they perturb, drawn anywhere in the round:
    # the round folder's episode check must accept them (it refused them once, so
    # every bc_corrective run of the interactive preset failed at its first round).
    import json

    from hydra import compose, initialize

    from torchrl_il.config import register_configs
    from torchrl_il.experiment import run

    register_configs()
    with initialize(version_base=None, config_path="../../conf"):
        cfg = compose("config", overrides=[
            "env=cartpole_swingup", "algo=bc_corrective", "algo.rounds=2", "algo.labels_per_round=1000",
            "algo.episode_steps=250", "algo.steps_per_round=5", "eval.episodes=1", "eval.sample=false",
            "logger=none", "train.progress=false", "policy=deterministic", "policy.num_cells=[16]"])
    run(cfg, tmp_path / "run")
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert [r["data"]["sources"]["corrective"] for r in results["rounds"]] == [500, 500]


def test_non_contiguous_episodes_without_corrective_labels_are_still_refused(tmp_path):
    from torchrl_il.data import DatasetError, RoundStore
    from torchrl_il.data.sources import tag_round

    demos, _ = _collect("cartpole_swingup", 0.1, 0.5)
    kept = (keys.OBSERVATION, keys.EXPERT_ACTION, keys.EPISODE, keys.SOURCE)
    shuffled = demos.select(*kept)[torch.randperm(demos.shape[0], generator=torch.Generator().manual_seed(0))]
    with RoundStore(tmp_path / "run") as store:
        store.write_round(0, tag_round(shuffled, 0, 0))
        with pytest.raises(DatasetError, match="not contiguous"):
            store.aggregate(1)
