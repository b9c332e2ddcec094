description: >
  The free-space reach with torques at 10 % of the URDF limits (constraints/tight_torque.yaml):
  the torque box saturates, the QP keeps it and gives up accuracy from the bottom of the stack,
  while the analytic controller breaks it (see `qpwbc compare`).
robot: talos
dt: 0.002
duration: 2.0
constraints: tight_torque
initial:
  joints: {arm_right_2_joint: -0.3, arm_right_4_joint: -1.2, arm_left_2_joint: 0.3, arm_left_4_joint: -1.2,
           leg_left_4_joint: 0.3, leg_right_4_joint: 0.3, gripper_left_joint: -0.3, gripper_right_joint: -0.3}
levels:
  - tasks:
      - {type: position, name: right_hand, frame: gripper_right_base_link, target: {offset: [0.25, -0.1, 0.25]}, kp: 25}
  - tasks:
      - {type: posture, kp: 4}
