"""The test suite's compile settings take effect (tests/conftest.py, tests/shipped.py).

Observable difference used: LLVM -O2 contracts a*b + c into fused multiply-adds (XLA's IR allows
it), -O0 does not, so -O2's results differ from NumPy's two roundings in the last bit for a large
fraction of random inputs, -O0's never do.  Needs a CPU with FMA instructions.
"""
import pathlib

import jax
import numpy as np
import pytest

from shipped import compile_as_shipped

CPUINFO = pathlib.Path("/proc/cpuinfo")
HAS_FMA = CPUINFO.exists() and "fma" in CPUINFO.read_text().split()  # x86's flag (Linux)
pytestmark = pytest.mark.skipif(not HAS_FMA, reason="the check reads FMA contraction; this CPU has no FMA")


def _axpy_inputs():
    rng = np.random.default_rng(0)
    return tuple(rng.standard_normal(10_000) for _ in range(3))


def _mismatches(compiled, a, b, c):
    return int(np.sum(np.asarray(compiled(a, b, c)) != a * b + c))


f = jax.jit(lambda a, b, c: a * b + c)


def test_compiled_as_shipped_is_llvm_o2():
    a, b, c = _axpy_inputs()
    assert _mismatches(compile_as_shipped(f, a, b, c), a, b, c) > 100  # contracted: -O2


def test_the_default_run_compiles_at_o0_and_the_slow_run_at_o2(request):
    """What the process compiles by default follows the selection (conftest.pytest_configure)."""
    import conftest

    a, b, c = _axpy_inputs()
    n = _mismatches(f.lower(a, b, c).compile(), a, b, c)
    default_run = not conftest.PRODUCTION and request.config.getoption("markexpr").strip() == conftest.DEFAULT_SELECTION
    if default_run:
        assert n == 0, f"{n} contracted results: the default run is not compiling at -O0"
    else:
        assert n > 100, "not contracted: this run should compile with XLA's default -O2"
