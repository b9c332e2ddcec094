"""The one exception type qpwbc raises for bad input."""


class QpwbcError(ValueError):
    """Invalid input, located: ``file: field: what was expected``.

    ``source`` is the file (or object) the value came from, ``field`` the dotted path of the
    offending field inside it; either may be empty. ``str(err)`` is the one-line message the
    CLI prints.
    """

    def __init__(self, reason: str, field: str = "", source: str = ""):
        self.reason, self.field, self.source = reason, field, source
        super().__init__(": ".join(part for part in (source, field, reason) if part))

    def located(self, source: str = "", prefix: str = "") -> "QpwbcError":
        """The same error, attributed to ``source`` and with ``prefix`` put before the field."""
        field = ".".join(p for p in (prefix, self.field) if p).replace(".[", "[")
        return QpwbcError(self.reason, field, source or self.source)


def require_finite(value, field: str, source: str = ""):
    """Raise :class:`QpwbcError` if ``value`` holds a NaN or an infinity."""
    import numpy as np

    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise QpwbcError("expected finite numbers, got NaN or inf", field, source)
    return array


def require_between(value, field: str, low: float, high: float, source: str = "") -> float:
    """``value`` as a float if it is a finite number in ``[low, high]``, else a located :class:`QpwbcError`."""
    import math

    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
        raise QpwbcError(f"expected a number in [{low:g}, {high:g}], got {value!r}", field, source)
    number = float(value)
    if not (math.isfinite(number) and low <= number <= high):
        raise QpwbcError(f"expected a number in [{low:g}, {high:g}], got {value!r}", field, source)
    return number
