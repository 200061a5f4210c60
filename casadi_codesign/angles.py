"""Reading attachment angles typed by a person: radians or degrees, with unit-mistake checks.

Inside the package θ is always radians.  On the command line ``--theta`` takes
radians and ``--theta-deg`` degrees; a ``--theta`` with any ``|θ| > 2π`` is refused,
since such values are almost always degrees typed into the radian option
(``--theta 90,195,345`` would otherwise be read as 5156.62°, 11172.68°, ...).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ParameterError

__all__ = ["RADIAN_LIMIT", "DEGREE_LIMIT", "check_radians", "check_degrees", "parse_angle_list", "retypable_angles"]

#: Largest accepted ``|θ|`` in radians: one turn, plus 1 mrad so that a rounded 2π (6.2832) passes.
RADIAN_LIMIT = 2 * math.pi + 1e-3
#: Largest accepted ``|θ|`` in degrees: one turn (plus the same 1 mrad, 0.057°).
DEGREE_LIMIT = 360.0 + math.degrees(1e-3)


def _as_array(values, what: str) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(f"{what} must be a list of numbers, got {values!r}") from None
    if arr.size == 0:
        raise ParameterError(f"{what} is empty; give one angle per module")
    bad = [v for v in arr.tolist() if not math.isfinite(v)]
    if bad:
        raise ParameterError(f"{what} must be finite angles, got {', '.join(map(str, bad))}")
    return arr


def check_radians(values, what: str = "theta", hint: str = "use --theta-deg for degrees") -> np.ndarray:
    """``values`` as a float array of radians; refuses non-finite values and any ``|θ| > 2π``.

    Raises
    ------
    ParameterError
        Naming the offending values, their reading in degrees, and ``hint``.
    """
    arr = _as_array(values, what)
    big = arr[np.abs(arr) > RADIAN_LIMIT]
    if big.size:
        shown = ", ".join(f"{v:g}" for v in big[:4])
        raise ParameterError(
            f"{what} is in radians, but {shown} exceed 2π = 6.2832 (as radians that is "
            f"{', '.join(f'{math.degrees(v):.2f}°' for v in big[:4])}): these look like degrees; {hint}"
        )
    return arr


def check_degrees(values, what: str = "theta in degrees") -> np.ndarray:
    """``values`` (degrees) converted to radians; refuses non-finite values and any ``|θ| > 360°``."""
    arr = _as_array(values, what)
    big = arr[np.abs(arr) > DEGREE_LIMIT]
    if big.size:
        raise ParameterError(
            f"{what} must lie within ±360°, got {', '.join(f'{v:g}' for v in big[:4])}; "
            "give each angle once around the payload (e.g. 90,195,345)"
        )
    return np.radians(arr)


def parse_angle_list(text: str, option: str, degrees: bool = False) -> np.ndarray:
    """``"0.1,1.7,3.2"`` -> radians; ``degrees=True`` reads ``"90,195,345"`` as degrees.

    ``option`` (``"--theta"``) names the source in messages.
    """
    unit, example = ("degrees", "90,195,345") if degrees else ("radians", "0.1,1.7,3.2")
    try:
        values = [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise ParameterError(f"{option} must be comma-separated {unit} like {example}; got {text!r}") from None
    if not values:
        raise ParameterError(f"{option} is empty; give comma-separated {unit} like {example}")
    if degrees:
        return check_degrees(values, option)
    return check_radians(values, option, hint=f"write them as --theta-deg {text.replace(' ', '')}")


#: Relative margin change within which a retyped layout counts as the same (:func:`retypable_angles`).
RETYPE_RTOL = 1e-7


def retypable_angles(theta, same, max_digits: int = 12) -> tuple[str, str]:
    """``(degrees, radians)`` texts of ``theta`` with the fewest decimals (at least 2 and 6) that retype.

    Each text is the comma-separated list ``--theta-deg`` / ``--theta`` read; it is
    accepted with ``d`` decimals when ``same(theta_read)`` holds for the radians that
    reading it gives back (for a layout: buildable when the original is, and the same
    margin to :data:`RETYPE_RTOL`), else one more decimal, up to ``max_digits``.  An
    optimum on a keep-out boundary needs more digits than one inside.
    """
    theta = np.asarray(theta, dtype=float).ravel()
    out = []
    for degrees, first in ((True, 2), (False, 6)):
        values = np.degrees(theta) if degrees else theta
        for d in range(first, max_digits + 1):
            text = ",".join(f"{v:.{d}f}" for v in values)
            if same(parse_angle_list(text, "theta", degrees=degrees)):
                break
        out.append(text)
    return out[0], out[1]
