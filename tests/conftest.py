"""Test configuration: 64-bit JAX (float32 paths pass dtypes explicitly) and strict dtype promotion.

Setting JAX config here is the test suite's choice; the library itself never does it on import.
"""
import os

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
os.environ.setdefault("JAXSYNC_TEST", "1")

import pytest  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def _private_cache_dir(tmp_path_factory):
    """The commands the tests start cache into a folder of this session, not ~/.cache/jaxsync."""
    if "JAXSYNC_CACHE_DIR" not in os.environ:
        os.environ["JAXSYNC_CACHE_DIR"] = str(tmp_path_factory.mktemp("jaxsync-cache"))
    yield


@pytest.fixture(autouse=True)
def _program_cache_off_between_tests():
    """An in-process `jaxsync` entry turns the program cache on (jaxsync.cli.setup.setup_jax); undo it, so
    every test starts with the library default (off) whatever ran before it."""
    from jaxsync import _program_cache

    yield
    _program_cache.configure(None)
