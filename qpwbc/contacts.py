"""Rigid contacts with the world (docs/theory.md, section 11).

A contact holds a frame of the robot fixed in the world: the dynamics and the contact are

    A qdd + h = S^T Gamma + J_c^T f,     J_c qdd + Jdot_c v = 0,

with ``f`` the contact forces, LOCAL_WORLD_ALIGNED at each contact frame (force [N], then, for a
surface contact, the torque about the frame origin [N m], world axes). Kinds:

- ``"surface"``: the frame's whole motion is held (6 rows), e.g. a gripper closed on a handrail;
- ``"point"``: the frame origin's position is held (3 rows), e.g. a fingertip.

A contact is bilateral (a grasp: ``f`` has no sign) or unilateral, with a normal-force bound, a
friction pyramid and, on a surface, centre-of-pressure and yaw-torque bounds (:class:`Contact`):
the cascade holds them as rows on ``f`` (relaxable: a contact that cannot hold slips, and the
least violation says by how much), the analytic controller reports them, and ``cmd.constraints``
has one report per unilateral contact, ``contact <name>``. Several contacts may pin a base
direction twice (two feet, two points: only the rotation about the line through them is free):
the legs then form a closed chain, the joints move in a subspace and the forces have an internal
part the motion does not fix, carried by internal joint torques (docs/theory.md section 11; the
analytic controller takes the least torque, the cascade moves them when a limit binds). Both controllers work on the
contact-consistent system (``Gamma = A_c qdd_r + h_c`` with one contact; the support-consistent
reduction of Sentis and Khatib), and ``cmd.forces`` are the forces the command implies. A force
task needs its contact to be the only one. Pass a
:class:`Contacts` (or a list of :class:`Contact`) as ``contacts=`` to
:class:`~qpwbc.analytic.AnalyticController` and :class:`~qpwbc.cascade.QPController`, or declare
them in a task file's ``contacts:`` section.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _core
from .errors import QpwbcError, require_between, require_finite

KINDS = ("surface", "point")
#: rows of J_c (and of f) per kind
ROWS = {"surface": 6, "point": 3}
#: the most contact rows a controller holds (the core's kMaxContactRows)
MAX_ROWS = 24


@dataclass(frozen=True)
class Contact:
    """A rigid contact of the robot's frame ``frame`` with the world, of kind ``"surface"`` (6 rows)
    or ``"point"`` (3 rows); ``name`` defaults to the frame's.

    Bilateral by default (a grasp: ``f`` has no sign). ``unilateral=True`` (a hand on a wall, a foot
    on the ground) adds rows the cascade holds and the analytic controller reports, in the contact's
    axes ``(t_1, t_2, n)``: the frame's world axes at each state (``n`` its z axis), or for a point
    ``normal`` (world) with tangents completing it:

    - ``n . f >= min_normal`` [N];
    - ``mu`` (friction coefficient): the pyramid of ``facets`` sides inscribed in the cone
      ``|f_t| <= mu n . f``;
    - surface, ``cop = (x_min, x_max, y_min, y_max)`` [m]: the centre of pressure
      ``(-tau . t_2, tau . t_1) / n . f`` (about the frame origin) inside that rectangle;
    - surface, ``yaw`` [m]: ``|tau . n| <= yaw n . f``.
    """

    frame: str
    kind: str = "surface"
    name: str = ""
    unilateral: bool = False
    mu: float | None = None
    facets: int = 4
    min_normal: float = 0.0
    normal: tuple | None = None
    cop: tuple | None = None
    yaw: float | None = None


class Contacts:
    """The contacts a controller holds: ``items`` (:class:`Contact`), ``names``, ``frame_ids``,
    ``rows`` (each contact's slice of ``f``), ``size`` (nc) and ``core`` (``qpwbc._core.ContactSet``,
    ``None`` without contacts). Errors are located at ``contacts[i].field``."""

    def __init__(self, robot, contacts=()):
        self.items = list(contacts)
        self.names, self.frame_ids, self.rows, core, at = [], [], [], [], 0
        for i, contact in enumerate(self.items):
            where = f"contacts[{i}]"
            if not isinstance(contact, Contact):
                raise QpwbcError(f"expected a qpwbc.contacts.Contact, got {type(contact).__name__}", where)
            if contact.kind not in KINDS:
                raise QpwbcError(f"expected one of {KINDS}, got {contact.kind!r}", f"{where}.kind")
            frame_id = robot.frame_id(contact.frame, f"{where}.frame")
            if robot.model.frames[frame_id].parentJoint == 0:
                raise QpwbcError(f"frame '{contact.frame}' is fixed to the world, not to the robot", f"{where}.frame")
            name = contact.name or contact.frame
            if name in self.names:
                raise QpwbcError(f"two contacts are named '{name}': give them distinct names", f"{where}.name")
            if frame_id in self.frame_ids:
                raise QpwbcError(f"frame '{contact.frame}' already has a contact", f"{where}.frame")
            rows = ROWS[contact.kind]
            if at + rows > MAX_ROWS:
                raise QpwbcError(f"the contacts would have {at + rows} rows: at most {MAX_ROWS} (four surface "
                                 "contacts)", where)
            item = _core.Contact()
            item.name, item.frame, item.kind = name, frame_id, getattr(_core.ContactKind, contact.kind)
            item.limits = _limits(contact, where)
            core.append(item)
            self.names.append(name)
            self.frame_ids.append(frame_id)
            self.rows.append(slice(at, at + rows))
            at += rows
        self.size = at
        self.core = _core.ContactSet(core) if core else None

        #: the names of the unilateral contacts, the order of their reports
        self.limited = [name for name, c in zip(self.names, self.items) if c.unilateral]

    def __len__(self) -> int:
        return len(self.items)

    def check_force_task(self, task, field: str) -> None:
        """A located error (``field``) unless the force task ``task`` acts at one of these contacts, of
        the kind its size says (3 values: a point, 6: a surface)."""
        held = {item.frame: item for item in self.items}
        if task.frame in held and len(self.items) > 1:
            raise QpwbcError("a force task needs its contact to be the only one: with several, the forces have an "
                             "internal part the motion does not fix", field)
        if task.frame not in held:
            raise QpwbcError(f"a force task on frame '{task.frame}', which has no contact (contacts: "
                             f"{self.describe()})", field)
        if held[task.frame].kind != task.kind:
            raise QpwbcError(f"{task.size} force values ask for a {task.kind} contact, but '{task.frame}' has a "
                             f"{held[task.frame].kind} contact", field)

    def check_stack(self, stack) -> None:
        """:meth:`check_force_task` for every force task of ``stack`` (errors at ``<task>.frame``)."""
        from .tasks import ForceTask

        for task in stack.tasks:
            if isinstance(task, ForceTask):
                self.check_force_task(task, f"{task.name}.frame")

    def jacobian(self, state) -> np.ndarray:
        """``J_c`` (nc x nv) at ``state``: each contact's LOCAL_WORLD_ALIGNED frame Jacobian rows."""
        return np.vstack([state.frame_jacobian(f)[:s.stop - s.start] for f, s in zip(self.frame_ids, self.rows)]
                         or [np.zeros((0, state.robot.nv))])

    def drift(self, state) -> np.ndarray:
        """``Jdot_c v`` (nc) at ``state``: the contact frames' classical accelerations at ``qdd = 0``."""
        return np.concatenate([state.frame_drift(f)[:s.stop - s.start] for f, s in zip(self.frame_ids, self.rows)]
                              or [np.zeros(0)])

    def by_name(self, forces) -> dict[str, np.ndarray]:
        """``forces`` (nc) split per contact name."""
        return {name: np.asarray(forces)[s] for name, s in zip(self.names, self.rows)}

    def describe(self) -> str:
        return ", ".join(f"{n} ({c.kind}, {c.frame})" for n, c in zip(self.names, self.items)) or "none"


