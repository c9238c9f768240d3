"""MJCF model of the two quadrotors and the action-to-wrench map of Eq. 2.

Only the two UAVs are simulated by MuJoCo MJX (contacts disabled). Obstacles, the
target, crashes and captures are plain JAX on the state, so one compiled model serves
every layout. Thrust and body torques act through site motors: gear (0 0 1 0 0 0) is a
force along the body z axis, gears (0 0 0 1 0 0) .. (0 0 0 0 0 1) are body-frame torques,
so the control vector is the physical wrench [T, tau_x, tau_y, tau_z] per UAV.
"""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
from brax import base
from brax.io import mjcf
from jax import Array

from tasrp.env.params import EnvParams

NUM_UAVS = 2
QPOS_PER_UAV = 7  # free joint: position (3), quaternion w x y z (4)
QVEL_PER_UAV = 6  # free joint: world linear velocity (3), body angular velocity (3)

_UAV_BODY = """
    <body name="uav{i}" pos="{x} 0 1">
      <freejoint name="uav{i}_root"/>
      <inertial pos="0 0 0" mass="{mass}" diaginertia="{ixx} {iyy} {izz}"/>
      <geom name="uav{i}_hull" type="sphere" size="{radius}" contype="0" conaffinity="0"
            mass="0" rgba="{rgba}"/>
      <site name="uav{i}_rotor_center" pos="0 0 0"/>
    </body>"""

_UAV_MOTORS = """
    <motor name="uav{i}_thrust" site="uav{i}_rotor_center" gear="0 0 1 0 0 0"/>
    <motor name="uav{i}_roll" site="uav{i}_rotor_center" gear="0 0 0 1 0 0"/>
    <motor name="uav{i}_pitch" site="uav{i}_rotor_center" gear="0 0 0 0 1 0"/>
    <motor name="uav{i}_yaw" site="uav{i}_rotor_center" gear="0 0 0 0 0 1"/>"""


def quadrotor_mjcf(params: EnvParams) -> str:
    """The MJCF text of the two-UAV model (Crazyflie scale, Table 3)."""
    ixx, iyy, izz = params.inertia
    colours = ("0.12 0.47 0.71 1", "0.84 0.15 0.16 1")
    bodies = "".join(
        _UAV_BODY.format(
            i=i,
            x=0.5 * i,
            mass=params.mass,
            ixx=ixx,
            iyy=iyy,
            izz=izz,
            radius=params.uav_radius,
            rgba=colours[i],
        )
        for i in range(NUM_UAVS)
    )
    motors = "".join(_UAV_MOTORS.format(i=i) for i in range(NUM_UAVS))
    return f"""<mujoco model="tasrp_two_quadrotors">
  <option timestep="{params.physics_dt}" integrator="Euler" gravity="0 0 {-params.gravity}">
    <flag contact="disable"/>
  </option>
  <worldbody>{bodies}
  </worldbody>
  <actuator>{motors}
  </actuator>
</mujoco>
"""


def make_system(params: EnvParams) -> base.System:
    """Compile the MJCF into a Brax System for the MJX pipeline."""
    model = mujoco.MjModel.from_xml_string(quadrotor_mjcf(params))
    return mjcf.load_model(model)


def action_to_wrench(action: Array, params: EnvParams) -> Array:
    """Eq. 2: action [..., 4] in [-1, 1] (clipped) -> wrench [..., 4] = (T, tau_x, tau_y, tau_z).

    T = lambda_T m g (1 + alpha_T u_T) / 2 along body +z, tau = k_M (u_roll, u_pitch, u_yaw).
    """
    clipped = jnp.clip(action, -1.0, 1.0)
    weight = params.mass * params.gravity
    thrust = params.thrust_to_weight * weight * (1.0 + params.thrust_scale * clipped[..., 0]) / 2
    torque = params.torque_scale * clipped[..., 1:]
    return jnp.concatenate([thrust[..., None], torque], axis=-1)


def bound_body_rates(qvel: Array, max_rate: float) -> Array:
    """qvel [2 * 6] -> qvel with each UAV's body angular velocity scaled down to norm
    <= max_rate (direction kept; linear velocities untouched), as PhysX clamps a rigid
    body's angular velocity to its maxAngularVelocity."""
    v = qvel.reshape(NUM_UAVS, QVEL_PER_UAV)
    rate = jnp.linalg.norm(v[:, 3:], axis=-1, keepdims=True)
    scale = max_rate / jnp.maximum(rate, max_rate)  # exactly 1 at or below the bound
    return jnp.concatenate([v[:, :3], v[:, 3:] * scale], axis=-1).reshape(qvel.shape)
