"""Load a free-floating robot model: example-robot-data name, pinocchio sample or URDF path."""
from __future__ import annotations

import difflib
import gc
import math
from contextlib import contextmanager
import weakref
from pathlib import Path

import numpy as np
import pinocchio as pin

from . import _core
from .dynamics import State, Workspace
from .errors import QpwbcError, require_finite

#: Robots shipped by example-robot-data, by the name users type.
BUILTIN_URDFS = {
    "talos": "talos_data/robots/talos_reduced.urdf",
    "g1": "g1_description/urdf/g1_29dof_rev_1_0.urdf",
    "icub": "icub_description/robots/icub_reduced.urdf",
    "romeo": "romeo_description/urdf/romeo_small.urdf",
    "borinot": "borinot_description/urdf/borinot_flying_arm_2.urdf",      # quadrotor + 2-DOF arm
    "hextilt": "hextilt_description/urdf/hextilt_flying_arm_5.urdf",      # tilted hexarotor + 5-DOF arm
}
#: the arm of the space manipulator (a fixed-base URDF appended to the satellite body)
SPACE_ARM_URDF = "ur_description/urdf/ur5_robot.urdf"
BUILTIN_NAMES = (*BUILTIN_URDFS, "sample_humanoid", "space_manipulator")
STANDARD_GRAVITY = np.array([0.0, 0.0, -9.81])


