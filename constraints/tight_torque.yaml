description: >
  Torques at 2 % of the URDF effort limits (e.g. 2 N m on Talos's shoulders): the reach
  saturates them, and the cascade gives up the posture before the hand.
constraints:
  - type: torque_limits
    scale: 0.02
