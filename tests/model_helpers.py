"""Helpers shared by the model tests."""

import jax
import jax.numpy as jnp
import numpy as np


def numpy_params(model, seed=0):
    """Parameters of `model` with its init's shapes, drawn by NumPy (fan-in scaled; zero biases):
    a full-size forward pass without paying for Threefry on millions of weights."""
    rng = np.random.default_rng(seed)

    def draw(s):
        if len(s.shape) <= 1:
            return jnp.zeros(s.shape, s.dtype)
        return jnp.asarray(rng.normal(0, 1 / np.sqrt(np.prod(s.shape[:-1])), s.shape), s.dtype)

    return jax.tree.map(draw, jax.eval_shape(model.init, jax.random.key(0)))
