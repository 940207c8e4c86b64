"""The ray-cast camera (mindjax.sim.camera): agreement with stock MuJoCo, the pinhole rays,
frame shapes, poses outside the house, room appearance, config validation, batching.

Stock MuJoCo is the reference: the same rays (`camera_rays`) are cast with
`mujoco.mj_multiRay` into `House.to_mjcf()`, and the camera must return the same
depth (within 1 mm on at least 99.9% of the pixels) and the same segmentation on
every pixel that is not on an edge of MuJoCo's segmentation.

One allowance: parts of one object may share a face (a bookshelf's side panel and
its back panel end in the same plane). A ray that meets such a face meets both
boxes at the same distance, and which of the two is "first" is decided by the
last digit of the coordinates (the MJCF carries 6 significant digits, the arrays
float32). Such a pixel counts as agreeing when MuJoCo's hit point lies on the
surface of the box the camera reports and the depths agree; they are counted and
must stay rare.

Every renderer is jitted once per (config, batch size) and cached for the module.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mindjax.scenes import DEFAULT_MAX_BOXES
from mindjax.scenes.catalogue import ROOM_STYLES
from mindjax.scenes.generator import generate_house
from mindjax.sim.camera import (
    CEILING_RGB, SEG_CEILING, SEG_FLOOR, SEG_VOID, VOID_RGB, CameraConfig, camera_rays, render,
)

MAX_BOXES = DEFAULT_MAX_BOXES  # the physics template's box budget (PhysicsConfig.max_boxes)
DEPTH_TOL = 1e-3  # m
DEPTH_FRACTION = 0.999  # of the pixels where MuJoCo hits, at least this many within DEPTH_TOL
SURFACE_TOL = 2e-4  # m: a point this close to a box face lies on it (MJCF 6 digits vs float32)
TIE_FRACTION = 0.01  # coincident-face pixels allowed, as a fraction of all pixels compared

N_AGREE_HOUSES = 24  # distinct houses for the acceptance test at 64x64 ...
POSES_PER_HOUSE = 2  # ... each seen from this many random free poses
BATCH = N_AGREE_HOUSES * POSES_PER_HOUSE  # every 64x64 batch has this size: one compile


# ---------------------------------------------------------------------------
# Helpers: houses, poses, cached renderers, the MuJoCo reference
# ---------------------------------------------------------------------------


@functools.lru_cache(maxsize=256)
def _house(seed):
    return generate_house(int(seed))


@functools.cache
def _scene(seed):
    return _house(seed).to_arrays(MAX_BOXES)


def _stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


@functools.cache
def _batched_renderer(config):
    return jax.jit(jax.vmap(lambda s, p: render(s, p, config)))


@functools.cache
def _renderer(config):
    return jax.jit(lambda s, p: render(s, p, config))


@functools.cache
def _rays(config):
    return jax.jit(lambda p: camera_rays(p, config))


@functools.cache
def _batched_rays(config):
    return jax.jit(jax.vmap(lambda p: camera_rays(p, config)))


def _free_poses(house, rng, n, yaws=None):
    """n poses (x, y, yaw) at the centres of random free cells of the house's navigation grid."""
    free, origin = house.nav_grid()
    cells = np.argwhere(free)
    ij = cells[rng.choice(len(cells), n, replace=False)]
    xy = np.asarray(origin) + (ij + 0.5) * house.config.cell_size
    yaw = rng.uniform(-np.pi, np.pi, n) if yaws is None else np.asarray(yaws, float)
    return np.column_stack([xy, yaw]).astype(np.float32)


def _render_batch(config, seeds, poses):
    """Frames (as NumPy) of houses[seeds[k]] seen from poses[k], plus the rays used."""
    scenes = _stack([_scene(s) for s in seeds])
    poses = jnp.asarray(np.asarray(poses, np.float32))
    frames = jax.device_get(_batched_renderer(config)(scenes, poses))
    origins, dirs = jax.device_get(_batched_rays(config)(poses))
    return frames, np.asarray(origins), np.asarray(dirs)


