description: >
  The paper's reach (free_space_reach) on Talos with a jet pack: a bounded wrench_box on the base
  (400 N, 150 N m per axis) holds the base still at the top level while the right hand reaches;
  without it the body would move back and counter-rotate.
robot: talos
dt: 0.002
duration: 3.0
initial:
  joints: {arm_right_2_joint: -0.3, arm_right_4_joint: -1.2, arm_left_2_joint: 0.3, arm_left_4_joint: -1.2,
           leg_left_4_joint: 0.3, leg_right_4_joint: 0.3, gripper_left_joint: -0.3, gripper_right_joint: -0.3}
base:
  kind: wrench_box
  lower: [-400, -400, -400, -150, -150, -150]
  upper: [400, 400, 400, 150, 150, 150]
levels:
  - name: base
    tasks:
      - {type: frame, name: base, frame: root_joint, kp: 100}
  - tasks:
      - {type: position, name: right_hand, frame: gripper_right_base_link, target: {offset: [0.25, -0.1, 0.25]}, kp: 25}
  - tasks:
      - {type: posture, kp: 4}
