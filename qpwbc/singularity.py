"""The singularity-robust inverse's one setting, shared by both controllers (docs/theory.md, section 9).

A level whose ``rho = r / (||R||_F ||R^-1||_F)`` (``R`` a triangular factor of its matrix in the
dynamically consistent metric) falls below ``band`` is damped with
``lambda^2 = max(0, band^2 a - h)`` (``a``, ``h``: the arithmetic and harmonic means of its squared
singular values); the definition lives in the core (``cpp/singularity_robust.hpp``).
"""
from __future__ import annotations

from . import _core
from .errors import require_between

#: rho below which a level is damped: every level of the shipped scenarios stays above 0.06 on
#: random states, a near-singular one falls through it (docs/theory.md, section 9)
DEFAULT_BAND = 1e-2
#: the widest band accepted: beyond it a generic level is damped (rho of a posture level is 0.15)
MAX_BAND = 0.5


def robustness(band: float) -> _core.SingularityRobustness:
    """The core's settings for ``band`` (in [0, 1); 0: never damped)."""
    settings = _core.SingularityRobustness()
    settings.band = require_between(band, "band", 0.0, MAX_BAND)
    return settings
