"""The schema of task (scenario) and constraint files, as pydantic models.

Every model forbids unknown keys and non-finite numbers; defaults and units are in the field
descriptions (the README's reference table is this file, rendered).
"""
from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

from .errors import QpwbcError
from .schedule import ACTIONS, Configuration, Request, Timeline
from .singularity import MAX_BAND

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec6 = Annotated[list[float], Field(min_length=6, max_length=6)]
Gain = Union[Annotated[float, Field(ge=0)], list[Annotated[float, Field(ge=0)]]]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


#: the longest simulated time a file or ``--duration`` may ask for [s]
MAX_DURATION = 600.0


class TumbleSpec(Strict):
    """The target turns at a constant rate about an axis through a centre, as a point on a tumbling body."""

    centre_offset: Vec3 = Field(description="the rotation centre, from the target point [m]")
    axis: Vec3 = Field(description="rotation axis (normalised; not zero)")
    rate: float = Field(description="angular rate [rad/s]")


class PositionTarget(Strict):
    """A position target; not given, the initial position holds. ``position`` and ``offset`` exclude each other."""

    position: Vec3 | None = Field(None, description="absolute position [m] (world, or in the reference frame)")
    offset: Vec3 | None = Field(None, description="displacement from the initial position [m]")
    tumble: TumbleSpec | None = Field(None, description="move the target as a point of a body tumbling about "
                                                       "a fixed centre (position tasks only)")


class OrientationTarget(Strict):
    """An orientation target; not given, the initial orientation holds. ``rpy`` and ``rpy_offset`` exclude each other."""

    rpy: Vec3 | None = Field(None, description="absolute orientation, roll-pitch-yaw [rad]")
    rpy_offset: Vec3 | None = Field(None, description="rotation applied to the initial orientation, rpy [rad]")


class PoseTarget(PositionTarget, OrientationTarget):
    """A position and/or orientation target; what is not given holds its initial value."""


class TaskBase(Strict):
    name: str | None = Field(None, description="label in reports (default: the frame or type)")
    kp: Gain = Field(10.0, description="stiffness [1/s^2], one value or one per axis")
    kd: Gain | None = Field(None, description="damping [1/s]; default 2 sqrt(kp)")
    weight: float = Field(1.0, gt=0, description="weight of the task's rows inside its level")
    mask: list[bool] | None = Field(None, description="axes kept (linear then angular), default all")
    active: bool = Field(True, description="starts switched on; false: off until a schedule entry activates it")

    @property
    def label(self) -> str:
        """The task's name in reports: ``name``, else its frame, else its type."""
        return self.name or getattr(self, "frame", None) or self.type


class FrameTaskSpec(TaskBase):
    type: Literal["frame"]
    frame: str = Field(description="frame name in the model")
    reference: str | None = Field(None, description="express the task relative to this frame (default: world)")
    target: PoseTarget = Field(default_factory=PoseTarget)


class PositionTaskSpec(FrameTaskSpec):
    type: Literal["position"]
    target: PositionTarget = Field(default_factory=PositionTarget)


class OrientationTaskSpec(FrameTaskSpec):
    type: Literal["orientation"]
    target: OrientationTarget = Field(default_factory=OrientationTarget)


class BaseOrientationSpec(TaskBase):
    type: Literal["base_orientation"]
    target: OrientationTarget = Field(default_factory=OrientationTarget)


class JointsSpec(TaskBase):
    type: Literal["joints", "posture"]
    joints: dict[str, float] = Field(default_factory=dict,
                                     description="joint targets [rad]; 'joints' tasks act on these joints only, "
                                                 "'posture' on all (the others hold their initial value)")
    offset: bool = Field(False, description="targets are offsets from the initial positions")


class ComSpec(TaskBase):
    type: Literal["com"]
    target: PositionTarget = Field(default_factory=PositionTarget)


class ForceSpec(Strict):
    """A desired force at a contact (no gain: the force is commanded)."""

    type: Literal["force"]
    name: str | None = Field(None, description="label in reports (default: <frame>_force)")
    frame: str = Field(description="a frame of the scenario's contacts")
    force: list[float] = Field(min_length=3, max_length=6, description="[N] (3: a point contact), or force [N] "
                                                                        "and torque [N m] (6: a surface); world axes")
    weight: float = Field(1.0, gt=0, description="weight of the task's rows inside its level")
    mask: list[bool] | None = Field(None, description="axes kept, default all")
    active: bool = Field(True, description="starts switched on; false: off until a schedule entry activates it")

    @property
    def label(self) -> str:
        return self.name or f"{self.frame}_force"


