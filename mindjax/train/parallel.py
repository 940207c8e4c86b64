"""Data parallelism over every visible JAX device with `jax.sharding`, and multi-host start-up.

    dp = DataParallel()                    # a 1-D mesh ("batch",) over jax.devices()
    state = dp.replicate(state)            # parameters and optimiser state: replicated
    batch = dp.shard(batch)                # every leaf split along its leading (batch) axis
    update = dp.jit(update)                # outputs replicated; XLA inserts the gradient all-reduce

The update function is unchanged: losses are means over the (global) batch, so GSPMD turns the
gradient into a cross-device reduction. `initialize_distributed()` calls
`jax.distributed.initialize` when the standard variables (JAX_COORDINATOR_ADDRESS,
JAX_NUM_PROCESSES, JAX_PROCESS_ID) are set; every process then builds the same global batch
and `shard` hands each device its slice (`jax.make_array_from_callback`).
"""

from __future__ import annotations

import os
from typing import Any, Callable, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

BATCH_AXIS = "batch"
_ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
_initialized = False


def initialize_distributed() -> bool:
    """Start multi-host JAX when JAX_COORDINATOR_ADDRESS is set (once); returns whether it did."""
    global _initialized
    if _initialized or not os.environ.get("JAX_COORDINATOR_ADDRESS"):
        return _initialized
    missing = [v for v in _ENV[1:] if not os.environ.get(v)]
    if missing:
        raise ValueError(f"JAX_COORDINATOR_ADDRESS is set but {', '.join(missing)} is not: set all of {list(_ENV)}")
    jax.distributed.initialize(coordinator_address=os.environ["JAX_COORDINATOR_ADDRESS"],
                               num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
                               process_id=int(os.environ["JAX_PROCESS_ID"]))
    _initialized = True
    return True


class DataParallel:
    def __init__(self, devices: Optional[Sequence[jax.Device]] = None):
        devices = list(jax.devices() if devices is None else devices)
        self.mesh = Mesh(np.array(devices), (BATCH_AXIS,))
        self.replicated = NamedSharding(self.mesh, P())
        self.batched = NamedSharding(self.mesh, P(BATCH_AXIS))

    @property
    def size(self) -> int:
        return self.mesh.size

    def check_batch_size(self, batch_size: int, field: str = "batch_size") -> None:
        if batch_size % self.size:
            raise ValueError(f"{field}: {batch_size} does not split evenly over the {self.size} devices "
                             f"of the data-parallel mesh; use a multiple of {self.size}")

    def _put(self, x, sharding):
        if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return jax.device_put(x, sharding)
        a = np.asarray(jax.device_get(x))
        return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])

    def replicate(self, tree: Any) -> Any:
        return jax.tree.map(lambda x: self._put(x, self.replicated), tree)

    def shard(self, tree: Any) -> Any:
        def put(x):
            n = np.shape(x)[0] if np.ndim(x) else None
            if n is None or n % self.size:
                raise ValueError(f"DataParallel.shard: a batch leaf of shape {np.shape(x)} does not split evenly "
                                 f"over {self.size} devices")
            return self._put(x, self.batched)
        return jax.tree.map(put, tree)

    def jit(self, fn: Callable, donate_argnums=()) -> Callable:
        """`fn` jitted with replicated outputs (inputs keep the shardings they are given)."""
        return jax.jit(fn, out_shardings=self.replicated, donate_argnums=donate_argnums)
