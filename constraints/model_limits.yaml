description: The limits written in the URDF (torque, velocity, position with viability).
constraints:
  - type: torque_limits
  - type: joint_velocity_limits
  - type: joint_position_limits
    margin: 0.05
    qdd_max: 50.0
