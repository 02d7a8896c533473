"""Desired trajectories q_d(t) written as closed-form expressions of t, with q̇_d, q̈_d by autodiff."""
from __future__ import annotations

import ast
import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from jaxsync._tree import pytree_dataclass, static_field
from jaxsync.errors import JaxsyncError

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable

_FUNCS = {
    "sin": jnp.sin, "cos": jnp.cos, "tan": jnp.tan, "exp": jnp.exp, "log": jnp.log,
    "sqrt": jnp.sqrt, "tanh": jnp.tanh, "sinh": jnp.sinh, "cosh": jnp.cosh,
    "arctan": jnp.arctan, "abs": jnp.abs,
}
_CONSTS = {"pi": math.pi, "e": math.e}
_BINOPS = {ast.Add: jnp.add, ast.Sub: jnp.subtract, ast.Mult: jnp.multiply, ast.Div: jnp.divide, ast.Pow: jnp.power}


def compile_expression(expr: object, key: str, what: str = "reference", m: int = 0
                       ) -> Callable[[jax.Array | None, jax.Array], jax.Array]:
    """Parse an arithmetic expression of ``t`` (and, with m > 0, of ``q[0]`` … ``q[m-1]``).

    Returns fn(q, t) (q (m,) or None, t a scalar array; a scalar array); anything but numbers, the
    names, + - * / ** and the functions above is refused with a JaxsyncError naming ``key``.  Shared by references and the pre-conditioning
    maps of concurrent synchronization (jaxsync/concurrent.py).
    """
    names = ("q[k], " if m else "") + "t, pi, e"
    try:
        tree = ast.parse(str(expr), mode="eval")
    except SyntaxError as err:
        raise JaxsyncError(f"{key}: {what} expression {expr!r} does not parse ({err.msg})") from None

    def build(node):
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
            v = float(node.value)
            return lambda q, t: jnp.asarray(v, t.dtype)
        if isinstance(node, ast.Name):
            if node.id == "t":
                return lambda q, t: t
            if node.id in _CONSTS:
                v = _CONSTS[node.id]
                return lambda q, t: jnp.asarray(v, t.dtype)
            raise JaxsyncError(f"{key}: unknown name {node.id!r} in {what} {expr!r}; use {names}")
        if m and isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == "q":
            idx = node.slice
            if not (isinstance(idx, ast.Constant) and isinstance(idx.value, int) and 0 <= idx.value < m):
                raise JaxsyncError(f"{key}: {what} {expr!r} indexes the sender's q with {ast.unparse(idx)!r}; the sender has joints q[0] … q[{m - 1}]")
            k = idx.value
            return lambda q, t: q[k]
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            f, a, b = _BINOPS[type(node.op)], build(node.left), build(node.right)
            return lambda q, t: f(a(q, t), b(q, t))
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            a = build(node.operand)
            return (lambda q, t: -a(q, t)) if isinstance(node.op, ast.USub) else a
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCS and len(node.args) == 1 and not node.keywords:
            f, a = _FUNCS[node.func.id], build(node.args[0])
            return lambda q, t: f(a(q, t))
        raise JaxsyncError(f"{key}: {what} {expr!r} may use only numbers, {names}, + - * / ** and {', '.join(sorted(_FUNCS))}")

    return build(tree)


def _compile(expr: object, key: str) -> Callable[[jax.Array], jax.Array]:
    """A reference expression of t alone → fn(t)."""
    f = compile_expression(expr, key)
    return lambda t: f(None, t)


@pytree_dataclass
class Reference:
    """q_d(t) per joint from expression strings (static: the expressions are program structure)."""

    exprs: tuple = static_field()  # of str

    @classmethod
    def create(cls, exprs: Iterable[object], key: str = "reference.q") -> Reference:
        """The reference of one expression per joint (strings, or numbers for constants), each validated.

        Raises JaxsyncError naming ``key[k]`` for an expression that is not one of t.
        """
        exprs = tuple(str(e) for e in exprs)
        for k, e in enumerate(exprs):
            _compile(e, f"{key}[{k}]")  # validate now, with the key in the message
        return cls(exprs=exprs)

    @property
    def dof(self) -> int:
        """The number of joints (expressions)."""
        return len(self.exprs)

    def position(self, t: jax.Array) -> jax.Array:
        """q_d(t) at time t (scalar array), shape (dof,)."""
        fs = [_compile(e, "reference") for e in self.exprs]
        return jnp.stack([f(t) for f in fs])

    def __call__(self, t: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(q_d, q̇_d, q̈_d) at time t (scalar array), each of shape (dof,)."""
        vel = lambda tt: jax.jvp(self.position, (tt,), (jnp.ones_like(tt),))
        (q, qd), (_, qdd) = jax.jvp(vel, (t,), (jnp.ones_like(t),))
        return q, qd, qdd
