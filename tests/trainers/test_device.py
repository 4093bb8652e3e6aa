"""train.device: the learner, its optimizer state and its minibatches on the device; collection on the CPU."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded

from torchrl_il.objectives import BehaviorCloningLoss
from torchrl_il.policies import make_gaussian_policy
from torchrl_il.trainers import BCTrainer, load_checkpoint, make_replay_buffer, on_host, resolve_device

GPU = torch.cuda.is_available()


def _trainer(device, *, sequence=False):
    torch.manual_seed(0)
    policy = make_gaussian_policy(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(1,)), num_cells=[16])
    loss = BehaviorCloningLoss(policy)
    observation = torch.randn(200, 3)
    demos = TensorDict({"observation": observation, "expert_action": observation[:, :1].tanh()}, [200])
    return policy, loss, BCTrainer(loss, make_replay_buffer(demos, loss, batch_size=32), val_data=demos[:50],
                                   progress=False, device=device)


def _devices_after_training(device):
    policy, loss, trainer = _trainer(device)
    batches = []
    loss.register_forward_pre_hook(lambda module, args: batches.append(args[0].get("observation").device))
    metrics = trainer.train(20)
    states = [t for state in trainer.optimizer.state.values() for t in state.values() if torch.is_tensor(t)]
    return policy, trainer, metrics, batches, states


def test_auto_is_the_gpu_where_there_is_one_and_unknown_devices_are_refused():
    assert resolve_device("auto") == torch.device("cuda" if GPU else "cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ValueError, match="unknown train.device 'tpu'; valid choices: auto, cpu, cuda"):
        resolve_device("tpu")


@pytest.mark.skipif(GPU, reason="needs a machine without a GPU")
def test_cuda_without_a_gpu_is_refused_in_one_line():
    with pytest.raises(ValueError, match="^train.device=cuda, but torch sees no CUDA GPU here; use") as err:
        resolve_device("cuda")
    assert "\n" not in str(err.value)


def test_the_learner_its_optimizer_state_and_its_batches_follow_the_device():
    policy, trainer, metrics, batches, states = _devices_after_training("cpu")
    cpu = torch.device("cpu")
    assert trainer.device == cpu
    assert {p.device for p in policy.parameters()} == {cpu}
    assert len(states) == 3 * len(list(policy.parameters()))  # step, exp_avg, exp_avg_sq per parameter
    assert {t.device for t in states} == {cpu}
    # 20 training minibatches of 32, then the validation data.
    assert len(batches) == 21 and set(batches) == {cpu}
    assert metrics["train/loss_bc"] < 2.0
    assert on_host(policy) is policy


@pytest.mark.skipif(not GPU, reason="needs a CUDA GPU")
def test_cuda_training_and_a_checkpoint_that_loads_on_the_cpu(tmp_path):
    policy, trainer, _, batches, states = _devices_after_training("cuda")
    assert trainer.device.type == "cuda"
    assert {p.device.type for p in policy.parameters()} == {"cuda"}
    assert {t.device.type for t in states} == {"cuda"}
    assert {d.type for d in batches} == {"cuda"}
    # The same minibatch draws as on the CPU: the same steps, up to the devices' rounding.
    cpu_policy, cpu_trainer, _, _, _ = _devices_after_training("cpu")
    for a, b in zip(policy.parameters(), cpu_policy.parameters()):
        torch.testing.assert_close(a.cpu(), b, rtol=1e-3, atol=1e-4)
    host = on_host(policy)
    assert {p.device.type for p in host.parameters()} == {"cpu"}
    assert torch.equal(next(host.parameters()), next(policy.parameters()).cpu())
    path = trainer.save(tmp_path / "checkpoint.pt")
    state, _ = load_checkpoint(path, what="checkpoint")
    cpu_trainer.load_state_dict(state)
    assert torch.equal(next(cpu_policy.parameters()), next(policy.parameters()).cpu())
    cpu_trainer.train(22)  # the loaded optimizer state trains on where it left off
