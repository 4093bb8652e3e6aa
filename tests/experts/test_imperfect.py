import functools
import inspect

import pytest
import torch
from hydra import compose, initialize
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.data import Bounded

from torchrl_il import keys
from torchrl_il.config import ConfigError, ExpertConfig, register_configs, validate
from torchrl_il.envs import make_env
from torchrl_il.evaluation import evaluate
from torchrl_il.experts import (
    EXPERT_STATE,
    DelayedExpert,
    Expert,
    NoisyLabelExpert,
    SmoothedExpert,
    expert_options,
    make_expert,
)
from torchrl_il.testing import CountingExpert

register_configs()

IMPERFECT = {"delayed": DelayedExpert, "noisy": NoisyLabelExpert, "smoothed": SmoothedExpert}


class ConstantExpert(Expert):
    """Acts with the middle of the action range, whatever it observes."""

    def act(self, observation, state):
        middle = (self.low + self.high) / 2
        return middle.expand(*observation.shape[:-1], *middle.shape), {}


def _drive(expert, observations, is_init):
    """Calls ``expert.forward`` step by step, carrying its state as a rollout would.

    ``observations`` is ``[T, *batch, obs_dim]`` and ``is_init`` ``[T, *batch, 1]``;
    returns the actions ``[T, *batch, act_dim]``.
    """
    batch = observations.shape[1:-1]
    state, actions = None, []
    for t in range(observations.shape[0]):
        td = TensorDict({keys.OBSERVATION: observations[t], keys.IS_INIT: is_init[t]}, batch)
        if state is not None:
            td.set(EXPERT_STATE, state)
        td = expert(td)
        actions.append(td.get(expert.action_key))
        state = td.get((keys.NEXT, EXPERT_STATE), None)
    return torch.stack(actions)


def _starts(length, *starts):
    """An ``is_init`` column ``[length, 1]``, True at the given steps."""
    is_init = torch.zeros(length, 1, dtype=torch.bool)
    is_init[list(starts)] = True
    return is_init


def _labelled_rollout(task, labeller, steps):
    """The scripted expert acts; ``labeller`` (writing ``"expert_action"``) labels its states."""
    env = make_env(task, seed=0)
    acting = make_expert(task, action_spec=env.action_spec, action_key=keys.ACTION)
    env = env.append_transform(labeller.make_primer())
    with torch.no_grad():
        data = env.rollout(steps, TensorDictSequential(acting, labeller))
    env.close()
    return data.get(keys.ACTION), data.get(keys.EXPERT_ACTION)


@pytest.mark.parametrize("delay", [1, 4])
def test_delayed_expert_repeats_base_action_delay_steps_late(delay):
    spec = make_env("cartpole_swingup").action_spec
    expert = DelayedExpert(make_expert("cartpole_swingup", action_spec=spec), delay)
    base, delayed = _labelled_rollout("cartpole_swingup", expert, steps=60)
    assert base[delay:].std() > 0.1  # the base's actions vary, so a wrong shift shows
    torch.testing.assert_close(delayed[delay:], base[:-delay], rtol=0, atol=0)
    # Until `delay` actions are buffered it acts like its base.
    torch.testing.assert_close(delayed[:delay], base[:delay], rtol=0, atol=0)


def test_delayed_expert_passes_state_to_a_stateful_base():
    spec = make_env("cartpole_balance").action_spec
    expert = DelayedExpert(CountingExpert(spec), 3)
    assert set(expert.state_shapes) == {"buffer", "filled", "base_count"}
    obs = torch.zeros(12, 5)
    actions = _drive(expert, obs, _starts(12, 0, 8))[:, 0] / 0.01
    # The base counts steps within its episode; the output is that count 3 steps late.
    expected = [0, 1, 2, 0, 1, 2, 3, 4, 0, 1, 2, 0]
    torch.testing.assert_close(actions, torch.tensor(expected, dtype=torch.float32))


def test_zero_delay_and_zero_smoothing_are_the_base():
    spec = make_env("reacher_easy").action_spec
    base = make_expert("reacher_easy", action_spec=spec)
    obs = torch.randn(6, 3, 6, generator=torch.Generator().manual_seed(0)) * 0.2
    is_init = torch.zeros(6, 3, 1, dtype=torch.bool)
    expected = base(TensorDict({keys.OBSERVATION: obs}, [6, 3])).get(keys.EXPERT_ACTION)
    for expert in (DelayedExpert(base, 0), SmoothedExpert(base, 0.0)):
        torch.testing.assert_close(_drive(expert, obs, is_init), expected)
    assert not DelayedExpert(base, 0).is_stateful


