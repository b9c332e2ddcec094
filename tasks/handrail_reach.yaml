description: >
  Talos floating in free space (no gravity) holds a handrail with its left gripper, a bilateral
  6-D contact that keeps the gripper where it starts, and reaches 0.4 m forward and up with its
  right hand; a joint posture sits below. The rail takes the reaction: the contact wrench moves
  the base (the robot's momentum changes by its integral), where free floating the CoM could
  not move.
robot: talos
gravity: false
dt: 0.002
duration: 3.0
initial:
  joints:
    arm_right_2_joint: -0.3
    arm_right_4_joint: -1.2
    arm_left_2_joint: 0.3
    arm_left_4_joint: -1.2
    leg_left_4_joint: 0.3
    leg_right_4_joint: 0.3
    gripper_left_joint: -0.3    # off the URDF limit (0), so model_limits' margin holds
    gripper_right_joint: -0.3
contacts:
  - name: handrail
    frame: gripper_left_base_link
    kind: surface
levels:
  - name: reach
    tasks:
      - type: position
        name: right_hand
        frame: gripper_right_base_link
        target: {offset: [0.32, 0.0, 0.24]}
        kp: 25
  - name: posture
    tasks:
      - type: posture
        kp: 4
