"""mindjax: MIND (Mental Imagery eNhanceD Embodied QA) in JAX/Flax over MuJoCo-MJX houses.

    mindjax.enable_compilation_cache()    # JAX's persistent cache: a second run skips compiling
    agent, params, info = mindjax.load_pretrained("mind-small")   # a shipped, trained agent
"""

import contextlib as _contextlib
import io as _io

__version__ = "0.1.0"

# MJX probes for its optional Warp backend when it is first imported and prints "Failed to import
# warp: ..." on *stdout* when it is absent, which breaks every command whose stdout is JSON. Import
# that probe once here with stdout captured; later imports of mujoco.mjx find it done and print nothing.
with _contextlib.redirect_stdout(_io.StringIO()):
    try:
        import mujoco.mjx.warp  # noqa: F401
    except ImportError:  # an MJX without the probe: nothing to silence
        pass

from mindjax.compile_cache import enable_compilation_cache  # noqa: E402
from mindjax.pretrained import load_pretrained  # noqa: E402

__all__ = ["__version__", "enable_compilation_cache", "load_pretrained"]
