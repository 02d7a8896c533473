"""Elementwise helpers shared by the closed-form robot models.

``stored`` exists for XLA:CPU.  It has no multi-output fusion: an elementwise value read by
several fusions (M's entries, C v, g, each step of the entry-wise Cholesky solve) is fused into,
and recomputed by, every one of them — sin and cos included.  The four-robot RK4 step evaluated
20 sin/cos per robot and stage for the 4 it needs (XLA's cost analysis); dividing them by a
runtime 1.0 (a division is never duplicated) stores each once: 2.4× the throughput, same values.
robots/tree.py applies the same device per layer of its tree (``_once``).

``sincos`` exists for differentiation and for speed.  JAX's derivative rules for ``sin`` and
``cos`` issue a fresh ``cos``/``sin`` of the same argument, so a rollout gradient evaluated every
transcendental of the forward step again (measured: 72 sin/cos in the HLO of one RK4 step's
gradient against the 8 of the step, 124 after XLA's fusion duplicated some of them).  Here the
pair is one primitive whose tangent reuses the primal outputs, d(cos x, sin x) = (−sin x, cos x) dx.
And XLA:CPU lowers ``sin``/``cos`` to a math-library call per element (``llvm.sin.v8f32`` in
the step's LLVM IR), which took most of the two-link step's time; the pair here is one shared
range reduction and two polynomials, plain multiply-adds that vectorize inside the step's
fusion: x = k·π/2 + r with |r| ≤ π/4 (Cody–Waite: π/2 split into three parts whose first two
hold few enough bits that k times them is exact for |k| < 2¹² in float32, 2²⁰ in float64), then
the Taylor series of sin r and cos r — the coefficients (−1)ⁱ/(2i+1)! and (−1)ⁱ/(2i)! exactly —
to the term whose successor is below the dtype's rounding on |r| ≤ π/4 (float32: r⁹ and r¹⁰;
float64: r¹⁷ and r¹⁸), and the quadrant k mod 4 picks ±sin r or ±cos r.  Within 2 units of the
last place of the dtype for |x| up to 6000 rad (float32) or 10⁶ (float64) (tests/test_core.py
checks it against NumPy); NaN and ±inf give NaN.

``kernel_trig`` is the fused GPU kernel's (sim/fused.py): while it is active, ``sincos`` traces a
reduction of fewer operations for a GPU thread, where every operation is an issued instruction
(the kernel is bound by instruction issue: benchmarks/GPU.md).  k = ⌊x·2/π + ½⌋ (ties rounded up, not
to even: two operations where the exact rounding takes thirteen, and |r| ≤ π/4 + rounding either
way), then the same Cody–Waite reduction and polynomials, and the quadrant from k as an integer
(its bits pick and negate).  The values differ from ``sincos`` only where x·2/π is within rounding
of a half-integer, by the polynomials' rounding at r = ±π/4 (tests/test_core.py).
"""
from __future__ import annotations

import contextlib
import contextvars
import math
from collections.abc import Iterator
from fractions import Fraction
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from collections.abc import Sequence


def _split(bits: int, dtype: type) -> tuple[float, float, float]:
    """π/2 = c1 + c2 + c3 (to far beyond the dtype's precision) with c1, c2 of ``bits`` significant bits."""
    half_pi = Fraction(_PI_DIGITS) / 2
    parts, rest = [], half_pi
    for _ in range(2):
        c = float(rest)
        m, e = math.frexp(c)
        c = math.ldexp(math.floor(m * 2 ** bits) / 2 ** bits, e)  # truncated to ``bits`` bits
        parts.append(c)
        rest -= Fraction(c)
    parts.append(float(rest))
    return tuple(float(dtype(c)) for c in parts)  # type: ignore[return-value]


# π to 50 decimals (a mathematical constant; any table of π gives these digits).
_PI_DIGITS = "3.14159265358979323846264338327950288419716939937510"
_REDUCE = {4: _split(12, np.float32), 8: _split(33, np.float64)}  # by itemsize
_TERMS = {4: 5, 8: 9}  # sin: r … r^(2·terms − 1); cos: 1 … r^(2·terms)