def _limits(contact: Contact, where: str) -> _core.ContactLimits:
    """The core's limits of ``contact``, or a located error (``where.field``)."""
    limits = _core.ContactLimits()
    given = {key: getattr(contact, key) for key in ("mu", "normal", "cop", "yaw")}
    if not contact.unilateral:
        for key, value in {**given, "min_normal": contact.min_normal or None}.items():
            if value is not None:
                raise QpwbcError("a bilateral contact (a grasp) takes no limit: set unilateral", f"{where}.{key}")
        return limits
    limits.unilateral = True
    limits.min_normal = require_between(contact.min_normal, f"{where}.min_normal", 0.0, np.inf)
    if contact.mu is not None:
        limits.mu = require_between(contact.mu, f"{where}.mu", 0.0, np.inf)
    if not (isinstance(contact.facets, int) and not isinstance(contact.facets, bool) and contact.facets >= 3):
        raise QpwbcError(f"expected a whole number >= 3, got {contact.facets!r}", f"{where}.facets")
    limits.facets = contact.facets
    point = contact.kind == "point"
    for key in ("cop", "yaw"):
        if point and given[key] is not None:
            raise QpwbcError("a point contact has no centre of pressure or yaw torque", f"{where}.{key}")
    if contact.normal is not None:
        if not point:
            raise QpwbcError("a surface contact's normal is its frame's z axis", f"{where}.normal")
        normal = require_finite(contact.normal, f"{where}.normal").ravel()
        if normal.shape != (3,) or np.linalg.norm(normal) < 1e-9:
            raise QpwbcError(f"expected a non-zero 3-vector (world), got {contact.normal!r}", f"{where}.normal")
        limits.has_normal, limits.normal = True, normal / np.linalg.norm(normal)
    if contact.cop is not None:
        cop = require_finite(contact.cop, f"{where}.cop").ravel()
        if cop.shape != (4,):
            raise QpwbcError(f"expected (x_min, x_max, y_min, y_max) [m], got {contact.cop!r}", f"{where}.cop")
        if not (cop[0] < cop[1] and cop[2] < cop[3]):
            raise QpwbcError(f"an empty rectangle: expected x_min < x_max and y_min < y_max, got {tuple(cop)}",
                             f"{where}.cop")
        limits.has_cop = True
        limits.cop_x_min, limits.cop_x_max, limits.cop_y_min, limits.cop_y_max = (float(x) for x in cop)
    if contact.yaw is not None:
        limits.yaw = require_between(contact.yaw, f"{where}.yaw", 0.0, np.inf)
    return limits


def contact_reports(core_reports, names) -> list:
    """:class:`~qpwbc.command.ConstraintReport` of each unilateral contact's core report (``names``:
    :attr:`Contacts.limited`), named ``contact <name>``."""
    from .command import ConstraintReport

    return [ConstraintReport(f"contact {name}", r.active, r.violated, r.violation) for name, r in zip(names, core_reports)]


def checked_contacts(contacts, robot, base) -> Contacts:
    """``contacts`` as :class:`Contacts` of ``robot``: ``None`` (none), a :class:`Contacts` or a list of
    :class:`Contact`; an error for anything else, and for contacts with an actuated ``base``."""
    if contacts is None:
        contacts = Contacts(robot)
    elif isinstance(contacts, (list, tuple)):
        contacts = Contacts(robot, contacts)
    elif not isinstance(contacts, Contacts):
        raise QpwbcError(f"expected a list of qpwbc.contacts.Contact, got {type(contacts).__name__}", "contacts")
    if contacts.size and base.kind != "free_floating":
        raise QpwbcError(f"contacts need a free-floating base, got a {base.kind} base", "contacts")
    return contacts