class _Mujoco:
    """Stock MuJoCo on House.to_mjcf(): mj_multiRay with geom ids mapped to segmentation codes."""

    def __init__(self, house):
        self.model = mujoco.MjModel.from_xml_string(house.to_mjcf())
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        lut = np.full(self.model.ngeom + 1, SEG_VOID, np.int32)  # lut[-1]: geom id -1, no hit
        for g in range(self.model.ngeom):
            lut[g] = _seg_code(mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, g))
        self.lut = lut

    def cast(self, origin, dirs):
        """(segmentation (H, W) int32, depth (H, W) float64, 0 where nothing is hit)."""
        h, w, _ = dirs.shape
        n = h * w
        geomid = np.empty(n, np.int32)
        dist = np.empty(n, np.float64)
        mujoco.mj_multiRay(
            self.model, self.data, np.asarray(origin, np.float64), np.asarray(dirs, np.float64).ravel(),
            None, 1, -1, geomid, dist, None, n, 1e6,
        )
        seg = self.lut[geomid].reshape(h, w)
        depth = np.where(geomid >= 0, dist, 0.0).reshape(h, w)
        return seg, depth


def _seg_code(geom_name):
    """box_<i> -> i, floor -> SEG_FLOOR, ceiling -> SEG_CEILING."""
    if geom_name == "floor":
        return SEG_FLOOR
    if geom_name == "ceiling":
        return SEG_CEILING
    assert geom_name.startswith("box_"), geom_name
    return int(geom_name[4:])


@functools.lru_cache(maxsize=256)
def _mujoco(seed):
    return _Mujoco(_house(seed))


def _edges(seg):
    """Pixels whose 3x3 neighbourhood (inside the image) is not uniform."""
    pad = np.pad(seg, 1, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, (3, 3))
    return np.any(win != seg[..., None, None], axis=(-2, -1))


def _on_box_surface(house, box, p, tol=SURFACE_TOL):
    """Do the points p (N, 3) lie on the surface of boxes box (N,) of the house?"""
    lo = house.box_center[box] - house.box_half[box]
    hi = house.box_center[box] + house.box_half[box]
    inside = np.all((p >= lo - tol) & (p <= hi + tol), axis=-1)
    on_face = np.any((np.abs(p - lo) <= tol) | (np.abs(p - hi) <= tol), axis=-1)
    return inside & on_face


def _compare(seeds, frames, origins, dirs):
    """Camera vs mj_multiRay over a batch; returns counts, raises nothing."""
    out = dict(pixels=0, hits=0, depth_ok=0, max_err=0.0, seg_bad=0, ties=0, void_bad=0, bad_frames=[])
    for k, seed in enumerate(seeds):
        ref_seg, ref_depth = _mujoco(seed).cast(origins[k], dirs[k])
        seg, depth = frames.segmentation[k], frames.depth[k]
        hit = ref_seg != SEG_VOID
        err = np.abs(depth.astype(np.float64) - ref_depth)
        ok = hit & (seg != SEG_VOID) & (err <= DEPTH_TOL)
        out["pixels"] += seg.size
        out["hits"] += int(hit.sum())
        out["depth_ok"] += int(ok.sum())
        if np.any(hit & (seg != SEG_VOID)):
            out["max_err"] = max(out["max_err"], float(err[hit & (seg != SEG_VOID)].max()))
        out["void_bad"] += int(np.sum(~hit & (depth != 0.0)))
        differ = (seg != ref_seg) & ~_edges(ref_seg)
        # coincident faces: MuJoCo's hit point lies on the face of the box the camera reports
        both_boxes = differ & (seg >= 0) & (ref_seg >= 0) & (err <= DEPTH_TOL)
        rows, cols = np.nonzero(both_boxes)
        p = origins[k] + ref_depth[rows, cols, None] * dirs[k][rows, cols]
        tie = np.zeros_like(differ)
        tie[rows, cols] = _on_box_surface(_house(seed), seg[rows, cols], p)
        out["ties"] += int(tie.sum())
        bad = int(np.sum(differ & ~tie))
        out["seg_bad"] += bad
        if bad:
            out["bad_frames"].append((int(seed), k, bad))
    return out


def _assert_agrees(report, tie_fraction=TIE_FRACTION):
    assert report["seg_bad"] == 0, f"segmentation differs from MuJoCo off edges: {report}"
    assert report["depth_ok"] >= DEPTH_FRACTION * report["hits"], f"depth disagrees with MuJoCo: {report}"
    assert report["void_bad"] == 0, f"depth must be 0 where MuJoCo hits nothing: {report}"
    assert report["ties"] <= tie_fraction * report["pixels"], f"too many coincident-face pixels: {report}"


