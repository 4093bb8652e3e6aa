"""Every schema default is its target's default: one place for each default."""

from __future__ import annotations

import dataclasses
import inspect

import pytest
from torchrl.data import Bounded, Unbounded

from torchrl_il.config import schemas
from torchrl_il.instantiate import resolve_target
from torchrl_il.objectives import make_loss

POLICY_SCHEMAS = [cls for cls in vars(schemas).values()
                  if isinstance(cls, type) and issubclass(cls, schemas.PolicyConfig) and cls is not schemas.PolicyConfig]


def _defaults(schema) -> dict:
    out = {}
    for f in dataclasses.fields(schema):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _normalized(value):
    return list(value) if isinstance(value, tuple) else value


def _signature_defaults(fn) -> dict:
    return {name: _normalized(p.default) for name, p in inspect.signature(fn).parameters.items()
            if p.default is not inspect.Parameter.empty}


def test_every_head_has_a_schema():
    assert sorted(_defaults(s)["name"] for s in POLICY_SCHEMAS) == sorted(
        ["gaussian", "deterministic", "mog", "cvae", "realnvp", "svgd", "autoregressive", "diffusion", "act"])


@pytest.mark.parametrize("schema", POLICY_SCHEMAS, ids=lambda s: s.__name__)
def test_policy_schema_defaults_are_the_factory_defaults(schema):
    from torchrl_il.policies import make_chunked_policy
    from torchrl_il.policies.chunking import CHUNK_OPTIONS

    defaults = _defaults(schema)
    factory = resolve_target(defaults.pop("_target_"))
    defaults.pop("name")
    # The chunking options are the wrapper's (make_chunked_policy's), with its defaults,
    # but for the chunk of a head that predicts chunks by default (ACT).
    chunking = {k: defaults.pop(k) for k in CHUNK_OPTIONS}
    expected = {k: _signature_defaults(make_chunked_policy)[k] for k in CHUNK_OPTIONS}
    if schema is schemas.ACTPolicyConfig:
        expected["chunk"] = 8
    assert chunking == expected
    taken = _signature_defaults(factory)
    missing = sorted(set(defaults) - set(taken))
    assert not missing, f"{schema.__name__} sets options its factory does not take: {missing}"
    assert {k: _normalized(v) for k, v in defaults.items()} == {k: taken[k] for k in defaults}


def _loss_of(head: str):
    defaults = _defaults(next(s for s in POLICY_SCHEMAS if _defaults(s)["name"] == head))
    factory = resolve_target(defaults["_target_"])
    policy = factory(Unbounded(shape=(3,)), Bounded(-1, 1, shape=(2,)), num_cells=[8])
    return type(make_loss(policy))


@pytest.mark.parametrize("head", [_defaults(s)["name"] for s in POLICY_SCHEMAS])
def test_loss_schema_defaults_are_the_loss_defaults(head):
    schema = schemas.HEAD_LOSS_CONFIGS.get(head, schemas.LossConfig)
    defaults = _defaults(schema)
    common = {k: defaults.pop(k) for k in ("label_margin", "action_dropout")}
    assert common == {k: _signature_defaults(make_loss)[k] for k in common}
    loss_class = _loss_of(head)
    taken = _signature_defaults(loss_class)
    assert taken["label_margin"] == common["label_margin"]
    assert defaults == {k: taken.get(k, "not an option of " + loss_class.__name__) for k in defaults}
    # And every option of the head's loss beyond the common ones is in its schema.
    own = {k for k, p in inspect.signature(loss_class).parameters.items()
           if p.kind is inspect.Parameter.KEYWORD_ONLY and k != "label_margin"}
    if loss_class.__name__ != "BehaviorCloningLoss":
        assert own == set(defaults)


def test_expert_schema_defaults_are_make_experts():
    from torchrl_il.experts import make_expert

    defaults = _defaults(schemas.ExpertConfig)
    # Both default to the task's own expert: the schema through env.expert, make_expert by None.
    assert defaults.pop("kind") == "${env.expert}" and _signature_defaults(make_expert)["kind"] is None
    assert defaults == {k: _signature_defaults(make_expert)[k] for k in defaults}
