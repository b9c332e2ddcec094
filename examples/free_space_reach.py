"""The paper's experiment (Sentis and Khatib 2005, Sec. V) in Python.

Talos floats in free space with zero momentum and reaches forward and up with its right hand.
No joint torque can move the centre of mass or create angular momentum, so while the hand
travels, the rest of the body moves back and counter-rotates: the CoM stays where it was and
the angular momentum stays zero. Run: ``.venv/bin/python examples/free_space_reach.py``.
"""
import numpy as np
import pinocchio as pin

from qpwbc import AnalyticController, QPController, load_scenario, single_threaded_blas
from qpwbc.sim import simulate

single_threaded_blas()
scenario = load_scenario("tasks/free_space_reach.yaml")
robot, hand = scenario.robot, scenario.stack.levels[0].tasks[0]

for controller in (QPController(robot, scenario.stack), AnalyticController(robot, scenario.stack)):
    log = simulate(robot, controller, scenario.q0, scenario.v0, scenario.dt, scenario.duration,
                   desc=controller.name)
    q0, q1 = log.q[0], log.q[-1]
    start, end = robot.state(q0, np.zeros(robot.nv)), robot.state(q1, np.zeros(robot.nv))
    hand_travel = np.linalg.norm(hand.current_pose(end).translation - hand.current_pose(start).translation)
    base_rotation = np.linalg.norm(pin.log3(pin.Quaternion(q1[3:7]).matrix() @ pin.Quaternion(q0[3:7]).matrix().T))
    momentum, com = log.arrays("momentum"), log.arrays("com")
    print(f"{controller.name:>8}: hand moved {hand_travel:.3f} m (final error {log.task_errors[hand.name][-1]:.1e} m); "
          f"base moved {np.linalg.norm(q1[:3] - q0[:3]):.3f} m and turned {np.degrees(base_rotation):.1f} deg; "
          f"CoM drift {np.max(np.linalg.norm(com - com[0], axis=1)):.1e} m, "
          f"angular momentum drift {np.max(np.linalg.norm(momentum[:, 3:] - momentum[0, 3:], axis=1)):.1e} kg m^2/s")
