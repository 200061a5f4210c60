"""The robust fields of a study case: its uncertainty, robust mode, gain and options.

:func:`robust_block` turns them (with the payload file's ``[uncertainty]`` table) into
the ``robust`` entry of a case definition, or raises :class:`FieldError` naming the key.
"""

from __future__ import annotations

__all__ = ["FieldError", "robust_block"]


class FieldError(ValueError):
    """A case field that is wrong only in combination with the others: names its key."""

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key


def robust_block(merged: dict, mass: float, path: str | None) -> dict | None:
    """The ``robust`` entry of a definition (``None``: a nominal case; the key stays as before).

    The uncertainty is the payload file's ``[uncertainty]`` table overridden key by key by
    the case's ``uncertainty`` (as the command-line flags override it); ``mass_scale``
    becomes an absolute mass range in kg about the case's mass.
    """
    from ..errors import CodesignError
    from ..payload.uncertainty import Uncertainty, load_uncertainty_table
    from .fields import ROBUST_OPTION_KEYS

    table = dict(load_uncertainty_table(path) or {}) if path is not None else {}
    own = merged.get("uncertainty") or {}
    if "mass" in own or "mass_scale" in own:
        table.pop("mass", None)
    if "com_box" in own or "com_radius" in own:
        table.pop("com_box", None)
        table.pop("com_radius", None)
    table.update(own)
    mode = merged.get("robust", "evaluate" if table else "none")
    if mode == "none":
        for key in ("gain", "robust_options"):
            if key in merged:
                raise FieldError(
                    key,
                    f"{key} applies to robust cases only (this case has robust = 'none' or "
                    "no uncertainty): add uncertainty = { mass_scale = [0.8, 1.2], "
                    "com_radius = 0.05 } or remove it",
                )
        return None
    if not table:
        raise FieldError(
            "robust",
            f"robust = {mode!r} needs an uncertain payload: add uncertainty = "
            "{ mass_scale = [0.8, 1.2], com_radius = 0.05 } (or an [uncertainty] table "
            "in the payload file)",
        )
    if "mass_scale" in table:
        lo, hi = table.pop("mass_scale")
        table["mass"] = [lo * mass, hi * mass]
    try:
        unc = Uncertainty.from_table(table, "uncertainty")
    except CodesignError as exc:
        raise FieldError("uncertainty", str(exc)) from None
    if unc.mass is not None and not unc.mass[0] <= mass <= unc.mass[1]:
        raise FieldError(
            "uncertainty",
            f"the uncertainty mass range [{unc.mass[0]:g}, {unc.mass[1]:g}] kg does not contain the case's mass "
            f"{mass:g} kg: give mass_scale = [0.8, 1.2] (factors on each case's mass) or widen the range",
        )
    if mode == "optimize":
        from ..formulations.robust import ROBUST_DEFAULT, robust_names

        if merged["formulation"] not in robust_names():
            raise FieldError(
                "formulation",
                f"robust = 'optimize' runs with formulation {' or '.join(map(repr, robust_names()))}, got "
                f'{merged["formulation"]!r}: set formulation = "{ROBUST_DEFAULT}" (or another of '
                "those) for the robust cases",
            )
        if merged["options"]:
            raise FieldError(
                "options",
                f"options {sorted(merged['options'])} do not apply to robust = 'optimize' (its Nelder-Mead searches "
                "take robust_options = { rounds, tol, refine, samples, max_evaluations }): move them or remove them",
            )
    options = dict(merged.get("robust_options", {}))
    wrong = sorted(set(options) - set(ROBUST_OPTION_KEYS[mode]))
    if wrong:
        raise FieldError(
            "robust_options",
            f"robust_options {wrong} do not apply to robust = {mode!r}; valid "
            f"options: {', '.join(ROBUST_OPTION_KEYS[mode])}",
        )
    return {"mode": mode, "gain": merged.get("gain", "fixed"), "uncertainty": unc.to_dict(), "options": options}
