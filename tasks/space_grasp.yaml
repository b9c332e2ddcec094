description: >
  Space manipulator, gravity off: a 400 kg cubic satellite (1.2 m, built with pinocchio) with three
  reaction wheels and a UR5 arm appended with pinocchio.appendModel, twelve 22 N cold-gas thrusters.
  The gripper follows a grasp point on a target tumbling slowly (3 deg/s) about a centre 0.5 m away;
  the satellite's position and attitude are held at a lower level (the wheels and thrusters serve it).
robot: space_manipulator
gravity: false
dt: 0.005
duration: 4.0
initial:
  joints: {arm_shoulder_lift_joint: -1.2, arm_elbow_joint: 1.6, arm_wrist_1_joint: -1.9}
base:
  kind: thrusters
  geometry: >
    Derived: a reaction-control layout of four thrusters per axis (two each way, 0.45 m either side
    of the face centre, so that pairs give forces and differential pairs torques); rank 6.
  thrusters:
    - {name: rcs_x+y+, position: [-0.6, 0.45, 0], direction: [1, 0, 0], max_thrust: 22}
    - {name: rcs_x+y-, position: [-0.6, -0.45, 0], direction: [1, 0, 0], max_thrust: 22}
    - {name: rcs_x-y+, position: [0.6, 0.45, 0], direction: [-1, 0, 0], max_thrust: 22}
    - {name: rcs_x-y-, position: [0.6, -0.45, 0], direction: [-1, 0, 0], max_thrust: 22}
    - {name: rcs_y+z+, position: [0, -0.6, 0.45], direction: [0, 1, 0], max_thrust: 22}
    - {name: rcs_y+z-, position: [0, -0.6, -0.45], direction: [0, 1, 0], max_thrust: 22}
    - {name: rcs_y-z+, position: [0, 0.6, 0.45], direction: [0, -1, 0], max_thrust: 22}
    - {name: rcs_y-z-, position: [0, 0.6, -0.45], direction: [0, -1, 0], max_thrust: 22}
    - {name: rcs_z+x+, position: [0.45, 0, -0.6], direction: [0, 0, 1], max_thrust: 22}
    - {name: rcs_z+x-, position: [-0.45, 0, -0.6], direction: [0, 0, 1], max_thrust: 22}
    - {name: rcs_z-x+, position: [0.45, 0, 0.6], direction: [0, 0, -1], max_thrust: 22}
    - {name: rcs_z-x-, position: [-0.45, 0, 0.6], direction: [0, 0, -1], max_thrust: 22}
levels:
  - tasks:
      - {type: position, name: grasp, frame: arm_ee_link, kp: 16,
         target: {offset: [0.05, 0.0, 0.05], tumble: {centre_offset: [0.0, 0.5, 0.0], axis: [1, 0.3, 0], rate: 0.052}}}
  - name: satellite
    tasks:
      - {type: frame, name: satellite, frame: satellite, kp: 4}
  - tasks:
      - {type: posture, kp: 1}
