"""Helpers shared by the model modules: key and input checks, batch flattening, the upsampling layer
(config fields are checked with `mindjax.checks`)."""

from __future__ import annotations

import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from mindjax import checks


def require_key(key, where: str):
    """Typed PRNG keys only (`jax.random.key`); raw uint32 keys are refused with a message."""
    if not (hasattr(key, "dtype") and jnp.issubdtype(key.dtype, jax.dtypes.prng_key)):
        raise TypeError(f"{where}: expected a typed PRNG key from jax.random.key(seed) (got {type(key).__name__} "
                        f"with dtype {getattr(key, 'dtype', None)})")
    return key


def check_finite(where: str, **arrays) -> None:
    """Outside jit, raise ValueError naming the first input that holds NaN or inf; inside jit a no-op."""
    for name, x in arrays.items():
        if x is None or not checks.is_concrete(x):
            continue
        a = np.asarray(x)
        if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
            bad_count = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
            raise ValueError(f"{where}: input {name!r} holds {bad_count} non-finite value(s) (NaN or inf) "
                             f"of {a.size}; shape {a.shape}")


def check_image(where: str, frames, size: int, config_name: str, channels: int = 3,
                channels_field: str | None = None) -> None:
    """Static shape check of a frame batch: (..., size, size, channels); `channels_field` names the
    config field that sets the channels (e.g. "depth_input=True"), for the message."""
    if frames.ndim < 3 or tuple(frames.shape[-3:]) != (size, size, channels):
        why = f"{config_name}.image_size={size}"
        if channels_field is not None:
            why += f" and {config_name}.{channels_field} ({channels} channels)"
        raise ValueError(f"{where}: frames must have shape (..., {size}, {size}, {channels}) to match "
                         f"{why} (got shape {tuple(frames.shape)})")


def check_last_dim(where: str, name: str, x, dim: int, field: str) -> None:
    if x.ndim < 1 or x.shape[-1] != dim:
        raise ValueError(f"{where}: {name} must have last dimension {dim} (= {field}) (got shape {tuple(x.shape)})")


def where_tree(cond, a, b):
    """jnp.where over two pytrees of one structure, `cond` (batch shape) broadcast over trailing axes."""
    def pick(x, y):
        c = jnp.reshape(cond, cond.shape + (1,) * (x.ndim - cond.ndim))
        return jnp.where(c, x, y)

    return jax.tree.map(pick, a, b)


def flatten_images(frames):
    """(..., H, W, C) -> ((N, H, W, C), leading shape)."""
    lead = frames.shape[:-3]
    return frames.reshape((-1,) + frames.shape[-3:]), lead


def unflatten(x, lead):
    return x.reshape(tuple(lead) + x.shape[1:])


UPSAMPLE_MODES = ("subpixel", "transpose")


def depth_to_space(x, r: int = 2):
    """(N, H, W, r*r*C) -> (N, r*H, r*W, C)."""
    n, h, w, c = x.shape
    c //= r * r
    return x.reshape(n, h, w, r, r, c).transpose(0, 1, 3, 2, 4, 5).reshape(n, h * r, w * r, c)


class UpConv2x(nn.Module):
    """A stride-2 transposed convolution (x2 upsampling).

    "subpixel" (default): its sub-pixel form (Shi et al., 2016) — a 3x3 convolution to 4x the
    channels, then depth-to-space. Each output phase of a kernel-4 stride-2 transposed convolution
    reads a 2x2 input neighbourhood inside that 3x3 window, so this spans every such transposed
    convolution; its backward pass is much faster on XLA:CPU than `nn.ConvTranspose`'s (docs/log.md).
    "transpose": `nn.ConvTranspose(kernel, stride 2, SAME)`.
    """

    features: int
    kernel: int = 4
    mode: str = "subpixel"

    @nn.compact
    def __call__(self, x):
        if self.mode == "transpose":
            return nn.ConvTranspose(self.features, (self.kernel, self.kernel), strides=(2, 2), padding="SAME",
                                    kernel_init=conv_kernel_init, name="deconv")(x)
        return depth_to_space(nn.Conv(4 * self.features, (3, 3), padding="SAME", kernel_init=conv_kernel_init, name="conv")(x), 2)