def single_threaded_blas():
    """Limit NumPy's BLAS to one thread (process-wide) and return the limiter.

    A control step is a few hundred small (n ~ 30) dense operations; OpenBLAS's thread
    wake-ups cost more than the operations themselves (a 32x32 Cholesky solve: 176 us with
    threads, 56 us without, measured here). The CLI calls this; call it in your own loop too.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


@contextmanager
def quiet_garbage_collector():
    """A context for a control loop: collect once, move every live object into the permanent
    generation (``gc.freeze``) for the loop, and give them back to the collector after it.

    A step allocates and frees a few dozen Python objects. When the cyclic collector runs inside
    one, a full pass walks every object the process holds, and with a dozen robots loaded that
    took 2-3 ms here, inside whichever step was running (``qpwbc profile --hard``: one 0.72 ms
    step became 3.1 ms). Inside the context a collection walks only what the loop created. Enter
    it once the controllers are built; the CLI's timing loops and the benchmark do.
    """
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def example_robot_data_dir() -> Path:
    """The ``robots/`` folder of the installed example-robot-data package (a cmeel prefix)."""
    import cmeel

    return Path(cmeel.__file__).resolve().parent.parent / "cmeel.prefix/share/example-robot-data/robots"


def suggest(name: str, choices) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices``, or an empty string."""
    close = difflib.get_close_matches(name, list(choices), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


#: the satellite of ``space_manipulator``: a 1.2 m aluminium-panel cube of 400 kg [m, kg]
SATELLITE_SIDE, SATELLITE_MASS = 1.2, 400.0
#: its reaction wheels: 6 kg each, spin inertia 0.2 kg m^2, 1 N m, 600 rad/s (a large-satellite wheel)
WHEEL_MASS, WHEEL_INERTIA, WHEEL_TORQUE, WHEEL_SPEED = 6.0, 0.2, 1.0, 600.0


def space_manipulator_model() -> pin.Model:
    """A satellite with three reaction wheels and a UR5 arm, built with pinocchio.

    The body is a uniform cube (side ``SATELLITE_SIDE``, mass ``SATELLITE_MASS``: inertia
    ``m a^2 / 6`` about each axis) on a free flyer ``root_joint``; three revolute wheel joints
    ``wheel_x``, ``wheel_y``, ``wheel_z`` at its centre spin thin discs about the body axes; the
    UR5 of example-robot-data (fixed-base URDF) is attached by ``pinocchio.appendModel`` at the
    centre of the top face (``arm_`` prefix on its names).
    """
    model = pin.Model()
    model.name = "space_manipulator"
    root = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root_joint")
    a = SATELLITE_SIDE
    model.appendBodyToJoint(root, pin.Inertia(SATELLITE_MASS, np.zeros(3), np.eye(3) * SATELLITE_MASS * a * a / 6),
                            pin.SE3.Identity())
    model.addBodyFrame("satellite", root, pin.SE3.Identity(), model.addJointFrame(root))
    for axis, joint in (("x", pin.JointModelRX()), ("y", pin.JointModelRY()), ("z", pin.JointModelRZ())):
        wheel = model.addJoint(root, joint, pin.SE3.Identity(), f"wheel_{axis}",
                               np.array([WHEEL_TORQUE]), np.array([WHEEL_SPEED]), np.array([-1e20]), np.array([1e20]))
        spin = np.full(3, WHEEL_INERTIA / 2)
        spin["xyz".index(axis)] = WHEEL_INERTIA
        model.appendBodyToJoint(wheel, pin.Inertia(WHEEL_MASS, np.zeros(3), np.diag(spin)), pin.SE3.Identity())
        model.addBodyFrame(f"wheel_{axis}_link", wheel, pin.SE3.Identity(), model.addJointFrame(wheel))
    arm = pin.buildModelFromUrdf(str(example_robot_data_dir() / SPACE_ARM_URDF))
    for i in range(1, arm.njoints):
        arm.names[i] = "arm_" + arm.names[i]
    for frame in arm.frames:
        frame.name = "arm_" + frame.name
    mount = pin.SE3(np.eye(3), np.array([0.0, 0.0, a / 2]))
    return pin.appendModel(model, arm, model.getFrameId("satellite"), mount)


#: workspaces :meth:`Robot.acquire_workspace` makes when its pool is empty
WORKSPACE_BATCH = 2

class Robot:
    """A pinocchio model with a free-flyer root, its limits and the joint names of ``Gamma``.

    ``v = (v_b, qd_r)``: the first six velocity coordinates are the base twist in the base
    frame (pinocchio's free-flyer), the ``n = nv - 6`` others are actuated joints, in the order
    of ``joint_names``. Limits are arrays over the actuated joints (``inf`` where the model has
    none): ``tau_max`` [N m], ``qd_max`` [rad/s], ``q_min``/``q_max`` [rad]. ``urdf`` is the
    file the model was built from (``None`` for a model built in code): the 3-D view reads its
    meshes and the MuJoCo plant compiles it.
    """

    def __init__(self, model: pin.Model, name: str = "robot", gravity: bool = False, urdf: Path | None = None):
        if model.nv < 7 or model.joints[1].shortname() != "JointModelFreeFlyer":
            raise QpwbcError("expected a model whose first joint is a free flyer", "robot", name)
        self.model, self.name, self.urdf = model, name, urdf
        self.model.gravity.linear = STANDARD_GRAVITY if gravity else np.zeros(3)
        self.gravity = gravity
        self.rigid_body = self._core_model(model, name)
        self.data = model.createData()   # scratch for callers (the simulator); states use the pool
        self.forward_dynamics = _core.ForwardDynamics(self.rigid_body)   # the plant's ABA, on a Data of its own
        # the pool of core samples (acquire_workspace), filled now: the first state does not build one
        self._workspaces: list = self._new_workspaces()
        self._same_models = weakref.WeakSet()   # other Robot objects found to hold this same model
        self.nq, self.nv, self.n = model.nq, model.nv, model.nv - 6
        self._q_shape, self._v_shape = (self.nq,), (self.nv,)
        self.lower_triangle = np.tril(np.ones((self.nv, self.nv), dtype=bool), -1)
        self.zero_velocity = np.zeros(self.nv)
        self.joint_names: list[str] = []
        self.joint_q_index: list[int] = []  # q index of a 1-DOF joint, -1 where nq != 1
        for joint_id in range(2, model.njoints):
            joint = model.joints[joint_id]
            for k in range(joint.nv):
                self.joint_names.append(model.names[joint_id] + (f"[{k}]" if joint.nv > 1 else ""))
                self.joint_q_index.append(joint.idx_q if joint.nq == 1 else -1)
        self.tau_max = self._finite_or_inf(model.effortLimit[6:])
        self.qd_max = self._finite_or_inf(model.velocityLimit[6:])
        self.q_min = np.full(self.n, -np.inf)
        self.q_max = np.full(self.n, np.inf)
        for i, iq in enumerate(self.joint_q_index):
            if iq >= 0:
                lo, hi = model.lowerPositionLimit[iq], model.upperPositionLimit[iq]
                if np.isfinite(lo) and np.isfinite(hi) and lo < hi and abs(lo) < 1e10 and abs(hi) < 1e10:
                    self.q_min[i], self.q_max[i] = lo, hi

    @staticmethod
    def _core_model(model: pin.Model, name: str):
        """``model`` (gravity included) copied once into the core, where every state's rigid-body
        quantities are computed: pinocchio's text archive, loaded by pinocchio's C++ library.
        Later changes to ``robot.model`` are not seen by the core."""
        try:
            return _core.RigidBodyModel(model.saveToString())
        except (RuntimeError, ValueError) as err:
            raise QpwbcError(f"cannot copy the model into the core: {err}", "robot", name) from None

    @staticmethod
    def _finite_or_inf(limits) -> np.ndarray:
        """Model limits with pinocchio's "none" markers (0, huge) replaced by ``inf``."""
        limits = np.array(limits, dtype=float)
        limits[(limits <= 0) | (limits > 1e10)] = np.inf
        return limits

    @classmethod
    def load(cls, name_or_urdf: str, gravity: bool = False) -> "Robot":
        """Load ``talos``, ``g1``, ``icub``, ``romeo``, ``sample_humanoid`` or a URDF path.

        The root gets a free-flyer joint (``root_joint``); meshes are not loaded (dynamics only).
        Gravity is off by default (free space); ``gravity=True`` sets ``g = (0, 0, -9.81)`` m/s^2.
        """
        if name_or_urdf == "sample_humanoid":
            return cls(pin.buildSampleModelHumanoid(), name_or_urdf, gravity)
        if name_or_urdf == "space_manipulator":
            return cls(space_manipulator_model(), name_or_urdf, gravity)
        if name_or_urdf in BUILTIN_URDFS:
            path = example_robot_data_dir() / BUILTIN_URDFS[name_or_urdf]
        elif str(name_or_urdf).endswith(".urdf"):
            path = Path(name_or_urdf)
            if not path.is_file():
                raise QpwbcError(f"URDF file not found: {path}", "robot")
        else:
            raise QpwbcError(
                f"unknown robot '{name_or_urdf}': expected one of {', '.join(BUILTIN_NAMES)} "
                f"or a path to a .urdf file{suggest(str(name_or_urdf), BUILTIN_NAMES)}", "robot")
        try:
            model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
        except (RuntimeError, ValueError) as err:
            raise QpwbcError(f"cannot parse URDF {path}: {err}", "robot") from None
        return cls(model, name_or_urdf if name_or_urdf in BUILTIN_URDFS else path.stem, gravity, path)

    # --- names -----------------------------------------------------------------------------
    def frame_id(self, name: str, field: str = "frame") -> int:
        """Index of frame ``name``; a located error with a suggestion when there is none."""
        if not self.model.existFrame(name):
            names = [f.name for f in self.model.frames]
            raise QpwbcError(f"unknown frame '{name}'{suggest(name, names)}", field)
        return self.model.getFrameId(name)

    def joint_index(self, name: str, field: str = "joint") -> int:
        """Index of actuated joint ``name`` in ``Gamma`` (and in ``v[6:]``)."""
        if name not in self.joint_names:
            raise QpwbcError(f"unknown joint '{name}'{suggest(name, self.joint_names)}", field)
        return self.joint_names.index(name)

    def acquire_workspace(self):
        """A core sample (with its own C++ pinocchio ``Data``) no live :class:`State` uses: a
        :class:`~qpwbc.dynamics.Workspace`. Creating one costs ~0.2 ms on Talos, so the robot makes
        :data:`WORKSPACE_BATCH` when it is built and an empty pool makes as many at once: a control
        loop holds the last step's state while it computes the next, and finds one ready at every
        step. A state puts its workspace back in the pool (``_workspaces``) when it is freed."""
        if not self._workspaces:
            self._workspaces.extend(self._new_workspaces())
        return self._workspaces.pop()

    def _new_workspaces(self) -> list:
        """:data:`WORKSPACE_BATCH` new workspaces, each with its own core sample."""
        return [Workspace(_core.RobotSample(self.rigid_body)) for _ in range(WORKSPACE_BATCH)]

    # --- configurations --------------------------------------------------------------------
    def neutral(self) -> np.ndarray:
        """pinocchio's neutral configuration (base at the origin, identity orientation, joints at 0).

        Joint 0 is not always inside the URDF limits: on Talos 8 joints (knees, ``arm_*_2``,
        ``arm_*_4``, grippers) sit exactly on a limit. :meth:`safe_neutral` is inside them.
        """
        return pin.neutral(self.model)

    def safe_neutral(self, margin: float = 0.1) -> np.ndarray:
        """:meth:`neutral` with every joint moved inside its URDF limits by at least ``margin`` [rad or m]:
        ``q_i = clip(0, q_min_i + margin, q_max_i - margin)``, the middle of the range where it is
        narrower than ``2 margin``. Joints without finite limits stay at 0."""
        margin = float(require_finite(margin, "margin"))
        if margin < 0:
            raise QpwbcError(f"expected a non-negative margin, got {margin}", "margin")
        q = self.neutral()
        limited = np.isfinite(self.q_min)
        index = np.asarray(self.joint_q_index)[limited]
        lo, hi = self.q_min[limited], self.q_max[limited]
        inner_lo, inner_hi = np.minimum(lo + margin, (lo + hi) / 2), np.maximum(hi - margin, (lo + hi) / 2)
        q[index] = np.clip(q[index], inner_lo, inner_hi)
        return q

    def configuration_arrays(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """``(q, v)`` as 1-D float arrays; error on another shape (values unchecked: see
        :meth:`check_configuration`)."""
        try:   # the usual case in one call: a control loop makes a state each step
            q_array, v_array = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
            if q_array.shape == self._q_shape and v_array.shape == self._v_shape:
                return q_array, v_array
        except (TypeError, ValueError):
            pass
        return self._vector(q, self.nq, "q"), self._vector(v, self.nv, "v")   # the located error

    def check_configuration(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """``(q, v)`` as 1-D float arrays; error on another shape, non-finite or unnormalised quaternion."""
        q, v = self.configuration_arrays(q, v)
        if not math.isfinite(q @ q + v @ v):   # one dot product per step; the checks below locate it
            require_finite(q, "q")
            require_finite(v, "v")
        quaternion = q[3:7]
        if abs(quaternion @ quaternion - 1.0) > 2e-6:   # |norm - 1| > 1e-6
            raise QpwbcError(
                f"base quaternion q[3:7] must have unit norm, got norm {np.linalg.norm(quaternion):.6g}", "q")
        return q, v

    @staticmethod
    def _vector(value, size: int, field: str) -> np.ndarray:
        """``value`` as a float array of shape ``(size,)``, or a located error."""
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise QpwbcError(f"expected {size} numbers, got {type(value).__name__}", field) from None
        if array.shape != (size,):
            raise QpwbcError(f"expected a 1-D array of {size} values, got shape {array.shape}", field)
        return array

    def check_state(self, state, field: str = "state") -> None:
        """Error unless ``state`` was computed on this robot's model (or an identical one, by joint and frame names)."""
        other = state.robot
        if other is self or other in self._same_models:
            return
        if (other.nq, other.nv, other.joint_names) != (self.nq, self.nv, self.joint_names) or \
                [f.name for f in other.model.frames] != [f.name for f in self.model.frames]:
            raise QpwbcError(f"a state of robot '{other.name}' (nv={other.nv}) given to a controller built for "
                             f"'{self.name}' (nv={self.nv})", field)
        self._same_models.add(other)

    def state(self, q, v, t: float = 0.0):
        """All per-step dynamics quantities at ``(q, v)`` and time ``t`` [s]: see :class:`State`."""
        if t.__class__ is not float or t - t != 0.0:   # a finite float in one test (t - t is nan for inf and nan)
            if not isinstance(t, (int, float, np.floating, np.integer)) or not math.isfinite(t):
                raise QpwbcError(f"expected a finite time [s], got {t!r}", "t")
        return State(self, q, v, t)

    def describe(self) -> dict:
        """What ``qpwbc info`` prints: sizes, mass [kg], the actuated joints with their limits
        (``None`` where the model has none) and every frame with its type and parent joint."""
        def bound(value):
            return float(value) if np.isfinite(value) else None

        model = self.model
        return {
            "robot": self.name, "nq": self.nq, "nv": self.nv, "actuated": self.n,
            "mass_kg": float(pin.computeTotalMass(model)), "gravity": self.gravity,
            "joints": [{"index": i, "name": name, "q_min": bound(self.q_min[i]), "q_max": bound(self.q_max[i]),
                        "qd_max": bound(self.qd_max[i]), "tau_max": bound(self.tau_max[i])}
                       for i, name in enumerate(self.joint_names)],
            "frames": [{"name": f.name, "type": str(f.type).rsplit(".", 1)[-1], "joint": model.names[f.parentJoint]}
                       for f in model.frames],
        }

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, nv={self.nv}, gravity={self.gravity})"
