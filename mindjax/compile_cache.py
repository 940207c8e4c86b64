"""JAX's persistent compilation cache for mindjax programs, as public API.

    import mindjax
    mindjax.enable_compilation_cache()          # before the first jit: a second run skips compiling

The `mindjax` command switches it on itself; a script calls this once at its top.
"""

from __future__ import annotations

import os
from typing import Optional

DEFAULT_DIR = os.path.join(os.path.expanduser("~"), ".cache", "mindjax", "jax")


def enable_compilation_cache(path: Optional[str] = None, min_compile_time_s: float = 0.5) -> str:
    """Switch JAX's persistent compilation cache on and return its folder: `path`, else
    $MINDJAX_JAX_CACHE, else ~/.cache/mindjax/jax, unless this process has set JAX's cache folder
    already (JAX_COMPILATION_CACHE_DIR, or jax.config in the calling program), which is then kept.
    Programs that compile faster than `min_compile_time_s` are not written.

    Switching the folder mid-process would lose the programs compiled so far: a program's cache key
    holds the folder (XLA's autotune folder inside it), so none compiled before would be found again."""
    import jax

    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", path or os.environ.get("MINDJAX_JAX_CACHE", DEFAULT_DIR))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    return jax.config.jax_compilation_cache_dir


__all__ = ["enable_compilation_cache", "DEFAULT_DIR"]
