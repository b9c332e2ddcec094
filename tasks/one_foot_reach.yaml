description: >
  Talos standing on its left foot under gravity (a unilateral surface contact: friction mu = 0.8,
  the centre of pressure inside the sole), the right leg lifted. The centre
  of mass is held over the foot at the top level (a CoM task is feasible now that the foot is in
  contact) while the right hand reaches forward and up; the torso orientation and a posture sit
  below.
robot: talos
gravity: true
dt: 0.002
duration: 2.5
initial:
  joints:
    leg_left_2_joint: -0.145      # hip and ankle roll: the pelvis over the left foot
    leg_left_3_joint: -0.25
    leg_left_4_joint: 0.5
    leg_left_5_joint: -0.25
    leg_left_6_joint: 0.145
    leg_right_2_joint: -0.145
    leg_right_3_joint: -0.6       # the right foot 8 cm off the ground
    leg_right_4_joint: 1.1
    leg_right_5_joint: -0.5
    arm_right_2_joint: -0.3
    arm_right_4_joint: -1.2
    arm_left_2_joint: 0.3
    arm_left_4_joint: -1.2
    gripper_left_joint: -0.3
    gripper_right_joint: -0.3
contacts:
  - name: left_foot
    frame: left_sole_link
    kind: surface
    unilateral: true
    mu: 0.8
    cop: [-0.1, 0.1, -0.06, 0.06]
levels:
  - name: balance
    tasks:
      - type: com
        name: com
        mask: [true, true, false]
        kp: 25
  - name: reach
    tasks:
      - type: position
        name: right_hand
        frame: gripper_right_base_link
        target: {offset: [0.25, -0.05, 0.2]}
        kp: 25
  - name: torso
    tasks:
      - type: orientation
        name: torso
        frame: torso_2_link
        kp: 10
  - name: posture
    tasks:
      - type: posture
        kp: 4
