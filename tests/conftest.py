"""Test configuration: 64-bit JAX (float32 paths pass dtypes explicitly) and strict dtype promotion.

Setting JAX config here is the test suite's choice; the library itself never does it on import.
"""
import os

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")
os.environ.setdefault("JAXSYNC_TEST", "1")
