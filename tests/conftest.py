"""Test configuration: JAX's persistent compilation cache, shared small fixtures."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

_CACHE = os.environ.get("MINDJAX_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", os.path.abspath(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

from hypothesis import settings  # noqa: E402

# Property tests draw the same examples on every run (CI included); no per-example deadline,
# since the first call of a jitted function compiles.
settings.register_profile("mindjax", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("mindjax")