def test_smoothed_expert_follows_its_recurrence():
    smoothing = 0.8
    spec = make_env("cartpole_swingup").action_spec
    expert = SmoothedExpert(make_expert("cartpole_swingup", action_spec=spec), smoothing)
    base, smoothed = _labelled_rollout("cartpole_swingup", expert, steps=60)
    assert (smoothed - base).abs().max() > 0.05  # smoothing visibly changes the labels
    torch.testing.assert_close(smoothed[0], base[0], rtol=0, atol=0)
    for t in range(1, len(base)):
        expected = smoothing * smoothed[t - 1] + (1 - smoothing) * base[t]
        torch.testing.assert_close(smoothed[t], expected, rtol=0, atol=1e-6)


def test_noisy_expert_is_seeded():
    spec = make_env("reacher_hard").action_spec
    base = make_expert("reacher_hard", action_spec=spec)
    obs = torch.randn(3, 16, 6, generator=torch.Generator().manual_seed(0)) * 0.2
    is_init = torch.zeros(3, 16, 1, dtype=torch.bool)

    def labels(seed):
        return _drive(NoisyLabelExpert(base, 0.2, seed=seed), obs, is_init)

    torch.testing.assert_close(labels(1), labels(1), rtol=0, atol=0)
    assert not torch.allclose(labels(1), labels(2))
    # Fresh noise at every call, not one draw repeated.
    assert not torch.allclose(labels(1)[0], labels(1)[1])


def test_noisy_expert_noise_has_requested_std():
    # An asymmetric box: the std is noise_std times half the range of each dimension.
    spec = Bounded(low=torch.tensor([-2.0, 0.0]), high=torch.tensor([2.0, 1.0]), shape=(2,))
    noise_std = 0.1
    expert = NoisyLabelExpert(ConstantExpert(spec), noise_std, seed=0)
    td = expert(TensorDict({keys.OBSERVATION: torch.zeros(40_000, 3)}, [40_000]))
    noise = td.get(keys.EXPERT_ACTION) - torch.tensor([0.0, 0.5])
    expected_std = noise_std * torch.tensor([2.0, 0.5])
    # 40k samples: the std estimate is within 1.5% (over 4 sigma of its own error).
    torch.testing.assert_close(noise.std(0), expected_std, rtol=0.015, atol=0)
    # The mean's standard error is std / 200; allow 4 of it per dimension.
    assert (noise.mean(0).abs() < 0.02 * expected_std).all(), noise.mean(0)


def test_noisy_expert_labels_are_clipped():
    spec = make_env("reacher_easy").action_spec
    expert = NoisyLabelExpert(ConstantExpert(spec), noise_std=5.0, seed=0)
    action = expert(TensorDict({keys.OBSERVATION: torch.zeros(1000, 6)}, [1000])).get(keys.EXPERT_ACTION)
    assert action.abs().max() == 1.0 and (action.abs() == 1.0).float().mean() > 0.5


def _batch_cases():
    spec = make_env("reacher_easy").action_spec
    scripted = make_expert("reacher_easy", action_spec=spec)
    return {
        "delayed": DelayedExpert(scripted, 3),
        "smoothed": SmoothedExpert(scripted, 0.7),
        "delayed_of_smoothed": DelayedExpert(SmoothedExpert(scripted, 0.7), 2),
        "smoothed_of_counting": SmoothedExpert(CountingExpert(spec, scale=0.05), 0.5),
        "noisy_of_counting": NoisyLabelExpert(CountingExpert(spec, scale=0.05), 0.0),
    }


@pytest.mark.parametrize("case", sorted(_batch_cases()))
def test_batch_with_resets_at_different_steps_matches_single_envs(case):
    """Env 0 starts new episodes at steps 4 and 9, env 1 at step 6: each env as if alone."""
    expert = _batch_cases()[case]
    steps = 12
    # Observations from the task's range so the scripted expert acts inside its bounds.
    obs = torch.randn(steps, 2, 6, generator=torch.Generator().manual_seed(0)) * 0.1
    starts = [_starts(steps, 0, 4, 9), _starts(steps, 0, 6)]
    batched = _drive(expert, obs, torch.stack(starts, 1))
    for env in range(2):
        alone = _drive(expert, obs[:, env], starts[env])
        torch.testing.assert_close(batched[:, env], alone, rtol=0, atol=1e-6)
    # The resets matter: env 0's outputs differ from a run without them.
    assert not torch.allclose(batched[:, 0], _drive(expert, obs[:, 0], _starts(steps, 0)))


