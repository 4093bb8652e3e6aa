"""The planar point-mass arena shared by the custom point-mass tasks.

The suite's point mass (walls, a mass on two slide joints, two motors) with a gear
of one's choosing; each task adds its own geoms (goals, obstacles) inside the arena.
The compiled model is cached per MJCF text: compiling costs several times more than
copying the result, and a batch of environments builds many.
"""

from __future__ import annotations

import functools

from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base, common

__all__ = ["arena_mjcf", "build_arena_environment"]


def arena_mjcf(name: str, geoms: str, *, gear: float, mass_radius: float, timestep: float) -> str:
    """The MJCF of the arena named ``name``, with ``geoms`` (MJCF lines) inside the world body."""
    return f"""
<mujoco model="{name}">
  <include file="./common/skybox.xml"/>
  <include file="./common/visual.xml"/>
  <include file="./common/materials.xml"/>

  <option timestep="{timestep}">
    <flag contact="disable"/>
  </option>

  <default>
    <joint type="slide" limited="true" range="-.29 .29" damping=".5"/>
    <motor gear="{gear}" ctrlrange="-1 1" ctrllimited="true"/>
  </default>

  <worldbody>
    <light name="light" pos="0 0 1"/>
    <camera name="fixed" pos="0 0 .75" quat="1 0 0 0"/>
    <geom name="ground" type="plane" pos="0 0 0" size=".3 .3 .1" material="grid"/>
    <geom name="wall_x" type="plane" pos="-.3 0 .02" zaxis="1 0 0" size=".02 .3 .02" material="decoration"/>
    <geom name="wall_y" type="plane" pos="0 -.3 .02" zaxis="0 1 0" size=".3 .02 .02" material="decoration"/>
    <geom name="wall_neg_x" type="plane" pos=".3 0 .02" zaxis="-1 0 0" size=".02 .3 .02" material="decoration"/>
    <geom name="wall_neg_y" type="plane" pos="0 .3 .02" zaxis="0 -1 0" size=".3 .02 .02" material="decoration"/>

{geoms}
    <body name="pointmass" pos="0 0 .01">
      <joint name="root_x" axis="1 0 0"/>
      <joint name="root_y" axis="0 1 0"/>
      <geom name="pointmass" type="sphere" size="{mass_radius}" material="self" mass=".1"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="x" joint="root_x"/>
    <motor name="y" joint="root_y"/>
  </actuator>
</mujoco>
"""


@functools.cache
def _compiled(xml: str) -> mujoco.Physics:
    # The template itself is never stepped; every environment gets its own copy.
    return mujoco.Physics.from_xml_string(xml, common.ASSETS)


def build_arena_environment(
    xml: str, task: base.Task, *, episode_steps: int, control_timestep: float
) -> control.Environment:
    """A ``control.Environment`` of ``episode_steps`` steps on a copy of the compiled ``xml``."""
    physics = _compiled(xml).copy(share_model=False)
    return control.Environment(
        physics, task, time_limit=episode_steps * control_timestep, control_timestep=control_timestep
    )
