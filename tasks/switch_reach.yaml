description: >
  Runtime task changes: Talos floats in free space (no gravity, zero momentum) and reaches with
  its right hand while its left hand holds a point 10 cm out; the left-hand task is switched off
  and on twice during the reach (ramps of 0.2 s, then 0.1 s). While it is off its freedom goes to
  the posture; each switch blends the two stacks' torques over the ramp (docs/theory.md section 8).
robot: talos
gravity: false
dt: 0.002
duration: 2.0
initial:
  joints: {arm_right_2_joint: -0.3, arm_right_4_joint: -1.2, arm_left_2_joint: 0.3, arm_left_4_joint: -1.2,
           leg_left_4_joint: 0.3, leg_right_4_joint: 0.3, gripper_left_joint: -0.3, gripper_right_joint: -0.3}
levels:
  - name: reach
    tasks:
      - {type: position, name: right_hand, frame: gripper_right_base_link, target: {offset: [0.25, -0.1, 0.25]}, kp: 25}
  - name: left
    tasks:
      - {type: position, name: left_hand, frame: gripper_left_base_link, target: {offset: [0.1, 0.05, 0.0]}, kp: 25}
  - name: posture
    tasks:
      - {type: posture, kp: 4}
schedule:
  - {at: 0.3, deactivate: left_hand, ramp: 0.2}
  - {at: 0.7, activate: left_hand, ramp: 0.2}
  - {at: 1.1, deactivate: left_hand, ramp: 0.1}
  - {at: 1.4, activate: left_hand, ramp: 0.1}
