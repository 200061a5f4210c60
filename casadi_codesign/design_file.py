"""Design files: a JSON record of a layout that rebuilds the problem it was computed for.

``optimize --json`` and ``evaluate --json`` (and :meth:`Design.to_dict`,
:meth:`Evaluation.to_dict`) write a ``problem`` entry next to ``theta``; that entry is
everything needed to rebuild the :class:`~casadi_codesign.pipeline.Problem`:

``payload``
    ``{"preset": NAME}``, ``{"path": ABSOLUTE PATH, "sha256": HEX, "content_sha256": HEX}``
    (payload TOML or mesh file: the SHA-256 of its bytes and of its parsed content,
    :func:`~casadi_codesign.cost.record.payload_content_sha256`), or ``{"polygon": [[x, y], ...], "thickness": m,
    "name": ...}`` for a payload built in Python from its outline.
``payload_mass``
    kg, applied with :meth:`Payload.with_mass` (so a mass override is kept).
``modules``, ``module`` (every :class:`ThrustModule` field, SI units), ``weights``
(every :class:`Weights` field), ``disturbance``, ``clearance`` (m), ``actuation`` (how the
controller's commands reach the rotors, :mod:`~casadi_codesign.vehicle.actuation`; files
without it are ``"rotors"``).
``problem_sha256``, ``description``
    :meth:`Problem.describe` (payload outline, mass and inertia included) and the
    SHA-256 of its canonical JSON.

:func:`load_design` rebuilds the problem and refuses (:class:`DesignFileError`) a
payload file whose parsed content changed since the design was written (a comment or
reformatting of the payload TOML changes the bytes but not the parsed tables, and is
accepted; design files of versions that recorded no ``content_sha256`` compare the
bytes), or a rebuilt problem
whose description differs from the recorded one beyond :data:`DESCRIPTION_RTOL` (e.g.
a preset changed between package versions), naming what differs.  It also recomputes the margin at the recorded θ and
reports any disagreement with the recorded margin.

Index conventions: indices in the JSON are 0-based and named so (``binding_rotor_index``,
rotor ``k`` of module ``k // 4``); text and plots number modules and rotors from 1
("module 3 rotor 2").  Files of earlier versions (``binding_rotor`` only) still load.

Quick use::

    from casadi_codesign import load_design

    design.save("b.json")                   # or `casadi-codesign optimize --json b.json`
    loaded = load_design("b.json")
    ev = loaded.problem.evaluate(loaded.theta)
    again = loaded.design()                 # the Design, re-evaluated at the recorded θ
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cost.record import (
    DESIGN_FORMAT,
    canonical_json,
    file_sha256,
    payload_content_sha256,
    problem_record,
    problem_sha256,
)
from .errors import CodesignError, DesignFileError
from .search_status import Status, join_messages, parse_status

__all__ = ["DESIGN_FORMAT", "LoadedDesign", "problem_record", "problem_sha256", "load_design", "rebuild_problem"]

#: Relative difference between the recorded and the recomputed margin above which
#: :class:`LoadedDesign` reports a disagreement (both come from the same closed form).
MARGIN_RTOL = 1e-9


def _tuples(v):
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def _flat(obj, prefix: str = "") -> dict:
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: obj}


#: Relative tolerance of the comparison between the recorded and the rebuilt problem
#: description (payload outline, mass, inertia, module parameters): rebuilding an
#: outline re-centres it, which may change the last bits.
DESCRIPTION_RTOL = 1e-12


def _same(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
        return a == b
    return abs(a - b) <= DESCRIPTION_RTOL * max(abs(a), abs(b), 1e-300) or a == b


def _differences(recorded: dict, current: dict, limit: int = 6) -> list[str]:
    """``"key: recorded X, now Y"`` for every leaf that differs beyond :data:`DESCRIPTION_RTOL`."""
    a, b = _flat(json.loads(canonical_json(recorded))), _flat(json.loads(canonical_json(current)))
    out = []
    for k in sorted(set(a) | set(b)):
        if k == "payload.source":  # where the file was read from: its content is checked by SHA-256
            continue
        va, vb = a.get(k), b.get(k)
        if isinstance(va, list) and isinstance(vb, list):
            fa, fb = np.ravel(np.asarray(va, dtype=object)), np.ravel(np.asarray(vb, dtype=object))
            if fa.shape == fb.shape and all(_same(x, y) for x, y in zip(fa.tolist(), fb.tolist())):
                continue
        elif _same(va, vb):
            continue
        out.append(f"{k}: recorded {json.dumps(va)[:60]}, now {json.dumps(vb)[:60]}")
    if len(out) > limit:
        out = out[:limit] + [f"and {len(out) - limit} more"]
    return out


def rebuild_problem(record: dict, base_dir: str | Path | None = None, where: str = "design file"):
    """The :class:`Problem` of a ``problem`` entry; raises :class:`DesignFileError` if it changed.

    Parameters
    ----------
    record : dict
        The ``problem`` entry written by :func:`problem_record`.
    base_dir : path, optional
        Directory against which a relative payload path is resolved (the design
        file's directory).
    where : str
        Name of the file in messages.
    """
    from .cost.problem import Problem, Weights
    from .payload.geometry import Payload
    from .payload.loading import load_payload
    from .vehicle.thrust_module import ThrustModule

    if not isinstance(record, dict):
        raise DesignFileError(f"{where}: 'problem' must be a table, got {type(record).__name__}")
    fmt = record.get("format")
    if fmt != DESIGN_FORMAT:
        raise DesignFileError(
            f"{where}: problem format {fmt!r} is not {DESIGN_FORMAT!r}; write the design again with this "
            "version of casadi-codesign (optimize --json, evaluate --json)"
        )
    missing = [
        k
        for k in (
            "payload",
            "payload_mass",
            "modules",
            "module",
            "weights",
            "disturbance",
            "clearance",
            "problem_sha256",
        )
        if k not in record
    ]
    if missing:
        raise DesignFileError(f"{where}: the problem entry lacks {', '.join(missing)}")
    entry = record["payload"]
    mass = record["payload_mass"]
    try:
        if "preset" in entry:
            payload, _ = load_payload(entry["preset"], mass)
        elif "polygon" in entry:
            payload = Payload.from_polygon(
                entry["polygon"], entry["thickness"], mass, name=entry.get("name", "polygon")
            )
        elif "path" in entry:
            path = Path(entry["path"])
            if not path.is_absolute() and base_dir is not None:
                path = Path(base_dir) / path
            if not path.is_file():
                raise DesignFileError(
                    f"{where}: payload file {str(path)!r} does not exist; the design was computed for that file "
                    "(restore it, or optimize again with the payload you have)"
                )
            digest = file_sha256(path)
            same_content = entry.get("content_sha256") is not None and (
                payload_content_sha256(path) == entry["content_sha256"]
            )
            if digest != entry.get("sha256") and not same_content:
                raise DesignFileError(
                    f"{where}: payload file {str(path)!r} changed since the design was written (SHA-256 "
                    f"{digest[:12]}…, recorded {str(entry.get('sha256'))[:12]}…); the recorded θ is not a design "
                    "for the new payload: optimize again (casadi-codesign optimize --payload ... --json)"
                )
            payload, _ = load_payload(path, mass)
        else:
            raise DesignFileError(f"{where}: payload entry needs 'preset', 'path' or 'polygon', got {sorted(entry)}")
        module_record = dict(record["module"])
        # Design files written before the mount was a module parameter were computed with the ray mount.
        legacy_mount = "mount" not in module_record
        module_record.setdefault("mount", "ray")
        module = ThrustModule(**{k: _tuples(v) for k, v in module_record.items()})
        weights = Weights(**{k: _tuples(v) for k, v in record["weights"].items()})
        problem = Problem(
            payload,
            int(record["modules"]),
            module=module,
            weights=weights,
            disturbance=record["disturbance"],
            clearance=record["clearance"],
            # design files written before the actuation option were computed with every rotor commanded
            actuation=record.get("actuation", "rotors"),
        )
    except DesignFileError:
        raise
    except CodesignError as exc:
        raise DesignFileError(f"{where}: cannot rebuild the problem: {exc}") from None
    except (TypeError, KeyError, AttributeError) as exc:
        raise DesignFileError(f"{where}: malformed problem entry ({type(exc).__name__}: {exc})") from None
    if "description" in record:
        recorded = record["description"]
        if legacy_mount and isinstance(recorded, dict) and isinstance(recorded.get("module"), dict):
            recorded = {**recorded, "module": {**recorded["module"], "mount": "ray"}}
        diff = _differences(recorded, problem.describe())
    else:
        diff = [] if problem_sha256(problem) == record["problem_sha256"] else ["problem hash differs"]
    if diff:
        raise DesignFileError(
            f"{where}: the rebuilt problem differs from the one the design was computed for "
            f"({'; '.join(diff)}); optimize again with this version of casadi-codesign"
        )
    return problem


#: Keys :meth:`Design.to_dict` writes besides the evaluation's and the formulation's extras.
_DESIGN_KEYS = (
    "formulation",
    "backend",
    "evaluations",
    "wall_time",
    "seed",
    "status",
    "message",
    "budget_stopped",
    "compile_time",
    "starts",
    "binding_rotor",
    "binding_rotor_index",
)


@dataclass
class LoadedDesign:
    """A design file read back: the rebuilt problem, θ (rad) and what the file recorded."""

    path: Path
    problem: object
    theta: np.ndarray
    recorded_margin: float | None
    record: dict

    @property
    def recorded_status(self) -> tuple[Status, str] | None:
        """``(status, message)`` the file recorded (files of older versions too: :func:`.parse_status`), or ``None``."""
        if "status" not in self.record:
            return None
        status, detail = parse_status(self.record["status"])
        return status, join_messages(detail, str(self.record.get("message") or ""))

    def design(self):
        """The :class:`~casadi_codesign.cost.design.Design` the file records, re-evaluated at its θ.

        The evaluation is recomputed (QP backend, as formulations do); formulation,
        backend, evaluations, times, seed, starts, status, message and the formulation's
        extra keys are the recorded ones.  A file written by ``evaluate --json`` (no
        search) gives formulation ``"evaluate"`` and zero evaluations.
        """
        from .cost.design import Design, StartResult

        rec = self.record
        evaluation = self.problem.evaluate(self.theta, backend="qp", wrap=True)
        starts = [
            StartResult(
                theta0=np.asarray(s["theta0"], dtype=float),
                theta=np.asarray(s["theta"], dtype=float),
                margin=float(s["margin"]),
                evaluations=int(s["evaluations"]),
                iterations=int(s["iterations"]),
                success=bool(s["success"]),
                message=str(s["message"]),
                budget_stopped=bool(s.get("budget_stopped", False)),
            )
            for s in rec.get("starts") or []
        ]
        own = set(evaluation.to_dict(matrices=True)) | set(_DESIGN_KEYS)
        return Design(
            problem=self.problem,
            theta=self.theta,
            evaluation=evaluation,
            formulation=str(rec.get("formulation", "evaluate")),
            backend=str(rec.get("backend", "python")),
            evaluations=int(rec.get("evaluations", 0)),
            wall_time=float(rec.get("wall_time", 0.0)),
            seed=rec.get("seed"),
            starts=starts,
            status=rec.get("status", "ok"),
            extras={k: v for k, v in rec.items() if k not in own},
            message=str(rec.get("message") or ""),
            compile_time=float(rec.get("compile_time", 0.0)),
        )

    def check_margin(self, margin: float) -> str | None:
        """A sentence when ``margin`` (recomputed at θ) disagrees with the recorded margin, else ``None``."""
        rec = self.recorded_margin
        if rec is None or not math.isfinite(rec):
            return None
        if abs(margin - rec) <= MARGIN_RTOL * max(abs(rec), 1e-300):
            return None
        return (
            f"recomputed margin {margin:.9g} differs from the recorded {rec:.9g} "
            f"(relative {abs(margin - rec) / max(abs(rec), 1e-300):.1e} > {MARGIN_RTOL:g})"
        )


def load_design(path: str | Path) -> LoadedDesign:
    """Read a design file written by :meth:`Design.save`, ``optimize --json`` or ``evaluate --json``.

    Returns a :class:`LoadedDesign`: the rebuilt ``problem``, ``theta`` (rad), the
    recorded margin and the whole ``record``; :meth:`LoadedDesign.design` gives the
    :class:`~casadi_codesign.cost.design.Design` back.

    Raises
    ------
    DesignFileError
        Unreadable or malformed file, θ missing or not finite, a changed payload file,
        or a rebuilt problem that differs from the recorded one.
    """
    from .angles import check_radians
    from .checks import check_regular_input

    path = Path(path)
    where = f"design file {str(path)!r}"
    check_regular_input(path, "design file", DesignFileError)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise DesignFileError(f"cannot read {where}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise DesignFileError(f"{where} is not JSON ({exc})") from None
    if not isinstance(data, dict) or "problem" not in data or "theta" not in data:
        raise DesignFileError(
            f"{where} has no 'problem' and 'theta' entries: give the JSON written by "
            "`casadi-codesign optimize --json FILE` (or evaluate --json)"
        )
    problem = rebuild_problem(data["problem"], base_dir=path.parent, where=where)
    try:
        theta = check_radians(data["theta"], f"{where}: theta")
    except CodesignError as exc:
        raise DesignFileError(str(exc)) from None
    if theta.size != problem.n_modules:
        raise DesignFileError(f"{where}: theta has {theta.size} angles for {problem.n_modules} modules")
    margin = data.get("margin_closed_form", data.get("margin"))
    recorded = float(margin) if isinstance(margin, (int, float)) and not isinstance(margin, bool) else None
    return LoadedDesign(path=path, problem=problem, theta=theta, recorded_margin=recorded, record=data)
