description: >
  Talos floats in free space (no gravity, zero momentum) and drives its right hand, relative to its
  torso, to the farthest point its arm reaches in one direction: the support point of the arm's
  workspace along (0.84, -0.48, 0.24), found by maximising that coordinate over the seven arm joints
  within their limits (elbow -0.15 rad, where upper arm and forearm line up). There the hand task
  loses a direction: its rho falls to 2e-3. The hand's level has its own damping band, 0.1, ten
  times the default: with the default the elbow, undamped until rho < 0.01, whips through the
  stretch to +0.95 rad. At 3 s the target returns to 5 cm from the start, ramped over 0.2 s,
  and the hand comes back out of the singularity.
robot: talos
gravity: false
dt: 0.001
duration: 6.0
initial:
  joints: {arm_right_2_joint: -0.3, arm_right_4_joint: -1.2, arm_left_2_joint: 0.3, arm_left_4_joint: -1.2,
           leg_left_4_joint: 0.3, leg_right_4_joint: 0.3, gripper_left_joint: -0.3, gripper_right_joint: -0.3}
levels:
  - name: hand
    band: 0.1
    tasks:
      - {type: position, name: stretch, frame: gripper_right_base_link, reference: torso_2_link,
         target: {offset: [0.3003, -0.1109, 0.5541]}, kp: 16}
      - {type: position, name: back, frame: gripper_right_base_link, reference: torso_2_link,
         target: {offset: [0.05, 0.0, 0.05]}, kp: 16, active: false}
  - name: posture
    tasks:
      - {type: posture, kp: 4}
schedule:
  - {at: 3.0, deactivate: stretch, ramp: 0.2}
  - {at: 3.0, activate: back, ramp: 0.2}