def space_to_depth_conv(x, kernel, bias):
    """A stride-2 "SAME" convolution of x (N, H, W, C), H and W even, with an even kernel (k, k, C, O):
    the same map as `lax.conv_general_dilated(x, kernel, (2, 2), "SAME") + bias`, computed as a
    space-to-depth of the padded input (2x2 blocks, 4C channels) and one matmul over the (k/2)^2
    neighbouring blocks each output reads."""
    n, h, w, c = x.shape
    k, o = kernel.shape[0], kernel.shape[-1]
    pad = (k - 2) // 2  # SAME for stride 2 on an even size pads k - 2 in all, as evenly as it can
    xp = jnp.pad(x, ((0, 0), (pad, k - 2 - pad), (pad, k - 2 - pad), (0, 0)))
    hb, wb = xp.shape[1] // 2, xp.shape[2] // 2
    blocks = xp.reshape(n, hb, 2, wb, 2, c).transpose(0, 1, 3, 2, 4, 5).reshape(n, hb, wb, 4 * c)
    r = k // 2
    patches = jnp.concatenate([blocks[:, i:i + h // 2, j:j + w // 2] for i in range(r) for j in range(r)], -1)
    # kernel[2i + di, 2j + dj, c] multiplies block (i, j)'s channel (di, dj, c)
    w2 = kernel.reshape(r, 2, r, 2, c, o).transpose(0, 2, 1, 3, 4, 5).reshape(r * r * 4 * c, o)
    return patches @ w2 + bias


class DownConv2x(nn.Module):
    """A stride-2 "SAME" convolution (x2 downsampling), with nn.Conv's parameters (`kernel`
    (k, k, C, O), lecun-normal; `bias` (O,), zeros) under its own name.

    On an input of at most `S2D_MAX_CHANNELS` channels (the RGB frame) with an even kernel it runs
    as `space_to_depth_conv`: XLA:CPU's convolution is slow on 3 input channels, and this form of
    the first layer is faster (docs/log.md); on deeper layers it is slower, so they stay
    `lax.conv_general_dilated`."""

    features: int
    kernel: int = 4

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        kernel = self.param("kernel", conv_kernel_init, (self.kernel, self.kernel, c, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        if c <= S2D_MAX_CHANNELS and self.kernel % 2 == 0 and x.shape[1] % 2 == 0 and x.shape[2] % 2 == 0:
            return space_to_depth_conv(x, kernel, bias)
        y = jax.lax.conv_general_dilated(x, kernel, (2, 2), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))
        return y + bias


S2D_MAX_CHANNELS = 4


def conv_kernel_init(key, shape, dtype=jnp.float32):
    """Flax's default conv kernel init (lecun_normal, fan_in = prod(shape[:-1])) drawn as a 2-D
    array and reshaped: the same distribution, but XLA:CPU compiles a rank-2 random draw much
    faster than a rank-4 one, so `init` of the conv models stays quick (docs/log.md)."""
    flat = (int(np.prod(shape[:-1])), int(shape[-1]))
    return nn.initializers.lecun_normal()(key, flat, dtype).reshape(shape)


@functools.partial(jax.jit, static_argnums=0)
def jit_init(model, key):
    """`model._init_params(key)` compiled once per (hashable, frozen) model: one XLA program for the
    whole initialisation instead of one dispatch per random draw."""
    return model._init_params(key)


class PureModel:
    """Base of the model classes: `init(key)` checks the typed key and runs the subclass's
    `_init_params(key)` as one compiled program."""

    def init(self, key):
        """A fresh parameter pytree (jitted; typed key)."""
        require_key(key, f"{type(self).__name__}.init")
        return jit_init(self, key)
