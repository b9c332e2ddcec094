description: >
  The benchmark of `examples/benchmark.py`: Talos (38 velocity DOF) in free space, four strict
  levels (right hand pose, left hand position, torso orientation, joint posture) and the URDF
  limits. The reach makes the torso pitch joint (torso_2_joint) meet its position limit, where
  the viability bound holds it for about half of the 2000 control steps at 1 kHz.
robot: talos
gravity: false
dt: 0.001
duration: 2.0
constraints: model_limits
initial:
  joints: {arm_right_2_joint: -0.3, arm_right_4_joint: -1.2, arm_left_2_joint: 0.3, arm_left_4_joint: -1.2,
           leg_left_4_joint: 0.3, leg_right_4_joint: 0.3, gripper_left_joint: -0.3, gripper_right_joint: -0.3}
levels:
  - tasks:
      - {type: frame, name: right_hand, frame: gripper_right_base_link,
         target: {offset: [0.3, -0.05, 0.25], rpy_offset: [0.0, 0.0, 0.3]}, kp: 25}
  - tasks:
      - {type: position, name: left_hand, frame: gripper_left_base_link, target: {offset: [0.1, 0.1, 0.1]}, kp: 25}
  - tasks:
      - {type: orientation, name: torso, frame: torso_2_link, kp: 16}
  - tasks:
      - {type: posture, kp: 4}