# ---------------------------------------------------------------------------
# Agreement with stock MuJoCo (the acceptance test)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def agreement_64():
    """24 distinct random houses x 2 random free poses, 64x64 (the default camera)."""
    rng = np.random.default_rng(20190601)
    house_seeds = rng.choice(100_000, N_AGREE_HOUSES, replace=False)
    seeds, poses = [], []
    for s in house_seeds:
        seeds += [int(s)] * POSES_PER_HOUSE
        poses.append(_free_poses(_house(s), rng, POSES_PER_HOUSE))
    poses = np.concatenate(poses)
    frames, origins, dirs = _render_batch(CameraConfig(), seeds, poses)
    return seeds, poses, frames, origins, dirs


def test_agrees_with_mujoco_on_random_houses(agreement_64):
    seeds, poses, frames, origins, dirs = agreement_64
    assert len(set(seeds)) >= 20
    report = _compare(seeds, frames, origins, dirs)
    _assert_agrees(report)
    assert report["hits"] == report["pixels"]  # inside a closed house every ray hits something
    assert report["max_err"] < 1e-3


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), data=st.data())
def test_agrees_with_mujoco_anywhere_in_free_space(seed, data):
    """Any house, any point of a free cell (not only its centre), any yaw."""
    house = _house(seed)
    free, origin = house.nav_grid()
    cells = np.argwhere(free)
    i, j = cells[data.draw(st.integers(0, len(cells) - 1), label="cell")]
    jitter = st.floats(-0.45, 0.45)  # cells: the point stays well clear of every box
    x = origin[0] + (i + 0.5 + data.draw(jitter, label="dx")) * house.config.cell_size
    y = origin[1] + (j + 0.5 + data.draw(jitter, label="dy")) * house.config.cell_size
    pose = jnp.array([x, y, data.draw(st.floats(-np.pi, np.pi), label="yaw")], jnp.float32)
    cfg = CameraConfig()
    frames = jax.device_get(jax.tree.map(lambda a: a[None], _renderer(cfg)(house.to_arrays(MAX_BOXES), pose)))
    origin_, dirs = jax.device_get(_rays(cfg)(pose))
    # one frame may be a close-up of a coincident face, so the tie budget is per frame here
    _assert_agrees(_compare([seed], frames, origin_[None], dirs[None]), tie_fraction=0.25)


def test_agrees_with_mujoco_at_224():
    rng = np.random.default_rng(224)
    seeds = [3, 17, 42]
    poses = np.concatenate([_free_poses(_house(s), rng, 1) for s in seeds])
    cfg = CameraConfig(width=224, height=224)
    frames, origins, dirs = _render_batch(cfg, seeds, poses)
    _assert_agrees(_compare(seeds, frames, origins, dirs))


@pytest.mark.parametrize("cfg", [
    CameraConfig(width=80, height=48, fov=90.0),
    # odd sizes: the middle row is exactly horizontal and, at the axis-aligned yaws below, the middle
    # column runs exactly along x or y (the slab tests' zero-component paths); rays that graze a face
    # or corner in its own plane may go either way, so they only count against the 0.1% depth budget
    CameraConfig(width=49, height=81, fov=90.0, eye_height=1.5),
], ids=["80x48_fov90", "49x81_fov90_axis_aligned"])
def test_agrees_with_mujoco_non_square_and_fov(cfg):
    rng = np.random.default_rng(cfg.width)
    seeds = [5, 11, 23, 31]
    yaws = [0.0, np.pi / 2, np.pi, -np.pi / 2] if cfg.width % 2 else None
    seeds_b, poses = [], []
    for s in seeds:
        p = _free_poses(_house(s), rng, 4, yaws)
        seeds_b += [s] * len(p)
        poses.append(p)
    frames, origins, dirs = _render_batch(cfg, seeds_b, np.concatenate(poses))
    assert frames.rgb.shape == (16, cfg.height, cfg.width, 3)
    _assert_agrees(_compare(seeds_b, frames, origins, dirs))


# ---------------------------------------------------------------------------
# Boxes per round (CameraConfig.candidates): speed only
# ---------------------------------------------------------------------------


