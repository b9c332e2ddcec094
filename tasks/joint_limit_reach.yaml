description: >
  The right hand reaches far up and out while the URDF limits (constraints/model_limits.yaml)
  hold: the elbow runs into its position limit and stops there (viability bound), the hand gets
  as close as the limits allow.
robot: talos
dt: 0.002
duration: 2.0
constraints: model_limits
initial:
  joints: {arm_right_2_joint: -0.3, arm_right_4_joint: -1.2, arm_left_2_joint: 0.3, arm_left_4_joint: -1.2,
           leg_left_4_joint: 0.3, leg_right_4_joint: 0.3, gripper_left_joint: -0.3, gripper_right_joint: -0.3}
levels:
  - tasks:
      - {type: position, name: right_hand, frame: gripper_right_base_link, target: {offset: [0.6, -0.05, 0.45]}, kp: 25}
  - tasks:
      - {type: posture, kp: 4}
