"""Policies: a network with a head, acting through the ``"action"`` entry."""

from torchrl_il.policies.chunking import CHUNK_HEADS, ActionChunkPolicy, make_chunked_policy
from torchrl_il.policies.deterministic import BoundedTanh, make_deterministic_policy
from torchrl_il.policies.ensemble import EnsemblePolicy
from torchrl_il.policies.gaussian import make_gaussian_policy
from torchrl_il.policies.networks import make_mlp
from torchrl_il.policies.random import UniformRandomPolicy
from torchrl_il.policies.registry import POLICIES, make_policy
from torchrl_il.policies.seeding import reseed

__all__ = [
    "CHUNK_HEADS",
    "POLICIES",
    "ActionChunkPolicy",
    "BoundedTanh",
    "EnsemblePolicy",
    "UniformRandomPolicy",
    "make_chunked_policy",
    "make_deterministic_policy",
    "make_gaussian_policy",
    "make_mlp",
    "make_policy",
    "reseed",
]
