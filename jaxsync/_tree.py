"""Tiny helpers for immutable pytree dataclasses (equinox/diffrax style)."""
from __future__ import annotations

import dataclasses

import jax


def pytree_dataclass(cls):
    """Freeze ``cls`` as a dataclass and register it as a pytree.

    Fields declared with ``static_field()`` are pytree metadata (structure: part of
    the jit cache key); every other field is data (arrays: changing them never
    recompiles).
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    return jax.tree_util.register_dataclass(cls)


def static_field(**kwargs):
    """A dataclass field that is static pytree metadata (hashable, not an array)."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


def replace(obj, **changes):
    """Functional update of a frozen dataclass."""
    return dataclasses.replace(obj, **changes)
