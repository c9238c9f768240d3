"""Index map of the 55-dim per-agent observation (Eqs. 4-9) and the global state (Eq. 3).

Observation o_i, every relative vector in UAV i's body frame (Eq. 5), scaled and clipped
to [-1, 1]:

| slice   | content                                   | scale                      |
| 0:3     | own linear velocity v_b                   | / obs_velocity_scale       |
| 3:6     | own body angular velocity omega_b         | / obs_angvel_scale         |
| 6:9     | gravity direction g_b (unit, world -z)    | 1                          |
| 9:12    | target relative position dp_tar           | / obs_position_scale       |
| 12:15   | target velocity v_tar                     | / obs_velocity_scale       |
| 15:18   | teammate relative position dp_team        | / obs_position_scale       |
| 18:21   | teammate velocity v_team                  | / obs_velocity_scale       |
| 21:51   | 5 obstacles x (dp to the axis point at    | dp / obs_position_scale,   |
|         | the UAV height (3), r/R_env, h/z_max, xi) | inactive slots all zero    |
| 51:54   | arena centre relative position c_b        | / obs_position_scale       |
| 54      | boundary margin m_bd (Eq. 9)              | / obs_margin_scale         |
"""

OBS_SIZE = 55
SELF_VEL = slice(0, 3)
SELF_ANGVEL = slice(3, 6)
SELF_GRAVITY = slice(6, 9)
TARGET_POS = slice(9, 12)
TARGET_VEL = slice(12, 15)
TEAM_POS = slice(15, 18)
TEAM_VEL = slice(18, 21)
OBSTACLES = slice(21, 51)
OBSTACLE_FEATURES = 6  # dp (3), radius / R_env, height / z_max, active flag
CENTER_POS = slice(51, 54)
BOUNDARY_MARGIN = 54

# Global state s_t (Eq. 3), world frame, for the centralised critics:
# per UAV pos (3), vel (3), quat wxyz (4), body angvel (3) = 13, twice; target pos, vel (6);
# obstacles 5 x (x, y, radius, height, active) (25).
UAV_STATE_SIZE = 13
GLOBAL_STATE_SIZE = 2 * UAV_STATE_SIZE + 6 + 5 * 5
