description: "pinocchio's sample humanoid in free space: one arm's pose, the other arm's position, a posture."
robot: sample_humanoid
dt: 0.002
duration: 2.0
initial:
  joints: {rarm_elbow_joint: 0.5, larm_elbow_joint: 0.5}
levels:
  - tasks:
      - {type: frame, name: right_effector, frame: rarm_effector_body, target: {offset: [0.1, 0.0, 0.1]}, kp: 25}
  - tasks:
      - {type: position, name: left_effector, frame: larm_effector_body, target: {offset: [0.0, 0.1, 0.1]}, kp: 25}
  - tasks:
      - {type: posture, kp: 4}