def test_one_candidate_per_round_still_agrees_with_mujoco():
    """Each round tests K boxes of every column, and rounds go on until no box left could be hit first,
    so K changes only the speed: with K = 1 nearly every column needs several rounds, and the frames
    still agree with MuJoCo. (Rays that pass the walls, from outside or above the house, take in the
    boxes behind them: the tests of those poses cover that.)"""
    rng = np.random.default_rng(1)
    seeds = [3, 17, 42, 5]
    poses = np.concatenate([_free_poses(_house(s), rng, 2) for s in seeds])
    seeds_b = [s for s in seeds for _ in range(2)]
    frames, origins, dirs = _render_batch(CameraConfig(width=48, height=32, candidates=1), seeds_b, poses)
    report = _compare(seeds_b, frames, origins, dirs)
    _assert_agrees(report)
    assert report["hits"] == report["pixels"] and report["max_err"] < 1e-3


# ---------------------------------------------------------------------------
# camera_rays: the pinhole model
# ---------------------------------------------------------------------------


def _pinhole_uv(config):
    t = math.tan(math.radians(config.fov) / 2)
    u = (2 * (np.arange(config.width) + 0.5) / config.width - 1) * t
    v = (1 - 2 * (np.arange(config.height) + 0.5) / config.height) * t * config.height / config.width
    return u, v


RAY_CONFIGS = [CameraConfig(), CameraConfig(width=63, height=41, fov=100.0, eye_height=0.8)]


