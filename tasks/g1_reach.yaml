description: Unitree G1 in free space reaches with its left hand, the right hand held relative to the torso.
robot: g1
dt: 0.002
duration: 2.0
constraints: model_limits
initial:
  joints: {left_elbow_joint: 0.8, right_elbow_joint: 0.8, left_knee_joint: 0.3, right_knee_joint: 0.3}
levels:
  - tasks:
      - {type: position, name: left_hand, frame: left_rubber_hand, target: {offset: [0.15, 0.05, 0.15]}, kp: 25}
  - tasks:
      - {type: position, name: right_hand_in_torso, frame: right_rubber_hand, reference: torso_link, kp: 25}
  - tasks:
      - {type: posture, kp: 4}