@functools.cache
def _scripted_return(task):
    spec = make_env(task).action_spec
    return evaluate(make_expert(task, action_spec=spec, action_key=keys.ACTION), task, episodes=10, seed=0)


@pytest.mark.parametrize("kind", sorted(IMPERFECT))
@pytest.mark.parametrize("task", ["cartpole_swingup", "reacher_hard"])
def test_imperfect_expert_keeps_most_of_the_return_at_defaults(task, kind):
    spec = make_env(task).action_spec
    expert = make_expert(task, kind, action_spec=spec, action_key=keys.ACTION)
    assert isinstance(expert, IMPERFECT[kind])
    result = evaluate(expert, task, episodes=10, seed=0)
    base = _scripted_return(task).return_mean
    assert result.return_mean >= 0.8 * base, (base, result.returns)


def test_make_expert_defaults_match_config_and_classes():
    params = inspect.signature(make_expert).parameters
    config = ExpertConfig()
    for name in ("delay", "noise_std", "smoothing"):
        assert params[name].default == getattr(config, name), name
    assert inspect.signature(DelayedExpert).parameters["delay"].default == config.delay
    assert inspect.signature(NoisyLabelExpert).parameters["noise_std"].default == config.noise_std
    assert inspect.signature(SmoothedExpert).parameters["smoothing"].default == config.smoothing


def _compose(*overrides):
    with initialize(version_base=None, config_path="../../conf"):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize(
    "kind, override, attribute, value",
    [
        ("delayed", "expert.delay=2", "delay", 2),
        ("noisy", "expert.noise_std=0.3", "noise_std", 0.3),
        ("smoothed", "expert.smoothing=0.6", "smoothing", 0.6),
    ],
)
def test_expert_config_builds_imperfect_expert(kind, override, attribute, value):
    cfg = _compose(f"expert={kind}", override)
    validate(cfg)
    assert cfg.expert.kind == kind
    options = expert_options(cfg.expert, seed=3)
    assert options[attribute] == value and options["seed"] == 3
    spec = make_env(cfg.env.name).action_spec
    expert = make_expert(cfg.env.name, cfg.expert.kind, action_spec=spec, **options)
    assert isinstance(expert, IMPERFECT[kind]) and getattr(expert, attribute) == value


def test_expert_options_of_scripted_config_build_scripted_expert():
    cfg = _compose()
    options = expert_options(cfg.expert)
    assert options == {"delay": 4, "noise_std": 0.2, "smoothing": 0.8, "path": None}
    spec = make_env(cfg.env.name).action_spec
    assert not make_expert(cfg.env.name, cfg.expert.kind, action_spec=spec, **options).is_stateful


@pytest.mark.parametrize(
    "override, message",
    [
        ("expert.delay=-1", "expert.delay must be an integer of at least 0, got -1"),
        ("expert.noise_std=-0.1", "expert.noise_std must be at least 0, got -0.1"),
        ("expert.smoothing=1.0", r"expert.smoothing must be in \[0, 1\), got 1.0"),
        ("expert.smoothing=-0.5", r"expert.smoothing must be in \[0, 1\), got -0.5"),
    ],
)
def test_expert_option_ranges_are_checked(override, message):
    with pytest.raises(ConfigError, match=message):
        validate(_compose("expert=delayed", override))


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda base: DelayedExpert(base, -1), "delay must be at least 0, got -1"),
        (lambda base: NoisyLabelExpert(base, -0.5), "noise_std must be at least 0, got -0.5"),
        (lambda base: SmoothedExpert(base, 1.0), r"smoothing must be in \[0, 1\), got 1.0"),
    ],
)
def test_wrapper_arguments_are_checked(build, message):
    base = make_expert("reacher_easy", action_spec=make_env("reacher_easy").action_spec)
    with pytest.raises(ValueError, match=message):
        build(base)
