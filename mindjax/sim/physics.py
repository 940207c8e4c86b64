"""Agent physics in MuJoCo MJX.

One MJX model template serves every house: it holds `max_boxes` static box
geoms (plus floor and ceiling) and the agent, a body on planar joints (slide x,
slide y, hinge yaw) whose collider is a sphere at CONTACT_Z. A house enters the model through the
batched geom fields only (`house_model`), the way MJX domain randomisation
vmaps Model fields; so a batch of different houses shares one compiled step.

A primitive action is carried out by `substeps` calls of `mjx.step`; the
joint velocities are set to the action's rate, which falls linearly through
the action (`PhysicsConfig.speed_ramp`, `substep_shares`: 6.5, 5.75, 5, 4.25,
3.5 cm of a forward), so that the overlap made by the last substep, which no
contact solve of the action sees, stays within the collision skin: in free
space the agent moves exactly 0.25 m or turns exactly 9 degrees; against a
wall or furniture the contact constraint stops it.

Contacts: the house's boxes are visual geoms of the model (they never collide
themselves); before each action the `contact_slots` boxes nearest to the agent
(exact footprint distance, among boxes that reach into the agent's height) are
copied into as many collision slots. The agent moves at most `forward_m` in
one action, so only boxes within `forward_m + agent_radius` can be touched;
the slots hold far more than that. This keeps MJX's collision work to a few
sphere-box pairs instead of one per box, and, unlike MJX's bounding-sphere
culling (max_geom_pairs), never skips a small box beside a long wall.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mindjax.scenes.arrays import DEFAULT_MAX_BOXES, PARK_Z, SceneArrays
from mindjax.scenes.config import AGENT_RADIUS, AGENT_TOP, CONTACT_SKIN

from mindjax import checks
from mindjax.actions import FORWARD, NUM_ACTIONS, STOP, TURN_LEFT, TURN_RIGHT


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    max_boxes: int = DEFAULT_MAX_BOXES  # box slots of the shared template (houses are padded to this)
    forward_m: float = 0.25
    turn_deg: float = 9.0
    substeps: int = 5  # mjx.step calls per primitive action
    timestep: float = 0.02  # s per mjx.step
    agent_radius: float = AGENT_RADIUS  # m, the body
    contact_skin: float = CONTACT_SKIN  # m around the body in the collision sphere (see scenes.config)
    contact_slots: int = 8  # boxes nearest the agent that take part in contact each action
    # the commanded rate falls linearly through an action, from (1 + speed_ramp) to (1 - speed_ramp)
    # times its mean, so the last substep moves least (see `substep_shares`); 0: a constant rate
    speed_ramp: float = 0.3

    def __post_init__(self):
        checks.positive_int(self, "max_boxes", "substeps", "contact_slots")
        checks.number(self, "speed_ramp", "contact_skin", allow_zero=True)
        if not self.speed_ramp < 1:
            checks.bad(self, "speed_ramp", "must be in [0, 1)")
        checks.number(self, "forward_m", "turn_deg", "timestep", "agent_radius")

    @property
    def duration(self) -> float:
        return self.substeps * self.timestep

    @property
    def substep_shares(self) -> tuple[float, ...]:
        """The share of an action's move (and turn) made in each substep; they add up to 1.

        Why the rate falls: a substep integrates the velocity its contact solve allowed, and the
        overlap it creates is seen by the next substep's collision pass. The overlap the last substep
        creates is therefore seen by no solve of this action and stays in the pose the action ends
        in (the next action pushes it out). At a constant 5 cm per substep that overlap exceeds the
        4 cm skin, so the body ended up to 6-8 mm in a box (0.1936 m from a footprint at worst in
        benchmarks/soak.py, against the 0.198 m it must keep). With the default ramp the last substep
        moves 3.5 cm (within the skin), and an overlap made earlier is pushed out by the substeps
        still to come (about a quarter per substep at solref 0.04 s and a 0.02 s timestep), so
        every pose an action ends in keeps the body clear; in open floor the sum is unchanged."""
        n, r = self.substeps, self.speed_ramp
        if n == 1:
            return (1.0,)
        return tuple((1 + r * (1 - 2 * i / (n - 1))) / n for i in range(n))


# Height of the centre of the agent's collision sphere. Every box that reaches into the agent's
# height range [0, AGENT_TOP) is handed to the contact solver as a proxy spanning this height, so the
# sphere meets it on its equator: contact is then exactly the 2-D disc-against-footprint contact that
# the navigation grid assumes, whatever the box's real height. (MJX's capsule-box test misses contacts
# where a vertical capsule meets a vertical box edge, so the collider is a sphere.)
CONTACT_Z = 0.75


def template_mjcf(config: PhysicsConfig) -> str:
    """MJCF of the shared template: floor, ceiling, `max_boxes` parked boxes and the agent."""
    r = config.agent_radius + config.contact_skin
    boxes = "\n".join(
        f'    <geom name="box_{i}" type="box" pos="0 0 {PARK_Z}" size="0.01 0.01 0.01" contype="0" conaffinity="0"/>'
        for i in range(config.max_boxes)
    )
    slots = "\n".join(
        f'    <geom name="contact_{i}" type="box" pos="0 0 {PARK_Z}" size="0.01 0.01 0.01" contype="1" conaffinity="0" group="3"/>'
        for i in range(config.contact_slots)
    )
    return f"""<mujoco model="mindjax_template">
  <option timestep="{config.timestep}" gravity="0 0 0" integrator="Euler" cone="pyramidal" solver="Newton"
          iterations="4" ls_iterations="4">
    <flag eulerdamp="disable"/>
  </option>
  <asset><material name="plain" rgba="1 1 1 1"/></asset>
  <default><geom condim="1" material="plain" solref="0.04 1" solimp="0.99 0.999 0.001" margin="0"/></default>
  <worldbody>
    <geom name="floor" type="box" pos="0 0 -0.05" size="50 50 0.05" contype="0" conaffinity="0"/>
    <geom name="ceiling" type="box" pos="0 0 {PARK_Z}" size="50 50 0.05" contype="0" conaffinity="0"/>
{boxes}
{slots}
    <body name="agent">
      <joint name="x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="yaw" type="hinge" axis="0 0 1" damping="0"/>
      <geom name="agent" type="sphere" pos="0 0 {CONTACT_Z}" size="{r}" mass="30" contype="0" conaffinity="1"/>
    </body>
  </worldbody>
