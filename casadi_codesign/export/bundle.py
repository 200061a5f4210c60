"""Writing an export bundle: :func:`export_design` (and ``casadi-codesign export``).

A bundle is a folder with four files, all from one evaluation of the design's layout:

``design.json``, ``design.yaml``
    The design record (:mod:`.record`): the same content in two syntaxes.
``assembly.urdf``
    The assembly for URDF tools (:func:`.robot_files.urdf_text`).
``assembly.xml``
    The assembly for MuJoCo (:func:`.robot_files.mjcf_text`).

Everything is computed before anything is written, and every target is checked first (a
regular file or absent, not the design file itself); the files are then written atomically
one by one, and if one cannot be written the others are put back as they were: a bundle is
complete or not written.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..checks import check_distinct_paths, check_output_dir, check_output_file
from ..errors import CodesignError, OutputError, ParameterError
from ..files import atomic_write_bytes, json_text, output_target
from .assembly import assembly_of
from .record import design_record, yaml_text
from .robot_files import DEFAULT_TIMESTEP, mjcf_text, urdf_text

__all__ = ["BUNDLE_FILES", "export_design", "bundle_texts", "evaluation_of"]

#: File name of each bundle entry, in writing order.
BUNDLE_FILES = {"json": "design.json", "yaml": "design.yaml", "urdf": "assembly.urdf", "mjcf": "assembly.xml"}


def evaluation_of(design):
    """``(evaluation, design file path or None)`` of a design file path, a loaded design, a
    :class:`~casadi_codesign.cost.design.Design` or an :class:`~casadi_codesign.cost.problem.Evaluation`."""
    from ..cost.problem import Evaluation
    from ..design_file import LoadedDesign, load_design

    if isinstance(design, (str, os.PathLike)):
        if str(design) == "":
            raise ParameterError("design file: the path is empty; give the JSON of `casadi-codesign optimize --json`")
        design = load_design(design)
    if isinstance(design, LoadedDesign):
        return design.problem.evaluate(design.theta), design.path
    if isinstance(design, Evaluation):
        return design, None
    evaluation = getattr(design, "evaluation", None)
    if isinstance(evaluation, Evaluation):
        return evaluation, None
    raise ParameterError(
        f"cannot export a {type(design).__name__}: give a design file path (optimize --json, evaluate --json), "
        "a loaded design (design_file.load_design), a Design or an Evaluation"
    )


def bundle_texts(evaluation, source: dict | None = None, timestep: float = DEFAULT_TIMESTEP) -> dict[str, str]:
    """The text of every bundle file (keys of :data:`BUNDLE_FILES`), nothing written."""
    import math

    if not (isinstance(timestep, (int, float)) and math.isfinite(timestep) and timestep > 0):
        raise ParameterError(f"MJCF timestep must be a positive number of seconds, got {timestep!r}")
    record = design_record(evaluation, source)
    record["files"] = {key: name for key, name in BUNDLE_FILES.items() if key in ("urdf", "mjcf")}
    asm = assembly_of(evaluation)
    return {
        "json": json_text(record),
        "yaml": yaml_text(record),
        "urdf": urdf_text(asm),
        "mjcf": mjcf_text(asm, timestep=float(timestep)),
    }


def _write_all(targets: dict[str, Path], texts: dict[str, str]) -> None:
    """Write every text; on a failure put back what was there before and raise :class:`OutputError`."""
    previous = {}
    for key, path in targets.items():
        real = output_target(path)
        try:
            previous[key] = real.read_bytes() if real.is_file() else None
        except OSError as exc:
            raise OutputError(f"cannot write {str(path)!r}: {(exc.strerror or str(exc)).lower()}") from None
    written = []
    try:
        for key, path in targets.items():
            atomic_write_bytes(path, texts[key].encode())
            written.append(key)
    except CodesignError:
        for key in written:
            try:
                if previous[key] is None:
                    output_target(targets[key]).unlink()
                else:
                    atomic_write_bytes(targets[key], previous[key])
            except (OSError, CodesignError):
                pass
        raise


def export_design(design, out_dir, timestep: float = DEFAULT_TIMESTEP) -> dict[str, Path]:
    """Write the export bundle of ``design`` into the folder ``out_dir`` (created when absent).

    Parameters
    ----------
    design : path, LoadedDesign, Design or Evaluation
        A design file (``optimize --json``, ``evaluate --json``; read with
        :func:`~casadi_codesign.design_file.load_design`) or a design in memory.
    out_dir : path
        Folder of the bundle.  Existing bundle files in it are replaced; nothing else is touched.
    timestep : float
        Integration step of the MJCF model, s.

    Returns
    -------
    dict
        Path of each file written, by key of :data:`BUNDLE_FILES`.

    Raises
    ------
    DesignFileError, ParameterError, OutputError
        A design file that cannot be read, an output folder or file that cannot be written
        (or that is the design file); nothing is written then.
    """
    from .. import __version__
    from ..cost.record import problem_sha256

    folder = check_output_dir(out_dir, "--out")
    targets = {key: folder / name for key, name in BUNDLE_FILES.items()}
    for key, path in targets.items():
        check_output_file(path, f"bundle file {BUNDLE_FILES[key]}")
    design_path = Path(design) if isinstance(design, (str, os.PathLike)) else getattr(design, "path", None)
    inputs = {"--design": design_path} if design_path is not None and Path(design_path).is_file() else {}
    check_distinct_paths({f"bundle file {BUNDLE_FILES[k]}": p for k, p in targets.items()}, inputs)
    evaluation, path = evaluation_of(design)
    source = {
        "design_file": None if path is None else str(Path(path).resolve()),
        "package": f"casadi-codesign {__version__}",
        "payload": evaluation.problem.payload.name,
        "modules": evaluation.problem.n_modules,
        "problem_sha256": problem_sha256(evaluation.problem),
    }
    texts = bundle_texts(evaluation, source, timestep)
    folder.mkdir(parents=True, exist_ok=True)
    _write_all(targets, texts)
    return targets
