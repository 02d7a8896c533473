"""Tiny helpers for immutable pytree dataclasses (equinox/diffrax style)."""
from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, dataclass_transform

import jax

if TYPE_CHECKING:
    from typing import TypeVar

    from _typeshed import DataclassInstance

    _T = TypeVar("_T")
    _D = TypeVar("_D", bound=DataclassInstance)


def static_field(**kwargs: Any) -> Any:
    """A dataclass field that is static pytree metadata (hashable, not an array)."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


# dataclass_transform: type checkers read a decorated class as a frozen dataclass (its __init__, its
# fields, static_field's ``default``); at run time it only marks the function.
@dataclass_transform(frozen_default=True, field_specifiers=(dataclasses.field, static_field))
def pytree_dataclass(cls: type[_T]) -> type[_T]:
    """Freeze ``cls`` as a dataclass and register it as a pytree.

    Fields declared with ``static_field()`` are pytree metadata (structure: part of
    the jit cache key); every other field is data (arrays: changing them never
    recompiles).
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    return jax.tree_util.register_dataclass(cls)


def replace(obj: _D, **changes: Any) -> _D:
    """Functional update of a frozen dataclass."""
    return dataclasses.replace(obj, **changes)
