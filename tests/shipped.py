"""Compiling a test's program as the library ships it.

The default test run compiles with LLVM unoptimized (tests/conftest.py); a test whose claim is
about the shipped machine code (bit-for-bit equalities, the saved reference trajectories) compiles
its program with these per-program options instead, which override the process's XLA_FLAGS.
tests/test_shipped.py checks that they take effect, and that the default run's -O0 does.
"""
from jaxsync import sim
from jaxsync._program_cache import known_compile_options

# XLA's default: LLVM's -O2 pipeline (the default test run's process sets -O0).
LLVM_AS_SHIPPED = {"xla_backend_optimization_level": 2}


def compile_as_shipped(fn, *args, **options):
    """``fn`` (a jax.jit-ed function) lowered at ``args`` and compiled with LLVM -O2 plus ``options``, those
    the running XLA defines (as the command sets only what it defines: jax 0.11 dropped
    xla_cpu_use_fusion_emitters)."""
    return fn.lower(*args).compile(compiler_options=known_compile_options({**LLVM_AS_SHIPPED, **options}))


def shipped_rollout(*args):
    """sim.rollout(*args), compiled as shipped."""
    return compile_as_shipped(sim.rollout, *args)(*args)
