"""The image encoder of the navigator, the QA model and the planned reward: a CNN pretrained
multi-task (EmbodiedQA), then frozen.

Encoder: 4 stride-2 convolutions (kernel 4, ReLU) to a (S/16, S/16, C) map. The *features* it
hands on are that map, flattened (`PerceptionConfig.feature_dim` = (S/16)^2 * channels[-1]; the
positions stay in row-major order, `feature_positions` of them, `feature_channels` each). Every
model that reads them owns its trainable projection (EmbodiedQA: the frozen CNN returns its conv
map, each model has its own fc layer), so no downstream input passes through a layer that nothing
trained. Three decoders read the same map during pretraining — RGB reconstruction, depth and the
semantic class of every pixel — each a stack of 4 stride-2 transposed convolutions (sub-pixel form
by default, `upsample="transpose"` for `nn.ConvTranspose`; see mindjax.models.vae). The camera
gives depth and segmentation for free (`mindjax.sim.camera.Frame`).

Input: the RGB frame (3 channels, the paper's), or with `PerceptionConfig.depth_input` the RGB
frame plus the camera's depth as a 4th channel, depth / depth_scale clipped to [0, 1]. `observation`
is the one function that builds it from a frame's rgb and depth; the agent (`Agent.view`), the
pretraining loss and every stage that encodes frames go through it. The reconstruction targets are
the same either way (rgb, depth, semantics).

Semantic classes (`SEMANTIC_CLASSES`, per pixel), EmbodiedQA's per-object-class segmentation:

    0 void          the ray leaves the house (segmentation SEG_VOID = -3), or a padding box
    1 floor         SEG_FLOOR = -1
    2 ceiling       SEG_CEILING = -2
    3 wall          wall boxes that stand on the floor (box_object == -1)
    4 door_frame    the lintel over a doorway (a wall box that does not reach the floor)
    5 ..            one class per catalogue kind (mindjax.scenes.catalogue.OBJECT_NAMES, 66)

`box_classes(house, max_boxes)` gives each box's class (NumPy, once per house);
`semantic_labels(segmentation, box_class)` maps a Frame's segmentation to classes inside jit.

Loss (batch means): rgb = per-pixel squared error summed over channels and averaged over pixels;
depth = squared error of depth / depth_scale averaged over pixels; semantic = per-pixel
cross-entropy; total = weighted sum.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from mindjax import checks
from mindjax.models import _common as C
from mindjax.scenes.catalogue import KIND_INDEX, OBJECT_NAMES

SEMANTIC_CLASSES = ("void", "floor", "ceiling", "wall", "door_frame") + tuple(OBJECT_NAMES)
CLASS_VOID, CLASS_FLOOR, CLASS_CEILING, CLASS_WALL, CLASS_DOOR_FRAME = range(5)
FIRST_KIND_CLASS = 5
NUM_SEMANTIC_CLASSES = len(SEMANTIC_CLASSES)


def box_classes(house, max_boxes: int) -> np.ndarray:
    """(max_boxes,) int32 semantic class of each box of `house` (padding boxes: void)."""
    n = len(house.box_object)
    if n > max_boxes:
        raise ValueError(f"box_classes: the house has {n} boxes, more than max_boxes={max_boxes}")
    out = np.full(max_boxes, CLASS_VOID, np.int32)
    kind_class = [FIRST_KIND_CLASS + KIND_INDEX[o.kind] for o in house.objects]
    bottom = np.asarray(house.box_center)[:, 2] - np.asarray(house.box_half)[:, 2]
    for i, o in enumerate(np.asarray(house.box_object)):
        if o >= 0:
            out[i] = kind_class[o]
        else:
            out[i] = CLASS_DOOR_FRAME if bottom[i] > 1e-3 else CLASS_WALL
    return out


def semantic_labels(segmentation, box_class):
    """Camera segmentation (..., H, W) int32 (box index, or -1 floor, -2 ceiling, -3 void) and
    box_class (B,) -> semantic class ids (..., H, W) int32 (see SEMANTIC_CLASSES)."""
    seg = jnp.asarray(segmentation, jnp.int32)
    box_class = jnp.asarray(box_class, jnp.int32)
    from_box = box_class[jnp.clip(seg, 0, box_class.shape[-1] - 1)]
    neg = jnp.where(seg == -1, CLASS_FLOOR, jnp.where(seg == -2, CLASS_CEILING, CLASS_VOID))
    return jnp.where(seg >= 0, from_box, neg).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class PerceptionConfig:
    image_size: int = 64  # a multiple of 16; 224 works
    channels: tuple[int, ...] = (32, 64, 128, 128)  # the 4 encoder convolutions
    kernel: int = 4
    upsample: str = "subpixel"  # decoders' stride-2 transposed convolutions (see mindjax.models.vae)
    num_classes: int = NUM_SEMANTIC_CLASSES
    depth_scale: float = 10.0  # m; depth targets are depth / depth_scale
    rgb_weight: float = 1.0
    depth_weight: float = 1.0
    semantic_weight: float = 1.0
    depth_input: bool = False  # the CNN reads depth / depth_scale as a 4th input channel (`observation`)

    def __post_init__(self):
        checks.positive_int(self, "image_size", "kernel", "num_classes")
        checks.positive_ints(self, "channels", exact_len=4)
        if self.image_size % 16:
            checks.bad(self, "image_size", "must be a multiple of 16 (4 stride-2 convolutions)")
        checks.number(self, "depth_scale")
        checks.one_of(self, "upsample", C.UPSAMPLE_MODES)
        checks.boolean(self, "depth_input")
        for f in ("rgb_weight", "depth_weight", "semantic_weight"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
                checks.bad(self, f, "must be a number >= 0")

    @property
    def input_channels(self) -> int:
        """Channels of the CNN's input: RGB, and depth with `depth_input`."""
        return 4 if self.depth_input else 3

    @property
    def feature_positions(self) -> int:
        """Cells of the encoder's output map, (image_size / 16)^2."""
        return (self.image_size // 16) ** 2

    @property
    def feature_channels(self) -> int:
        return self.channels[-1]

    @property
    def feature_dim(self) -> int:
        """Length of the flattened feature map the downstream models read."""
        return self.feature_positions * self.feature_channels


def observation(rgb, depth, config: PerceptionConfig):
    """What the CNN reads of a frame: rgb (..., S, S, 3) in [0, 1] and, with `config.depth_input`,
    depth (..., S, S) metres as a 4th channel, depth / depth_scale clipped to [0, 1] (the scale of
    the other channels; beyond depth_scale the agent sees "far") -> (..., S, S, input_channels)."""
    rgb = jnp.asarray(rgb, jnp.float32)
    if not config.depth_input:
        return rgb
    d = jnp.clip(jnp.asarray(depth, jnp.float32) / config.depth_scale, 0.0, 1.0)
    return jnp.concatenate([rgb, d[..., None]], axis=-1)


class _Decoder(nn.Module):
    channels: tuple[int, ...]  # 4 output channel counts, the last is the head's
    kernel: int
    upsample: str

    @nn.compact
    def __call__(self, x):
        for i, ch in enumerate(self.channels):
            x = C.UpConv2x(ch, self.kernel, self.upsample, name=f"up{i}")(x)
            if i < len(self.channels) - 1:
                x = nn.relu(x)
        return x


class _PerceptionModule(nn.Module):
    config: PerceptionConfig

    def setup(self):
        c = self.config
        self.enc = [C.DownConv2x(ch, c.kernel, name=f"enc_conv{i}") for i, ch in enumerate(c.channels)]
        up = tuple(reversed(c.channels[:-1]))
        self.rgb_dec = _Decoder(up + (3,), c.kernel, c.upsample, name="rgb")
        self.depth_dec = _Decoder(up + (1,), c.kernel, c.upsample, name="depth")
        self.sem_dec = _Decoder(up + (c.num_classes,), c.kernel, c.upsample, name="semantic")

    def encode_map(self, frames):
        x = frames
        for conv in self.enc:
            x = nn.relu(conv(x))
        return x

    def features(self, frames):
        x, lead = C.flatten_images(frames)
        x = self.encode_map(x)
        return C.unflatten(x.reshape((x.shape[0], -1)), lead)

    def predict(self, frames):
        x, lead = C.flatten_images(frames)
        z = self.encode_map(x)
        return {
            "features": C.unflatten(z.reshape((z.shape[0], -1)), lead),
            "rgb": C.unflatten(nn.sigmoid(self.rgb_dec(z)), lead),
            "depth": C.unflatten(self.depth_dec(z)[..., 0], lead),  # in units of depth_scale
            "semantic_logits": C.unflatten(self.sem_dec(z), lead),
        }

    def __call__(self, frames):
        return self.predict(frames)


@dataclasses.dataclass(frozen=True)
class PerceptionCNN(C.PureModel):
    config: PerceptionConfig = PerceptionConfig()

    @property
    def module(self) -> _PerceptionModule:
        return _PerceptionModule(self.config)

    def _init_params(self, key):
        c = self.config
        return self.module.init(key, jnp.zeros((1, c.image_size, c.image_size, c.input_channels), jnp.float32))["params"]

    def _check(self, where, obs):
        C.check_image(where, obs, self.config.image_size, "PerceptionConfig", channels=self.config.input_channels,
                      channels_field=f"depth_input={self.config.depth_input}")

    def features(self, params, obs):
        """obs (..., S, S, input_channels), as `observation` builds it -> the flattened encoder map
        (..., feature_dim) float32 (`feature_positions` cells of `feature_channels`, row-major)."""
        self._check("PerceptionCNN.features", obs)
        return self.module.apply({"params": params}, jnp.asarray(obs, jnp.float32), method=_PerceptionModule.features)

    def predict(self, params, obs):
        """{"features", "rgb" (..., S, S, 3), "depth" (..., S, S) metres, "semantic_logits" (..., S, S, K)}
        of obs (..., S, S, input_channels) (`observation`)."""
        self._check("PerceptionCNN.predict", obs)
        out = self.module.apply({"params": params}, jnp.asarray(obs, jnp.float32), method=_PerceptionModule.predict)
        return {**out, "depth": out["depth"] * self.config.depth_scale}

    def loss(self, params, frames, depth, labels):
        """(total, {"rgb", "depth", "semantic"}) for frames (..., S, S, 3) RGB, depth (..., S, S) metres and
        semantic class ids (..., S, S) (`semantic_labels`): the CNN reads `observation` of them and
        reconstructs all three."""
        c = self.config
        C.check_image("PerceptionCNN.loss", frames, c.image_size, "PerceptionConfig")
        obs = observation(frames, depth, c)
        out = self.module.apply({"params": params}, obs, method=_PerceptionModule.predict)
        rgb = jnp.mean(jnp.sum((out["rgb"] - frames) ** 2, axis=-1))
        dep = jnp.mean((out["depth"] - jnp.asarray(depth, jnp.float32) / c.depth_scale) ** 2)
        logp = jax.nn.log_softmax(out["semantic_logits"], axis=-1)
        sem = -jnp.mean(jnp.take_along_axis(logp, jnp.asarray(labels, jnp.int32)[..., None], axis=-1))
        total = c.rgb_weight * rgb + c.depth_weight * dep + c.semantic_weight * sem
        return total, {"rgb": rgb, "depth": dep, "semantic": sem}
