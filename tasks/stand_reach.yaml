description: >
  Talos standing on both feet under gravity: two unilateral surface contacts (friction mu = 0.8,
  the centre of pressure inside each sole). Two feet pin the base twice, so the legs form a
  closed chain and the contact forces have an internal part the motion does not fix (the
  controllers take the least joint torque for it, the cascade moves it when a foot's rows bind).
  The centre of mass is held over the support polygon at the top level while the right hand
  reaches forward and up; the torso orientation and a posture sit below.
robot: talos
gravity: true
dt: 0.002
duration: 2.5
initial:
  joints:
    leg_left_3_joint: -0.25
    leg_left_4_joint: 0.5
    leg_left_5_joint: -0.25
    leg_right_3_joint: -0.25
    leg_right_4_joint: 0.5
    leg_right_5_joint: -0.25
    arm_right_2_joint: -0.3
    arm_right_4_joint: -1.2
    arm_left_2_joint: 0.3
    arm_left_4_joint: -1.2
    gripper_left_joint: -0.3
    gripper_right_joint: -0.3
contacts:
  - name: left_foot
    frame: left_sole_link
    unilateral: true
    mu: 0.8
    cop: [-0.1, 0.1, -0.06, 0.06]
  - name: right_foot
    frame: right_sole_link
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
        target: {offset: [0.3, -0.1, 0.25]}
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
