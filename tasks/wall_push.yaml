description: >
  Talos floating in free space (no gravity) with its right hand on a wall in front of it: a
  unilateral point contact (normal -x, friction mu = 0.5), and a force task asking the wall for
  20 N along the normal. The wall pushes back, so the body accelerates away from it at
  20 N / m (the linear momentum falls by 20 N s per second) while the torso holds its
  orientation and a posture sits below.
robot: talos
gravity: false
dt: 0.002
duration: 1.5
initial:
  joints:
    arm_right_1_joint: -0.6
    arm_right_4_joint: -1.6
    arm_left_2_joint: 0.3
    arm_left_4_joint: -1.2
    leg_left_4_joint: 0.3
    leg_right_4_joint: 0.3
    gripper_left_joint: -0.3    # off the URDF limit (0), so model_limits' margin holds
    gripper_right_joint: -0.3
contacts:
  - name: wall
    frame: gripper_right_base_link
    kind: point
    unilateral: true
    mu: 0.5
    normal: [-1.0, 0.0, 0.0]
levels:
  - name: push
    tasks:
      - type: force
        name: push
        frame: gripper_right_base_link
        force: [-20.0, 0.0, 0.0]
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