TaskSpec = Annotated[Union[FrameTaskSpec, PositionTaskSpec, OrientationTaskSpec, BaseOrientationSpec, JointsSpec,
                           ComSpec, ForceSpec], Field(discriminator="type")]


class LevelSpec(Strict):
    name: str | None = None
    tasks: list[TaskSpec] = Field(min_length=1)
    band: float | None = Field(None, ge=0.0, le=MAX_BAND, description=(
        "this level's damping band: damped least squares while rho = r / (||R|| ||R^-1||) < band "
        "(docs/theory.md section 9); default: the controller's, 0.01"))


class InitialSpec(Strict):
    joints: dict[str, float] = Field(default_factory=dict, description="joint positions [rad], others 0")
    base_position: Vec3 = Field([0.0, 0.0, 0.0], description="[m]")
    base_rpy: Vec3 = Field([0.0, 0.0, 0.0], description="[rad]")
    base_velocity: Vec6 = Field([0.0] * 6, description="base twist (linear, angular) in the base frame [m/s, rad/s]")
    joint_velocities: dict[str, float] = Field(default_factory=dict, description="[rad/s], others 0")


class ScheduleEntry(Strict):
    """One timed task change: ``{at: 1.0, deactivate: left_hand, ramp: 0.2}``; exactly one of
    ``activate``, ``deactivate``, ``move`` (with ``level``)."""

    at: float = Field(ge=0, description="when the change starts [s]")
    ramp: float = Field(0.2, ge=0, description="blend time from the old stack to the new one [s]; 0: a step")
    activate: str | None = Field(None, description="task switched on, at its declared level")
    deactivate: str | None = Field(None, description="task switched off")
    move: str | None = Field(None, description="active task moved to the declared level `level`")
    level: int | None = Field(None, description="index of a declared level, for `move`")

    @model_validator(mode="after")
    def _one_action(self):
        given = [action for action in ACTIONS if getattr(self, action) is not None]
        if len(given) != 1:
            raise PydanticCustomError("schedule_entry", "expected exactly one of {actions}, got {given}",
                                      {"actions": ", ".join(ACTIONS), "given": " and ".join(given) or "none"})
        if (self.level is None) == (given[0] == "move"):
            raise PydanticCustomError("schedule_entry", "expected 'level' with 'move', and only with it")
        return self

    @property
    def request(self) -> Request:
        action = next(action for action in ACTIONS if getattr(self, action) is not None)
        return Request(getattr(self, action), action, self.level)


class FreeFloatingSpec(Strict):
    """Nothing acts on the base: w = 0 (the default)."""

    kind: Literal["free_floating"]


BoxBound = Annotated[list[float | None], Field(min_length=6, max_length=6)]


class WrenchBoxSpec(Strict):
    """An ideal six-axis actuator: lower <= w <= upper per axis, w in the base frame; null: unbounded."""

    kind: Literal["wrench_box"]
    lower: BoxBound = Field([None] * 6, description="force x y z [N], torque x y z [N m]; null: unbounded")
    upper: BoxBound = Field([None] * 6, description="force x y z [N], torque x y z [N m]; null: unbounded")


class ThrusterSpec(Strict):
    """One thruster or rotor, in the base frame: w += u [d; p x d + c d], min_thrust <= u <= max_thrust."""

    name: str | None = Field(None, description="label in reports (default thruster_i)")
    position: Vec3 = Field(description="p, where it pushes, base frame [m]")
    direction: Vec3 = Field(description="d, the direction of its thrust (normalised; not zero)")
    torque_coefficient: float = Field(0.0, description="c [m]: drag torque c u along d; its sign is the spin "
                                                         "(+: counter-clockwise about d)")
    min_thrust: float = Field(0.0, ge=0, description="[N], >= 0: a thruster only pushes")
    max_thrust: float = Field(gt=0, description="[N]")


class ThrustersSpec(Strict):
    """w = B u with one column of B per thruster."""

    kind: Literal["thrusters"]
    geometry: str = Field("", description="where the thruster geometry comes from (free text)")
    thrusters: list[ThrusterSpec] = Field(min_length=1)


BaseSpec = Annotated[Union[FreeFloatingSpec, WrenchBoxSpec, ThrustersSpec], Field(discriminator="kind")]


