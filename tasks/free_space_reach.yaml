description: >
  Sentis and Khatib (ICRA 2005), Sec. V: Talos floating in free space (no gravity, zero
  momentum) reaches forward and up with its right hand; a joint posture sits below. No joint
  torque can move the CoM or create angular momentum, so the body moves back to keep the CoM
  fixed and the other limbs counter-rotate to keep the angular momentum at zero.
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
levels:
  - name: reach
    tasks:
      - type: position
        name: right_hand
        frame: gripper_right_base_link
        target: {offset: [0.25, -0.1, 0.25]}
        kp: 25
  - name: posture
    tasks:
      - type: posture
        kp: 4
