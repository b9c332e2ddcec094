description: >
  The sample humanoid in free space starts at its neutral pose, where its chest orientation is
  singular (rank 2 of 3: the chest joints' axes line up). The hands reach while the chest holds its
  orientation; the first steps move the chest out of the singularity through the damping band.
  Undamped, the chest level's inverse drives the torques to 1e41 N m within 7 steps.
robot: sample_humanoid
gravity: false
dt: 0.001
duration: 1.5
levels:
  - tasks:
      - {type: frame, name: right_effector, frame: rarm_effector_body, target: {offset: [0.2, -0.05, 0.15], rpy_offset: [0, 0, 0.3]}, kp: 25}
  - tasks:
      - {type: position, name: left_effector, frame: larm_effector_body, target: {offset: [0.1, 0.1, 0.1]}, kp: 25}
  - band: 0.1
    tasks:
      - {type: orientation, name: chest, frame: chest2_body, kp: 16}
