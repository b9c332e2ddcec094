description: >
  Turn the floating torso by 0.3 rad about the vertical with both hands held still in the
  world: the legs and arms swing the other way (zero angular momentum), the hands stay put.
robot: talos
dt: 0.002
duration: 3.0
initial:
  joints: {arm_right_2_joint: -0.3, arm_right_4_joint: -1.2, arm_left_2_joint: 0.3, arm_left_4_joint: -1.2,
           leg_left_4_joint: 0.3, leg_right_4_joint: 0.3, gripper_left_joint: -0.3, gripper_right_joint: -0.3}
levels:
  - name: hands
    tasks:
      - {type: position, name: right_hand, frame: gripper_right_base_link, kp: 25}
      - {type: position, name: left_hand, frame: gripper_left_base_link, kp: 25}
  - name: torso
    tasks:
      - {type: base_orientation, name: base_yaw, target: {rpy_offset: [0.0, 0.0, 0.3]}, kp: 16}
  - tasks:
      - {type: posture, kp: 4}
