description: >
  Aerial manipulator with gravity on: the fully actuated tilted hexarotor of example-robot-data
  (hextilt_flying_arm_5, 1.7 kg with its 5-DOF arm) hovers at rest (thrust = weight) for 0.5 s, then
  reaches 0.15 m forward and 0.15 m up with the gripper (the task ramped in over 0.1 s; the target is
  inside the arm's joint limits) while its base holds position and attitude. The start of the reach
  asks for more than the rotors' 4.5 N: the thrust bounds are active there, and the reach gives way,
  not the hover, until the arm can follow within them.
robot: hextilt
gravity: true
dt: 0.002
duration: 2.5
constraints: model_limits
initial:
  joints: {flying_arm_5__j_link_1_link_2: 0.6, flying_arm_5__j_link_2_link_3: 0.4}
base:
  kind: thrusters
  geometry: >
    Derived, not published: example-robot-data's URDF carries no rotor data. Six rotors 0.25 m
    from the centre every 60 degrees, each tilted 20 degrees about its arm, alternately left and
    right, spins alternating (torque coefficient +-0.016 m, a typical c_m / c_f for 10-inch
    propellers), thrust 0.3 N idle to 4.5 N (about 1.6 times hover).
  thrusters:
    - {name: rotor_0, position: [0.25, 0, 0], direction: [0, 0.342, 0.9397], torque_coefficient: 0.016, min_thrust: 0.3, max_thrust: 4.5}
    - {name: rotor_1, position: [0.125, 0.2165, 0], direction: [0.2962, -0.171, 0.9397], torque_coefficient: -0.016, min_thrust: 0.3, max_thrust: 4.5}
    - {name: rotor_2, position: [-0.125, 0.2165, 0], direction: [-0.2962, -0.171, 0.9397], torque_coefficient: 0.016, min_thrust: 0.3, max_thrust: 4.5}
    - {name: rotor_3, position: [-0.25, 0, 0], direction: [0, 0.342, 0.9397], torque_coefficient: -0.016, min_thrust: 0.3, max_thrust: 4.5}
    - {name: rotor_4, position: [-0.125, -0.2165, 0], direction: [0.2962, -0.171, 0.9397], torque_coefficient: 0.016, min_thrust: 0.3, max_thrust: 4.5}
    - {name: rotor_5, position: [0.125, -0.2165, 0], direction: [-0.2962, -0.171, 0.9397], torque_coefficient: -0.016, min_thrust: 0.3, max_thrust: 4.5}
levels:
  - name: hover
    tasks:
      - {type: frame, name: base, frame: hextilt__base_link, kp: 36}
  - name: reach
    tasks:
      - {type: position, name: gripper, frame: flying_arm_5__gripper, target: {offset: [0.15, 0.0, 0.15]}, kp: 100,
         active: false}
  - tasks:
      - {type: posture, kp: 1}
schedule:
  - {at: 0.5, activate: gripper, ramp: 0.1}   # hover first, then reach
