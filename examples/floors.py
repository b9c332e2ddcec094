"""The least a control step of the benchmark can cost while it calls pinocchio and LAPACK.

Any implementation of the two controllers on ``tasks/bench_talos.yaml`` (Talos, nv 38; right
hand pose 6 rows, left hand position 3, torso orientation 3, posture 32) makes at least these
calls per step, whatever language glues them:

- pinocchio: CRBA, nonlinear effects, forward kinematics at ``a = 0``, joint Jacobians, frame
  placements, and per frame task its Jacobian, drift, velocity and placement (and ``log3`` of
  its rotation error when it has an orientation part);
- LAPACK, the cascade: Cholesky of ``A_bb`` (6x6) and ``A*`` (32x32), and one SVD per task level
  in the null space of the levels above (6x32, 3x26, 3x23; the posture's is trivial, ``J* = I``);
- LAPACK, the analytic controller: the same two Cholesky factors, ``A*^-1`` from the second, and
  one symmetric eigendecomposition per level (6x6, 3x3, 3x3 and the posture's 32x32).

Each set is timed back to back on one state (median of ``--repeats`` runs, one BLAS thread) and
compared with PlaCo's whole step on the same state. What a step costs above these floors is the
Python and NumPy glue around them.

    .venv/bin/python examples/floors.py [--repeats N]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

import qpwbc
from qpwbc.peers import placo_stack
from qpwbc.spec import load_scenario

SCENARIO = Path(__file__).resolve().parent.parent / "tasks" / "bench_talos.yaml"
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def median_us(call, repeats: int) -> float:
    """Median wall time of ``call()`` [us] over ``repeats`` runs, after one untimed run."""
    call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        call()
        times.append(time.perf_counter_ns() - start)
    return float(np.median(times)) / 1e3


def floors(repeats: int = 2000) -> dict:
    """``{pinocchio, lapack_cascade, lapack_analytic, placo}`` medians [us] at the scenario's start."""
    scn = load_scenario(SCENARIO)
    robot, model = scn.robot, scn.robot.model
    data = model.createData()
    q, v, zero = scn.q0, np.full(robot.nv, 0.1), np.zeros(robot.nv)
    frames = [(robot.frame_id(task.frame), task.angular) for task in scn.stack.tasks if hasattr(task, "frame")]

    def pinocchio_calls():
        pin.crba(model, data, q)
        pin.nonLinearEffects(model, data, q, v)
        pin.forwardKinematics(model, data, q, v, zero)
        pin.computeJointJacobians(model, data)
        pin.updateFramePlacements(model, data)
        for frame, angular in frames:
            pin.getFrameJacobian(model, data, frame, LWA)
            pin.getFrameClassicalAcceleration(model, data, frame, LWA)
            pin.getFrameVelocity(model, data, frame, LWA)
            pose = data.oMf[frame]
            if angular:
                pin.log3(pose.rotation)

    state = robot.state(q, v)
    A_bb, A_star = state.A[:6, :6].copy(), state.A_star
    levels = [level.terms(state).J_star for level in scn.stack.levels[:-1]]
    null_space, reduced = np.eye(robot.n), []
    for J in levels:                      # each level in the null space of the ones above
        reduced.append(J @ null_space)
        null_space = null_space @ np.linalg.svd(reduced[-1])[2][J.shape[0]:].T
    products = [C @ C.T for C in reduced]

    def lapack_cascade():
        lapack.dpotrf(A_bb)
        lapack.dpotrf(A_star)
        for C in reduced:
            lapack.dgesdd(C, full_matrices=1)

    def lapack_analytic():
        lapack.dpotrf(A_bb)
        lapack.dpotri(lapack.dpotrf(A_star)[0])
        for L in (*products, state.A_star_inv):
            lapack.dsyevd(L)

    placo = placo_stack(robot, scn.stack, scn.constraints, dt=scn.dt)
    placo.set_state(q, v)
    return {"pinocchio": median_us(pinocchio_calls, repeats), "lapack_cascade": median_us(lapack_cascade, repeats),
            "lapack_analytic": median_us(lapack_analytic, repeats), "placo": median_us(placo.solve, repeats),
            "shapes": [list(C.shape) for C in reduced]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=2000, help="timed runs per set (default 2000)")
    args = p.parse_args(argv)
    qpwbc.single_threaded_blas()
    f = floors(args.repeats)
    cascade, analytic = f["pinocchio"] + f["lapack_cascade"], f["pinocchio"] + f["lapack_analytic"]
    print(f"pinocchio calls {f['pinocchio']:.0f} us; LAPACK: cascade {f['lapack_cascade']:.0f} us "
          f"(SVDs of {' '.join('x'.join(map(str, s)) for s in f['shapes'])}), analytic {f['lapack_analytic']:.0f} us")
    print(f"floor per step: cascade {cascade:.0f} us ({cascade / f['placo']:.2f} x PlaCo), "
          f"analytic {analytic:.0f} us ({analytic / f['placo']:.2f} x PlaCo); PlaCo's whole step {f['placo']:.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
