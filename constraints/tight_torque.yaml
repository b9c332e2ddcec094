description: >
  Torques at 10 % of the URDF effort limits, with the URDF velocity limits: the reach
  saturates the torques, and the cascade gives up the posture before the hand.
constraints:
  - type: torque_limits
    scale: 0.1
  - type: joint_velocity_limits
