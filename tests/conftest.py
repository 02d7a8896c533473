"""Test configuration: 64-bit JAX (float32 paths pass dtypes explicitly) and strict dtype promotion.

Setting JAX config here is the test suite's choice; the library itself never does it on import.
"""
import os
import pathlib

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
os.environ.setdefault("JAXSYNC_TEST", "1")

import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _private_cache_dir(tmp_path_factory):
    """The commands the tests start cache into a folder of this session, not ~/.cache/jaxsync.

    The session also shares one XLA compilation cache (the commands' own ``xla/`` folder there):
    a program compiled once — the same network structure, shapes and dtype, in this process, in
    a command it starts or in a notebook — is loaded, not compiled again, by every later test.
    jaxsync builds a fresh ``jax.jit`` per rollout (``_program_cache.program``), so without it
    identical rollouts of different tests each pay their compile.
    """
    if "JAXSYNC_CACHE_DIR" not in os.environ:
        os.environ["JAXSYNC_CACHE_DIR"] = str(tmp_path_factory.mktemp("jaxsync-cache"))
    root = os.environ["JAXSYNC_CACHE_DIR"]
    if root and root.lower() not in ("0", "off", "none"):
        xla = str(pathlib.Path(root) / "xla")
        jax.config.update("jax_compilation_cache_dir", xla)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", xla)  # the subprocesses: notebooks, commands, workers
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    yield


@pytest.fixture(autouse=True)
def _program_cache_off_between_tests():
    """An in-process `jaxsync` entry turns the program cache on (jaxsync.cli.setup.setup_jax); undo it, so
    every test starts with the library default (off) whatever ran before it."""
    from jaxsync import _program_cache

    yield
    _program_cache.configure(None)