def _horner(r2: jax.Array, coeffs: list[float]) -> jax.Array:
    acc = jnp.full_like(r2, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc = acc * r2 + c
    return acc


def _round_half_even(y: jax.Array) -> jax.Array:
    """jnp.round(y) (ties to even) from floor and compares: Pallas' Triton lowering has no ``round``
    primitive (jax 0.11.2 on an H200: "Unimplemented primitive in Pallas Triton lowering: round").
    Exact for |y| < 2**23 (float32): y − floor(y) is then computed without rounding."""
    f = jnp.floor(y)
    d = y - f
    odd = (f - 2.0 * jnp.floor(f * 0.5)) == 1.0
    return jnp.where((d > 0.5) | ((d == 0.5) & odd), f + 1.0, f)


def _polynomials(x: jax.Array, k: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(sin r, cos r) of r = x − k·π/2 (Cody–Waite, |r| ≤ π/4 + rounding), both reductions' (the module docstring)."""
    size = jnp.dtype(x.dtype).itemsize
    c1, c2, c3 = _REDUCE[size]
    terms = _TERMS[size]
    r = ((x - k * c1) - k * c2) - k * c3
    r2 = r * r
    sin_r = r * _horner(r2, [(-1) ** i / math.factorial(2 * i + 1) for i in range(terms)])
    cos_r = _horner(r2, [(-1) ** i / math.factorial(2 * i) for i in range(terms + 1)])
    return sin_r, cos_r


def _sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    size = jnp.dtype(x.dtype).itemsize
    if size not in _REDUCE:  # other dtypes (float16, bfloat16): the library's functions
        return jnp.cos(x), jnp.sin(x)
    k = _round_half_even(x * (2.0 / math.pi))
    sin_r, cos_r = _polynomials(x, k)
    quad = k - 4.0 * jnp.floor(k * 0.25)  # k mod 4, as a float: 0, 1, 2 or 3
    swap = (quad == 1.0) | (quad == 3.0)
    sin_x = jnp.where(swap, cos_r, sin_r)
    cos_x = jnp.where(swap, sin_r, cos_r)
    sin_x = jnp.where(quad >= 2.0, -sin_x, sin_x)
    cos_x = jnp.where((quad == 1.0) | (quad == 2.0), -cos_x, cos_x)
    return cos_x, sin_x


def _sincos_kernel(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``_sincos`` with the kernel's reduction (``kernel_trig``: the module docstring)."""
    size = jnp.dtype(x.dtype).itemsize
    if size not in _REDUCE:
        return jnp.cos(x), jnp.sin(x)
    k = jnp.floor(x * (2.0 / math.pi) + 0.5)
    sin_r, cos_r = _polynomials(x, k)
    ki = k.astype(jnp.int32)  # |k| < 2³¹ wherever the reduction is accurate; NaN's r is NaN, whatever ki holds
    swap = (ki & 1) == 1
    sin_x = jnp.where(swap, cos_r, sin_r)
    cos_x = jnp.where(swap, sin_r, cos_r)
    sin_x = jnp.where((ki & 2) == 2, -sin_x, sin_x)
    cos_x = jnp.where(((ki + 1) & 2) == 2, -cos_x, cos_x)
    return cos_x, sin_x


_KERNEL_TRIG: contextvars.ContextVar[bool] = contextvars.ContextVar("jaxsync_kernel_trig", default=False)


@contextlib.contextmanager
def kernel_trig() -> Iterator[None]:
    """While active (a trace), ``sincos`` is the fused GPU kernel's (the module docstring).  A choice made when
    a function is traced: a program traced outside it, before or after, is unchanged."""
    token = _KERNEL_TRIG.set(True)
    try:
        yield
    finally:
        _KERNEL_TRIG.reset(token)


def sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(cos x, sin x), each shaped like x, differentiated without re-evaluating either
    (polynomials after one range reduction: see the module docstring)."""
    return (_sincos_kernel_pair if _KERNEL_TRIG.get() else _sincos_pair)(x)


def _pair(impl):
    """``impl`` as one custom_jvp primitive whose tangent reuses the primal outputs."""
    pair = jax.custom_jvp(impl)

    @pair.defjvp
    def _jvp(primals, tangents):
        (x,), (dx,) = primals, tangents
        c, s = pair(x)
        return (c, s), (-s * dx, c * dx)

    return pair


_sincos_pair, _sincos_kernel_pair = _pair(_sincos), _pair(_sincos_kernel)


@jax.custom_jvp
def sincos_stored_in_derivatives(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``sincos(x)``, stored (``stored``) only in a derivative's program: there every fusion reads
    the pair instead of recomputing the polynomials, while the forward program stays the plain
    ``sincos``.  For models whose forward step is faster without storing (the two-link arm:
    storing cost a kernel per RK4 stage, 1.2–1.7× at 8 seeds; its seed-axis gradient ran 3.6×
    faster with the pair stored; benchmarks/results/HISTORY.md, "Rollout gradient vs forward")."""
    return sincos(x)


@sincos_stored_in_derivatives.defjvp
def _sincos_stored_jvp(primals: tuple[jax.Array], tangents: tuple[jax.Array]
                       ) -> tuple[tuple[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]:
    (x,), (dx,) = primals, tangents
    c, s = stored(sincos(x), x)
    return (c, s), (-s * dx, c * dx)  # from the stored pair: reading it is the point


@jax.custom_jvp
def by_one(x: jax.Array, one: jax.Array) -> jax.Array:
    """``x / one`` for a runtime ``one`` = 1.0 (``stored``): the value computed once and read by each
    consumer.  Its derivative is the identity, written out: d(x / one) = dx exactly, and
    differentiating the division instead puts a division by one and a term ``x · d(one) / one²``
    that XLA cannot fold (x · 0 is not 0 for every float) into every tangent and cotangent
    (measured: the four-robot rollout gradient 1.54× faster in reverse mode, forward mode unchanged;
    benchmarks/results/HISTORY.md, "Rollout gradient vs forward")."""
    return x / one


@by_one.defjvp
def _by_one_jvp(primals: tuple[jax.Array, jax.Array], tangents: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
    (x, one), (dx, _) = primals, tangents
    return x / one, dx


def stored(values: Sequence[jax.Array], anchor: jax.Array) -> tuple[jax.Array, ...]:
    """``values`` (slabs shaped like ``anchor``, a state slab) each divided by a runtime 1.0:
    computed once and read by every consumer, not recomputed in each (see the module docstring).

    x / 1 = x exactly, in value and derivative (``by_one``); ``anchor · 0 + 1`` is not folded
    (x · 0 is not 0 for every float), so XLA cannot remove the division.
    """
    one = anchor * 0.0 + 1.0
    return tuple(by_one(v, one) for v in values)