</mujoco>
"""


class Physics:
    """The shared MJX template and the pure functions that move the agent."""

    def __init__(self, config: PhysicsConfig = PhysicsConfig()):
        self.config = config
        self.mj_model = mujoco.MjModel.from_xml_string(template_mjcf(config))
        # concrete arrays even when the env is built inside a trace (mindjax.train.rl builds one in its
        # prepare): EQAEnv.transition's compiled programs are shared by equal envs, so its constants
        # must not be one trace's tracers
        with jax.ensure_compile_time_eval():
            self.model = mjx.put_model(self.mj_model)
        self.first_box = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "box_0")
        self.first_slot = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "contact_0")
        self.floor = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self.ceiling = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, "ceiling")

    # -- houses as Model fields ---------------------------------------------------------

    def house_model(self, scene: SceneArrays) -> mjx.Model:
        """The template with one house's boxes, floor and ceiling written into its geom fields."""
        n = self.config.max_boxes
        if scene.box_center.shape[-2] != n:
            raise ValueError(
                f"scene has {scene.box_center.shape[-2]} box slots but PhysicsConfig.max_boxes={n}; "
                f"build it with house.to_arrays({n})"
            )
        b = scene.bounds
        floor_c = jnp.stack([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2, -0.05])
        floor_h = jnp.stack([(b[2] - b[0]) / 2, (b[3] - b[1]) / 2, 0.05])
        ceil_c = floor_c.at[2].set(scene.wall_height + 0.05)
        s, f, c = self.first_box, self.floor, self.ceiling
        pos = self.model.geom_pos.at[s:s + n].set(scene.box_center).at[f].set(floor_c).at[c].set(ceil_c)
        size = self.model.geom_size.at[s:s + n].set(scene.box_half).at[f].set(floor_h).at[c].set(floor_h)
        rbound = self.model.geom_rbound.at[s:s + n].set(jnp.linalg.norm(scene.box_half, axis=-1))
        rbound = rbound.at[f].set(jnp.linalg.norm(floor_h)).at[c].set(jnp.linalg.norm(floor_h))
        rgba = self.model.geom_rgba.at[s:s + n].set(scene.box_rgba)
        return self.model.replace(geom_pos=pos, geom_size=size, geom_rbound=rbound, geom_rgba=rgba)

    def batched_house_model(self, scenes: SceneArrays):
        """(model, in_axes) for a batch of houses, MJX domain-randomisation style."""
        fields = ("geom_pos", "geom_size", "geom_rbound", "geom_rgba")
        # only the per-house fields get a batch axis; every other field stays the shared template's
        batched = jax.vmap(lambda s: {f: getattr(self.house_model(s), f) for f in fields})(scenes)
        model = self.model.replace(**batched)
        in_axes = jax.tree_util.tree_map(lambda _: None, self.model)
        in_axes = in_axes.tree_replace({f: 0 for f in fields})
        return model, in_axes

    # -- agent state ----------------------------------------------------------------------

    def make_data(self, model: mjx.Model, pose) -> mjx.Data:
        """The agent at rest at `pose`. Only qpos is set: the fields MuJoCo derives from it (body and
        geom frames, contacts) are filled by the first `mjx.step`, which computes them from qpos and
        qvel alone (an `mjx.forward` here changed no later pose, and cost every program with a reset
        about 4 s of compile on a CPU)."""
        data = mjx.make_data(model)
        return data.replace(qpos=jnp.asarray(pose, jnp.float32))

    @staticmethod
    def pose(data: mjx.Data) -> jax.Array:
        return data.qpos[:3]

    def box_distances(self, model: mjx.Model, xy) -> tuple[jax.Array, jax.Array]:
        """(dist, reaches), each (max_boxes,): the 2-D distance from the point xy to each house box's
        footprint (0 inside it), and whether the box reaches into the agent's height [0, AGENT_TOP)
        (only those block the agent; parked slots lie far below the floor and do not)."""
        s, n = self.first_box, self.config.max_boxes
        center = model.geom_pos[s:s + n]
        half = model.geom_size[s:s + n]
        gap = jnp.maximum(jnp.abs(center[:, :2] - xy) - half[:, :2], 0.0)
        dist = jnp.linalg.norm(gap, axis=-1)
        reaches = (center[:, 2] - half[:, 2] < AGENT_TOP) & (center[:, 2] + half[:, 2] > 0.0)
        return dist, reaches

    def clearance(self, model: mjx.Model, xy) -> jax.Array:
        """The 2-D distance from the point xy to the nearest blocking box footprint (inf if none):
        the body of radius agent_radius is inside a box when this is below agent_radius."""
        dist, reaches = self.box_distances(model, xy)
        return jnp.min(jnp.where(reaches, dist, jnp.inf))

    def with_contacts_near(self, model: mjx.Model, xy) -> mjx.Model:
        """The model with its collision slots holding the house boxes nearest to the point xy."""
        s, n, k = self.first_box, self.config.max_boxes, self.config.contact_slots
        center = model.geom_pos[s:s + n]
        half = model.geom_size[s:s + n]
        dist, reaches = self.box_distances(model, xy)
        _, near = jax.lax.top_k(-jnp.where(reaches, dist, jnp.inf), k)
        ok = reaches[near][:, None]
        # the proxy: the box's footprint, spanning the height of the agent's collision sphere
        c = jnp.where(ok, center[near].at[:, 2].set(CONTACT_Z), jnp.array([0.0, 0.0, PARK_Z]))
        h = jnp.where(ok, half[near].at[:, 2].set(0.1), 0.01)
        t = self.first_slot
        return model.replace(
            geom_pos=model.geom_pos.at[t:t + k].set(c),
            geom_size=model.geom_size.at[t:t + k].set(h),
            geom_rbound=model.geom_rbound.at[t:t + k].set(jnp.linalg.norm(h, axis=-1)),
        )

    def act(self, model: mjx.Model, data: mjx.Data, action) -> mjx.Data:
        """Carry out one primitive action (stop leaves the agent where it is)."""
        return self.act_with_path(model, data, action)[0]

    def act_with_path(self, model: mjx.Model, data: mjx.Data, action) -> tuple[mjx.Data, jax.Array]:
        """`act`, and the pose after each of its substeps, (substeps, 3) (the start pose for stop)."""
        cfg = self.config
        model = self.with_contacts_near(model, data.qpos[:2])
        yaw = data.qpos[2]
        # speed * timestep is the whole forward (omega * timestep the whole turn); the velocity of
        # substep i is shares[i] of it, so in free space the substeps add up to exactly one action
        speed = cfg.forward_m / cfg.timestep
        omega = math.radians(cfg.turn_deg) / cfg.timestep
        fwd = (action == FORWARD).astype(jnp.float32)
        turn = (action == TURN_LEFT).astype(jnp.float32) - (action == TURN_RIGHT).astype(jnp.float32)
        qvel = jnp.stack([fwd * speed * jnp.cos(yaw), fwd * speed * jnp.sin(yaw), turn * omega])
        shares = np.asarray(cfg.substep_shares, np.float64)
        scale = jnp.asarray(shares / np.concatenate([[1.0], shares[:-1]]), jnp.float32)

        def substep(d, s):
            # each substep scales the velocity the last one left: free of contact that is exactly
            # the substep's share (no gravity, no damping); a contact removes the velocity into the
            # obstacle, and scaling never puts it back
            d = mjx.step(model, d.replace(qvel=d.qvel * s))
            return d, d.qpos[:3]

        moved, path = jax.lax.scan(substep, data.replace(qvel=qvel), scale)
        # a turn ends exactly 9 degrees on (the hinge integrates every share of the turn)
        moved = moved.replace(qvel=jnp.zeros_like(moved.qvel))
        stay = (action == STOP) | ~((action >= 0) & (action < NUM_ACTIONS))
        path = jnp.where(stay, data.qpos[:3], path)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(stay, a, b), data, moved), path