@settings(max_examples=30, deadline=None)
@given(
    x=st.floats(-20, 20), y=st.floats(-20, 20), yaw=st.floats(-4 * np.pi, 4 * np.pi),
    which=st.sampled_from(range(len(RAY_CONFIGS))),
)
def test_camera_rays_pinhole(x, y, yaw, which):
    cfg = RAY_CONFIGS[which]
    origin, dirs = jax.device_get(_rays(cfg)(jnp.array([x, y, yaw], jnp.float32)))
    assert origin.shape == (3,) and dirs.shape == (cfg.height, cfg.width, 3)
    assert origin.dtype == np.float32 and dirs.dtype == np.float32
    np.testing.assert_allclose(origin, [x, y, cfg.eye_height], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0, atol=1e-6)

    yaw32 = float(np.float32(yaw))
    fwd = np.array([math.cos(yaw32), math.sin(yaw32), 0.0])
    right = np.array([math.sin(yaw32), -math.cos(yaw32), 0.0])  # fwd turned -90 degrees
    up = np.array([0.0, 0.0, 1.0])
    depth = dirs @ fwd
    assert np.all(depth > 0)  # every ray looks forwards
    # each pixel sits where the pinhole model puts it on the image plane at focal distance 1
    u, v = _pinhole_uv(cfg)
    np.testing.assert_allclose((dirs @ right) / depth, np.broadcast_to(u[None], depth.shape), atol=1e-5)
    np.testing.assert_allclose((dirs @ up) / depth, np.broadcast_to(v[:, None], depth.shape), atol=1e-5)

    # centre column / row: along the yaw (exactly for odd sizes, symmetric about it for even ones)
    h, w = cfg.height, cfg.width
    centre = dirs[h // 2, w // 2] if (h % 2 and w % 2) else dirs[(h - 1) // 2: h // 2 + 1, (w - 1) // 2: w // 2 + 1].mean((0, 1))
    np.testing.assert_allclose(centre / np.linalg.norm(centre), fwd, atol=1e-5)
    # column 0 is on the left (counter-clockwise of the yaw), row 0 at the top
    assert np.all(np.cross(fwd, dirs[:, 0])[:, 2] > 0) and np.all(np.cross(fwd, dirs[:, -1])[:, 2] < 0)
    assert np.all(dirs[0, :, 2] > 0) and np.all(dirs[-1, :, 2] < 0)

    # horizontal field of view: the outermost pixel centres span 2 atan(tan(fov/2) (W-1)/W) ...
    hl = dirs[h // 2, 0, :2] / np.linalg.norm(dirs[h // 2, 0, :2])
    hr = dirs[h // 2, -1, :2] / np.linalg.norm(dirs[h // 2, -1, :2])
    span = math.acos(np.clip(hl @ hr, -1, 1))
    t = math.tan(math.radians(cfg.fov) / 2)
    np.testing.assert_allclose(span, 2 * math.atan(t * (w - 1) / w), atol=2e-5)
    # ... so the image edges (half a pixel further out) span exactly the configured fov
    np.testing.assert_allclose(math.degrees(2 * math.atan(math.tan(span / 2) * w / (w - 1))), cfg.fov, atol=5e-3)
    # square pixels: the vertical extent follows from the aspect ratio
    np.testing.assert_allclose(v[0] - v[-1], (u[-1] - u[0]) * (h - 1) / (w - 1), rtol=1e-9)


# ---------------------------------------------------------------------------
# Frames: shapes, dtypes, ranges
# ---------------------------------------------------------------------------


@functools.cache
def _open_pose(seed):
    """A free pose of the house from which the default camera sees both floor and ceiling."""
    rng = np.random.default_rng(seed)
    for pose in _free_poses(_house(seed), rng, 50):
        seg = np.asarray(_renderer(CameraConfig())(_scene(seed), jnp.asarray(pose)).segmentation)
        if np.mean(seg == SEG_FLOOR) > 0.1 and np.mean(seg == SEG_CEILING) > 0.1:
            return pose
    raise AssertionError(f"no open view in house {seed}")


@pytest.mark.parametrize("size", [64, 128, 224])
def test_frame_shapes_and_dtypes(size):
    cfg = CameraConfig(width=size, height=size)
    h = _house(7)
    pose = _open_pose(7)
    frame = jax.device_get(_renderer(cfg)(_scene(7), jnp.asarray(pose)))
    assert frame.rgb.shape == (size, size, 3) and frame.rgb.dtype == np.float32
    assert frame.depth.shape == (size, size) and frame.depth.dtype == np.float32
    assert frame.segmentation.shape == (size, size) and frame.segmentation.dtype == np.int32
    assert np.all(np.isfinite(frame.rgb)) and np.all((frame.rgb >= 0) & (frame.rgb <= 1))
    assert np.all(np.isfinite(frame.depth)) and np.all(frame.depth > 0)  # closed house: every ray hits
    seg = frame.segmentation
    assert np.all(((seg >= 0) & (seg < h.n_boxes)) | (seg == SEG_FLOOR) | (seg == SEG_CEILING))
    assert np.any(seg == SEG_FLOOR) and np.any(seg == SEG_CEILING)
    # the ceiling is plain: its colour, dimmed by fog only
    ceiling = seg == SEG_CEILING
    unfogged = frame.rgb[ceiling] * (1 + cfg.fog * frame.depth[ceiling, None])
    np.testing.assert_allclose(unfogged, np.broadcast_to(CEILING_RGB, unfogged.shape), rtol=1e-5)


def test_default_config_is_64x64():
    cfg = CameraConfig()
    assert (cfg.width, cfg.height) == (64, 64) and cfg.shape == (64, 64)


# ---------------------------------------------------------------------------
# Poses outside the house
# ---------------------------------------------------------------------------


def test_pose_outside_the_house_looking_at_it():
    seed = 7
    house, scene = _house(seed), _scene(seed)
    cfg = CameraConfig()
    yc = house.size[1] / 2
    pose = jnp.array([-50.0, yc, 0.0], jnp.float32)
    frame = jax.device_get(_renderer(cfg)(scene, pose))
    origin, dirs = jax.device_get(_rays(cfg)(pose))
    seg, depth, rgb = frame.segmentation, frame.depth, frame.rgb
    assert np.all(np.isfinite(rgb)) and np.all((rgb >= 0) & (rgb <= 1))
    assert np.all(np.isfinite(depth)) and np.all(depth >= 0)
    void = seg == SEG_VOID
    assert np.any(void) and np.any(~void)  # the house is in view, and the sky around it
    np.testing.assert_array_equal(rgb[void], np.broadcast_to(np.float32(VOID_RGB), rgb[void].shape))
    assert np.all(depth[void] == 0)
    # everything hit is the outside face of the outer wall x = 0 (floor and ceiling are only inside)
    assert np.all(seg[~void] >= 0)
    boxes = seg[~void]
    assert np.all(house.box_is_wall[boxes])
    p = origin + depth[~void, None] * dirs[~void]
    np.testing.assert_allclose(p[:, 0], house.bounds[0], atol=1e-3)
    # MuJoCo agrees on every wall pixel off the edges; where the camera sees the void it sees nothing,
    # or the sides of its floor / ceiling slabs (the camera's floor and ceiling are planes in the house)
    ref_seg, ref_depth = _mujoco(seed).cast(origin, dirs)
    inner = ~_edges(ref_seg)
    np.testing.assert_array_equal(seg[~void & inner], ref_seg[~void & inner])
    np.testing.assert_allclose(depth[~void & inner], ref_depth[~void & inner], atol=DEPTH_TOL)
    assert np.all(np.isin(ref_seg[void & inner], [SEG_VOID, SEG_FLOOR, SEG_CEILING]))


@pytest.mark.parametrize("pose", [(-50.0, 4.0, np.pi), (300.0, -200.0, 0.3), (5.0, 5000.0, np.pi / 2)])
def test_pose_far_away_looking_away_is_all_void(pose):
    frame = jax.device_get(_renderer(CameraConfig())(_scene(7), jnp.asarray(pose, jnp.float32)))
    assert np.all(frame.segmentation == SEG_VOID)
    assert np.all(frame.depth == 0)
    np.testing.assert_array_equal(frame.rgb, np.broadcast_to(np.float32(VOID_RGB), frame.rgb.shape))


# ---------------------------------------------------------------------------
# Appearance: each room type has its own floor and walls
# ---------------------------------------------------------------------------


def _chroma(rgb):
    return rgb / np.sum(rgb, axis=-1, keepdims=True)


def _room_index(house, xy):
    """Index of the room holding each point xy (N, 2) by House.room_at's rule (first rect, half-open); -1 outside."""
    rect = np.array([r.rect for r in house.rooms])  # (R, 4)
    x, y = xy[:, :1], xy[:, 1:2]
    inside = (x >= rect[:, 0]) & (x < rect[:, 2]) & (y >= rect[:, 1]) & (y < rect[:, 3])
    return np.where(inside.any(-1), inside.argmax(-1), -1)


def _near_room_edge(house, xy, tol=0.01):
    rect = np.array([r.rect for r in house.rooms])
    xs, ys = np.concatenate([rect[:, 0], rect[:, 2]]), np.concatenate([rect[:, 1], rect[:, 3]])
    return (np.abs(xy[:, :1] - xs).min(-1) < tol) | (np.abs(xy[:, 1:2] - ys).min(-1) < tol)


def _style_rgb(house, room, attr):
    return np.array([getattr(ROOM_STYLES[house.rooms[r].type], attr) for r in room]).reshape(-1, 3)


@pytest.fixture(scope="module")
def room_frames():
    """BATCH frames of houses with many rooms, from random free poses (one compile, as agreement_64)."""
    rng = np.random.default_rng(7)
    candidates = [s for s in range(60) if len(_house(s).rooms) >= 5][:6]
    per = BATCH // len(candidates)
    seeds, poses = [], []
    for s in candidates:
        seeds += [s] * per
        poses.append(_free_poses(_house(s), rng, per))
    frames, origins, dirs = _render_batch(CameraConfig(), seeds, np.concatenate(poses))
    return seeds, frames, origins, dirs


def test_floor_colour_tells_the_room_type(room_frames):
    """Every floor pixel is its room type's floor colour (times pattern and fog), and types differ."""
    seeds, frames, origins, dirs = room_frames
    fog = CameraConfig().fog
    seen: dict[str, list[np.ndarray]] = {}
    for k, seed in enumerate(seeds):
        house = _house(seed)
        floor = frames.segmentation[k] == SEG_FLOOR
        p = origins[k] + frames.depth[k][floor, None] * dirs[k][floor]
        np.testing.assert_allclose(p[:, 2], 0.0, atol=1e-4)
        unfogged = frames.rgb[k][floor] * (1 + fog * frames.depth[k][floor, None])
        keep = ~_near_room_edge(house, p[:, :2])
        room = _room_index(house, p[keep, :2])
        assert np.all(room >= 0), f"house {seed}: visible floor outside every room"
        np.testing.assert_allclose(_chroma(unfogged[keep]), _chroma(_style_rgb(house, room, "floor_rgb")), atol=2e-3,
                                   err_msg=f"house {seed}: floor colour is not the room type's")
        for r, c in zip(room, unfogged[keep]):
            seen.setdefault(house.rooms[r].type, []).append(c)
    assert len(seen) >= 4, sorted(seen)
    means = {t: np.mean(_chroma(np.array(v)), axis=0) for t, v in seen.items()}
    types = sorted(means)
    for i, a in enumerate(types):
        for b in types[i + 1:]:
            assert np.abs(means[a] - means[b]).max() > 5e-3, (a, b, means[a], means[b])


def test_walls_take_the_colour_of_the_room_they_face(room_frames):
    seeds, frames, origins, dirs = room_frames
    checked = 0
    for k, seed in enumerate(seeds):
        house = _house(seed)
        seg = frames.segmentation[k]
        wall = (seg >= 0) & house.box_is_wall[np.clip(seg, 0, None)]
        d = dirs[k][wall]
        dxy = np.linalg.norm(d[:, :2], axis=-1, keepdims=True)
        hd = d[:, :2] / dxy
        hit = origins[k][:2] + frames.depth[k][wall, None] * dxy * hd  # horizontal position of the hit
        # the room in front of the hit (the camera looks 8 cm back along the ray); skip where it is ambiguous
        before = np.stack([_room_index(house, hit - b * hd) for b in (0.07, 0.08, 0.09)])
        keep = np.all(before == before[0], axis=0) & (before[0] >= 0)
        room = before[0, keep]
        np.testing.assert_allclose(_chroma(frames.rgb[k][wall][keep]), _chroma(_style_rgb(house, room, "wall_rgb")),
                                   atol=2e-3, err_msg=f"house {seed}: wall colour is not the facing room type's")
        checked += int(keep.sum())
    assert checked > 10_000


# ---------------------------------------------------------------------------
# CameraConfig validation
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("field, value", [
    ("width", 0), ("width", -3), ("width", 64.0), ("height", -1), ("height", 0), ("candidates", 0),
    ("fov", 0), ("fov", 180), ("fov", -5), ("fov", 270.0), ("fov", float("nan")),
    ("eye_height", 0.0), ("eye_height", -1.2), ("fog", -0.1),
])
def test_camera_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=rf"CameraConfig\.{field}\b"):
        CameraConfig(**{field: value})


def test_camera_config_accepts_edges():
    CameraConfig(width=1, height=1, fov=0.5, fog=0.0)
    CameraConfig(fov=179.0, eye_height=0.01)


# ---------------------------------------------------------------------------
# Batching: jit + vmap over different houses = one by one; padding is invisible
# ---------------------------------------------------------------------------


def test_vmap_over_houses_matches_one_by_one(agreement_64):
    seeds, poses, frames, _, _ = agreement_64
    assert len(set(seeds[:8])) == 4  # the batch mixes different houses
    one = _renderer(CameraConfig())
    for k in range(8):
        f = jax.device_get(one(_scene(seeds[k]), jnp.asarray(poses[k])))
        np.testing.assert_array_equal(f.segmentation, frames.segmentation[k])
        np.testing.assert_allclose(f.depth, frames.depth[k], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(f.rgb, frames.rgb[k], rtol=1e-5, atol=1e-6)


def test_padding_boxes_are_invisible(agreement_64):
    seeds, poses, frames, _, _ = agreement_64
    cfg = CameraConfig()
    k = 0
    house = _house(seeds[k])
    tight = house.to_arrays(house.n_boxes + 1)  # one padding box instead of ~90
    f = jax.device_get(_renderer(cfg)(tight, jnp.asarray(poses[k])))
    np.testing.assert_array_equal(f.segmentation, frames.segmentation[k])
    np.testing.assert_allclose(f.depth, frames.depth[k], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(f.rgb, frames.rgb[k], rtol=1e-5, atol=1e-6)


def test_eye_above_the_ceiling_sees_nothing_behind_it():
    """A camera above the house (eye_height over the wall height) meets the ceiling only in front of it."""
    seed = 7
    house, scene = _house(seed), _scene(seed)
    cfg = CameraConfig(eye_height=4.0)
    pose = jnp.array([house.size[0] / 2, house.size[1] / 2, 0.4], jnp.float32)  # above the middle of the house
    frame = jax.device_get(_renderer(cfg)(scene, pose))
    origin, dirs = jax.device_get(_rays(cfg)(pose))
    seg, depth = frame.segmentation, frame.depth
    assert np.all(np.isfinite(depth)) and np.all(depth >= 0)
    assert np.all(np.isfinite(frame.rgb)) and np.all((frame.rgb >= 0) & (frame.rgb <= 1))
    up = dirs[..., 2] > 0
    assert np.all(seg[up] == SEG_VOID)  # nothing above the camera
    # looking down it sees the top of the house: the ceiling, or the tops of the walls in its plane
    assert not np.any(seg == SEG_FLOOR)
    hit = seg != SEG_VOID
    assert np.any(seg == SEG_CEILING)
    p = origin + depth[hit, None] * dirs[hit]
    np.testing.assert_allclose(p[:, 2], house.config.wall_height, atol=1e-4)
    assert np.all((seg[hit] == SEG_CEILING) | house.box_is_wall[np.clip(seg[hit], 0, None)])
