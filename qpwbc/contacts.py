"""Rigid contacts with the world (docs/theory.md, section 11).

A contact holds a frame of the robot fixed in the world: the dynamics and the contact are

    A qdd + h = S^T Gamma + J_c^T f,     J_c qdd + Jdot_c v = 0,

with ``f`` the contact forces, LOCAL_WORLD_ALIGNED at each contact frame (force [N], then, for a
surface contact, the torque about the frame origin [N m], world axes). Kinds:

- ``"surface"``: the frame's whole motion is held (6 rows), e.g. a gripper closed on a handrail;
- ``"point"``: the frame origin's position is held (3 rows), e.g. a fingertip.

Contacts are bilateral: ``f`` has no sign constraint. For now a controller holds one contact: its
rows pin independent directions of the base (``J_cb``, the base block of ``J_c``, has full row
rank), so the contact forces follow from the motion. Two contacts pin some base direction twice
(two points leave only the rotation about the line through them) and carry internal forces that
no motion reveals; they are refused with a located error. Both controllers then work on the
contact-consistent system ``x = qdd_r``, ``Gamma = A_c x + h_c`` (the support-consistent
reduction of Sentis and Khatib), and ``cmd.forces`` are the forces the command implies. Pass a
:class:`Contacts` (or a list of :class:`Contact`) as ``contacts=`` to
:class:`~qpwbc.analytic.AnalyticController` and :class:`~qpwbc.cascade.QPController`, or declare
them in a task file's ``contacts:`` section.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _core
from .errors import QpwbcError

KINDS = ("surface", "point")
#: rows of J_c (and of f) per kind
ROWS = {"surface": 6, "point": 3}
#: the most contacts a controller holds for now (see the module docstring)
MAX_CONTACTS = 1


@dataclass(frozen=True)
class Contact:
    """A bilateral rigid contact of the robot's frame ``frame`` with the world, of kind ``"surface"``
    (6 rows) or ``"point"`` (3 rows); ``name`` defaults to the frame's."""

    frame: str
    kind: str = "surface"
    name: str = ""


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
            name = contact.name or contact.frame
            if name in self.names:
                raise QpwbcError(f"two contacts are named '{name}': give them distinct names", f"{where}.name")
            if frame_id in self.frame_ids:
                raise QpwbcError(f"frame '{contact.frame}' already has a contact", f"{where}.frame")
            if i >= MAX_CONTACTS:
                raise QpwbcError(f"a second contact: at most {MAX_CONTACTS} is supported for now (two contacts carry "
                                 "internal forces no motion determines)", where)
            rows = ROWS[contact.kind]
            item = _core.Contact()
            item.name, item.frame, item.kind = name, frame_id, getattr(_core.ContactKind, contact.kind)
            core.append(item)
            self.names.append(name)
            self.frame_ids.append(frame_id)
            self.rows.append(slice(at, at + rows))
            at += rows
        self.size = at
        self.core = _core.ContactSet(core) if core else None

    def __len__(self) -> int:
        return len(self.items)

    def prepare(self, state) -> None:
        """Sample the contact frames at ``state`` (the core reads their Jacobians and drifts)."""
        if self.frame_ids:
            state.sample_frames(self.frame_ids)

    def jacobian(self, state) -> np.ndarray:
        """``J_c`` (nc x nv) at ``state``: each contact's LOCAL_WORLD_ALIGNED frame Jacobian rows."""
        self.prepare(state)
        return np.vstack([state.frame_jacobian(f)[:s.stop - s.start] for f, s in zip(self.frame_ids, self.rows)]
                         or [np.zeros((0, state.robot.nv))])

    def drift(self, state) -> np.ndarray:
        """``Jdot_c v`` (nc) at ``state``: the contact frames' classical accelerations at ``qdd = 0``."""
        self.prepare(state)
        return np.concatenate([state.frame_drift(f)[:s.stop - s.start] for f, s in zip(self.frame_ids, self.rows)]
                              or [np.zeros(0)])

    def by_name(self, forces) -> dict[str, np.ndarray]:
        """``forces`` (nc) split per contact name."""
        return {name: np.asarray(forces)[s] for name, s in zip(self.names, self.rows)}

    def describe(self) -> str:
        return ", ".join(f"{n} ({c.kind}, {c.frame})" for n, c in zip(self.names, self.items)) or "none"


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