class ContactSpec(Strict):
    """A rigid contact: the frame is held where it starts (qpwbc.contacts)."""

    frame: str = Field(description="the robot's frame held fixed in the world")
    kind: Literal["surface", "point"] = Field("surface", description="surface: its whole motion held, force and "
                                                                      "torque (6 rows); point: its origin, force (3)")
    name: str | None = Field(None, description="label in reports (default: the frame's name)")
    unilateral: bool = Field(False, description="false: a grasp (no sign on f); true: the limits below hold")
    min_normal: float = Field(0.0, ge=0, description="n . f >= min_normal [N] (unilateral)")
    mu: float | None = Field(None, ge=0, description="friction coefficient: a pyramid inscribed in |f_t| <= mu n . f")
    facets: int = Field(4, ge=3, description="sides of the friction pyramid")
    normal: Vec3 | None = Field(None, description="point contacts: the normal (world; default the frame's z axis)")
    cop: Annotated[list[float], Field(min_length=4, max_length=4)] | None = Field(
        None, description="surface: centre-of-pressure rectangle [x_min, x_max, y_min, y_max] in the frame's x, y [m]")
    yaw: float | None = Field(None, ge=0, description="surface: |tau . n| <= yaw n . f [m]")


class ScenarioSpec(Strict):
    description: str = ""
    robot: str = Field(description="talos, g1, icub, romeo, sample_humanoid or a URDF path")
    gravity: bool = Field(False, description="g = -9.81 m/s^2 along z; off: free space")
    dt: float = Field(0.002, gt=0, le=0.1, description="control period [s]")
    substeps: int = Field(1, ge=1, le=100, description="integrator steps per control period")
    duration: float = Field(2.0, gt=0, le=MAX_DURATION, description="simulated time [s], at least one dt")
    constraints: list[str] | str | None = Field(None, description="constraint files: names in constraints/ or paths")
    initial: InitialSpec = Field(default_factory=InitialSpec)
    base: BaseSpec = Field(default_factory=lambda: FreeFloatingSpec(kind="free_floating"),
                           description="what acts on the floating base (qpwbc.base)")
    contacts: list[ContactSpec] = Field(default_factory=list, description="rigid contacts with the world "
                                                                            "(qpwbc.contacts), 24 rows at most")
    levels: list[LevelSpec] = Field(min_length=1, description="priority levels, highest first")
    schedule: list[ScheduleEntry] = Field(default_factory=list, description="task changes during the run, in time order")

    @model_validator(mode="after")
    def _schedule_fits_the_levels(self):
        """Replay the schedule on the declared tasks (:class:`qpwbc.schedule.Timeline`): unknown tasks,
        level indices, time order, overlapping ramps and an emptied stack are located errors."""
        tasks = [(k, task) for k, level in enumerate(self.levels) for task in level.tasks]
        try:
            timeline = Timeline(Configuration.start([t.label for _, t in tasks], [k for k, _ in tasks],
                                                    [t.label for _, t in tasks if not t.active], "levels"))
            for i, entry in enumerate(self.schedule):
                timeline.add(entry.request, entry.ramp, entry.at, f"schedule[{i}]")
        except QpwbcError as err:   # pydantic locates a model's own errors at its root: carry the field
            raise PydanticCustomError("located", "{reason}", {"reason": err.reason, "field": err.field}) from None
        return self



class TorqueLimitsSpec(Strict):
    type: Literal["torque_limits"]
    scale: float = Field(1.0, gt=0, description="factor on the model's effort limits")
    overrides: dict[str, Annotated[float, Field(gt=0)]] = Field(default_factory=dict, description="[N m] per joint")
    disabled: list[str] = Field(default_factory=list, description="joints left unbounded")


class VelocityLimitsSpec(Strict):
    type: Literal["joint_velocity_limits"]
    scale: float = Field(1.0, gt=0, description="factor on the model's velocity limits")
    overrides: dict[str, Annotated[float, Field(gt=0)]] = Field(default_factory=dict, description="[rad/s] per joint")
    disabled: list[str] = Field(default_factory=list)


class PositionLimitsSpec(Strict):
    type: Literal["joint_position_limits"]
    margin: float = Field(0.0, ge=0, description="distance kept inside the URDF limits [rad]")
    qdd_max: float = Field(50.0, gt=0, description="deceleration assumed for viability [rad/s^2]")
    overrides: dict[str, Annotated[float, Field(gt=0)]] = Field(default_factory=dict,
                                                               description="qdd_max per joint [rad/s^2]")
    disabled: list[str] = Field(default_factory=list)


ConstraintSpec = Annotated[Union[TorqueLimitsSpec, VelocityLimitsSpec, PositionLimitsSpec], Field(discriminator="type")]


class ConstraintFileSpec(Strict):
    description: str = ""
    constraints: list[ConstraintSpec] = Field(default_factory=list)


TAGS = {"frame", "position", "orientation", "base_orientation", "joints", "posture", "com", "force",
        "free_floating", "wrench_box", "thrusters",
        "torque_limits", "joint_velocity_limits", "joint_position_limits"}
