"""The ``problem`` record of a design file: everything that rebuilds a :class:`~.problem.Problem`.

Written by :meth:`Evaluation.to_dict <casadi_codesign.cost.problem.Evaluation.to_dict>`
(and so by ``optimize --json`` and ``evaluate --json``); read back by
:mod:`casadi_codesign.design_file`, which documents the format.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

__all__ = [
    "DESIGN_FORMAT",
    "canonical_json",
    "file_sha256",
    "payload_content_sha256",
    "problem_record",
    "problem_sha256",
]

#: Value of ``problem["format"]``; another format is refused with the version found.
DESIGN_FORMAT = "casadi-codesign problem 1"


def canonical_json(obj) -> str:
    """Sorted-key, compact JSON of ``obj`` (numpy values converted): what is hashed."""
    from ..files import to_jsonable

    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"))


def problem_sha256(problem) -> str:
    """SHA-256 (hex) of the canonical JSON of ``problem.describe()``."""
    return hashlib.sha256(canonical_json(problem.describe()).encode()).hexdigest()


def file_sha256(path: Path) -> str:
    """SHA-256 (hex) of a file's content."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def payload_content_sha256(path: Path) -> str:
    """SHA-256 of a payload file's parsed content: a TOML file's tables as canonical JSON, other files' bytes.

    Comments, spacing and key order of a TOML file do not change it; any value does.
    """
    path = Path(path)
    if path.suffix.lower() == ".toml":
        import tomllib

        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError):
            return file_sha256(path)
        return hashlib.sha256(canonical_json(data).encode()).hexdigest()
    return file_sha256(path)


def _payload_entry(payload) -> dict:
    source = str(payload.source)
    if source.startswith("preset:"):
        return {"preset": source.split(":", 1)[1]}
    if source == "polygon":
        return {"polygon": payload.outline.tolist(), "thickness": payload.thickness, "name": payload.name}
    path = Path(source).resolve()
    try:
        digest, content = file_sha256(path), payload_content_sha256(path)
    except OSError:
        digest = content = None  # the file is gone: the record says so and load_design refuses it
    return {"path": str(path), "sha256": digest, "content_sha256": content}


def problem_record(problem) -> dict:
    """The ``problem`` entry of a design file (format: :mod:`casadi_codesign.design_file`), JSON-ready."""
    return {
        "format": DESIGN_FORMAT,
        "payload": _payload_entry(problem.payload),
        "payload_mass": problem.payload.mass,
        "modules": problem.n_modules,
        "module": dataclasses.asdict(problem.module),
        "weights": dataclasses.asdict(problem.weights),
        "disturbance": problem.disturbance,
        "clearance": problem.clearance,
        "actuation": problem.actuation,
        "problem_sha256": problem_sha256(problem),
        "description": problem.describe(),
    }
