description: >
  The right hand reaches forward while a joint task below it asks for a straight elbow, past
  the URDF limit (arm_right_4_joint <= 0): with constraints/model_limits.yaml the elbow
  decelerates in time (viability bound) and stops 0.05 rad inside its limit; the hand still
  reaches its target, the elbow task gives up what the limit forbids.
robot: talos
dt: 0.002
duration: 2.0
constraints: model_limits
initial:
  joints: {arm_right_2_joint: -0.3, arm_right_4_joint: -1.2, arm_left_2_joint: 0.3, arm_left_4_joint: -1.2,
           leg_left_4_joint: 0.3, leg_right_4_joint: 0.3, gripper_left_joint: -0.3, gripper_right_joint: -0.3}
levels:
  - tasks:
      - {type: position, name: right_hand, frame: gripper_right_base_link, target: {offset: [0.3, -0.05, 0.25]}, kp: 25}
  - tasks:
      - {type: joints, name: straight_elbow, joints: {arm_right_4_joint: 0.5}, kp: 25}
  - tasks:
      - {type: posture, kp: 4}
