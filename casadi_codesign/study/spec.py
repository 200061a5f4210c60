"""Study files: parsing, validation and expansion into cases with stable keys.

A study file is TOML with four tables (all optional but ``[study]``)::

    [study]                      # name, seed, database, description
    [defaults]                   # case fields every case starts from
    [grid]  or  [[grid]]         # case fields mapped to lists: the Cartesian product
    [[cases]]                    # explicit cases, each merged over [defaults]

Every expanded case is a *definition*: a dict holding everything that decides its
result (payload and the hash of the payload file, module count, payload mass, every
:class:`~casadi_codesign.vehicle.ThrustModule` parameter, weights, disturbance model,
clearance, formulation, backend, starts, formulation options and seed), with the
package defaults filled in.  Its key is the first 16 hex digits of the SHA-256 of its
canonical JSON (sorted keys, no spaces).

The package version is deliberately **not** part of the key: upgrading the package does
not invalidate finished cases (each row records the version that computed it).  Because
defaults are written into the definition, a change of a package default does change
the keys of the cases that relied on it.

Seeds: a case with an explicit ``seed`` uses it; otherwise its seed is derived from the
study seed and the SHA-256 of the rest of its definition, so it is the same in every
process, on every executor, and does not depend on the order of the cases.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from ..errors import CodesignError, ParameterError, PayloadFileError, StudyFileError
from ..vehicle.actuation import DEFAULT_ACTUATION
from .fields import CASE_FIELDS, FIELD_DEFAULTS, check_int, check_str
from .robust_fields import FieldError, robust_block

__all__ = [
    "CASE_FIELDS",
    "Case",
    "StudySpec",
    "canonical_json",
    "case_key",
    "parse_study",
    "load_study_file",
]

_TOP_LEVEL = ("study", "defaults", "grid", "cases")
_STUDY_KEYS = ("name", "seed", "database", "description")


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no whitespace: the text that is hashed."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def case_key(definition: dict) -> str:
    """Stable key of a case: 16 hex digits of the SHA-256 of its canonical JSON."""
    return _sha256(canonical_json(definition))[:16]


def derived_seed(study_seed: int, definition_without_seed: dict) -> int:
    """Seed of a case without an explicit one: from the study seed and its definition (31 bits)."""
    digest = hashlib.sha256(f"{study_seed}:{canonical_json(definition_without_seed)}".encode()).digest()
    return int.from_bytes(digest[:4], "big") & 0x7FFFFFFF


# ---------------------------------------------------------------------- locations
class _Source:
    """The study file's text, to point errors at a line."""

    def __init__(self, path: Path | None, text: str):
        self.path = path
        self.lines = text.splitlines()

    @property
    def name(self) -> str:
        return str(self.path) if self.path else "<study>"

    def line_of(self, table: str, index: int | None, key: str | None) -> int | None:
        """1-based line of ``key =`` inside ``[table]`` (or the ``index``-th ``[[table]]``), else of the header."""
        header_re = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
        key_re = re.compile(rf"^\s*[\"']?{re.escape(key)}[\"']?\s*=") if key else None
        current, occurrence, header_line = None, -1, None
        counts: dict[str, int] = {}
        for no, line in enumerate(self.lines, start=1):
            m = header_re.match(line)
            if m:
                current = m.group(2)
                counts[current] = counts.get(current, -1) + 1
                occurrence = counts[current]
                if current == table and (index is None or occurrence == index):
                    header_line = no
                    if key_re is None:
                        return no
                continue
            if current == table and (index is None or occurrence == index) and key_re and key_re.match(line):
                return no
        return header_line

    def error(self, message: str, table: str, index: int | None = None, key: str | None = None) -> StudyFileError:
        where = f"[[{table}]] #{index + 1}" if index is not None else f"[{table}]"
        line = self.line_of(table, index, key)
        loc = f"{self.name}, line {line}, {where}" if line else f"{self.name}, {where}"
        return StudyFileError(f"study file {loc}: {message}")


@dataclass(frozen=True)
class Case:
    """One expanded case of a study.

    Attributes
    ----------
    key : str
        16 hex digits of the SHA-256 of ``definition``'s canonical JSON.
    definition : dict
        Everything that decides the result (see the module docstring).
    payload_path : str or None
        Absolute path of the payload file (``None`` for a preset).
    """

    key: str
    index: int
    definition: dict
    payload_path: str | None = None

    @property
    def label(self) -> str:
        d = self.definition
        robust = d.get("robust")
        extra = "" if robust is None else f" robust={robust['mode']} ({robust['gain']} gain)"
        return f"{d['payload']} N={d['modules']} m={d['mass']:.3g} kg {d['formulation']}{extra}"


@dataclass
class StudySpec:
    """A parsed study file: its settings and its expanded cases (in file order, no duplicates)."""

    name: str
    seed: int
    cases: list[Case]
    source: dict
    path: Path | None = None
    database: Path | None = None
    description: str = ""
    duplicates: int = 0
    payloads: dict = field(default_factory=dict, repr=False)
    base: Path | None = None

    @property
    def base_dir(self) -> Path:
        """Directory of relative payload paths."""
        return self.base or (self.path.parent if self.path else Path.cwd())

    @property
    def keys(self) -> list[str]:
        return [c.key for c in self.cases]

    @property
    def definition_hash(self) -> str:
        """SHA-256 of the sorted case keys: a study *is* its set of cases."""
        return _sha256(canonical_json(sorted(self.keys)))

    def stored_definition(self) -> dict:
        """What the database keeps to recognise this study and rebuild its cases."""
        return {
            "name": self.name,
            "seed": self.seed,
            "source": self.source,
            "base_dir": str(self.base_dir.resolve()),
            "cases": [{"key": c.key, "definition": c.definition, "payload_path": c.payload_path} for c in self.cases],
        }


# ---------------------------------------------------------------------- parsing
def _check_fields(src: _Source, table: dict, where: str, index: int | None, grid: bool) -> dict:
    out = {}
    if not isinstance(table, dict):
        raise src.error(f"must be a table, got {type(table).__name__}", where, index)
    for key, value in table.items():
        if key not in CASE_FIELDS:
            raise src.error(f"unknown key {key!r}; valid keys: {', '.join(CASE_FIELDS)}", where, index, key)
        check = CASE_FIELDS[key][0]
        values = value
        if grid:
            if not isinstance(value, list) or not value:
                raise src.error(
                    f"grid value of {key!r} must be a non-empty array of values to sweep, got {value!r}",
                    where,
                    index,
                    key,
                )
        else:
            values = [value]
        checked = []
        for v in values:
            try:
                checked.append(check(v, key))
            except ValueError as exc:
                raise src.error(str(exc), where, index, key) from None
        out[key] = checked if grid else checked[0]
    return out


def load_base_payload(spec: str, path: str | None):
    """The payload of a case before its mass is applied: ``(Payload, default modules)``.

    ``path`` is the absolute payload file (``None`` for a preset).  A mesh is read at
    1 kg; :meth:`Payload.with_mass` then scales it to the case's mass.
    """
    from ..payload.loading import load_payload

    if path is None:
        return load_payload(spec)
    return load_payload(path, None if Path(path).suffix.lower() == ".toml" else 1.0)


def _resolve_payload(spec: str, base_dir: Path, cache: dict):
    """``(Payload, default modules, absolute path or None, sha256 or None)`` for a payload spec."""
    from ..payload.presets import PRESETS

    if spec in cache:
        return cache[spec]
    if spec in PRESETS:
        payload, modules = load_base_payload(spec, None)
        out = (payload, modules, None, None)
    else:
        path = (base_dir / spec).resolve()
        if not path.is_file():
            raise FileNotFoundError(f"payload {spec!r} is neither a preset nor a file ({path} does not exist)")
        payload, modules = load_base_payload(spec, str(path))
        out = (payload, modules, str(path), hashlib.sha256(path.read_bytes()).hexdigest())
    cache[spec] = out
    return out


def _expand_one(fields: dict, base_dir: Path, study_seed: int, cache: dict) -> tuple[dict, str | None]:
    from ..cost.problem import Weights
    from ..vehicle.thrust_module import ThrustModule

    merged = {**FIELD_DEFAULTS, **fields}
    payload, default_n, path, digest = _resolve_payload(merged["payload"], base_dir, cache)
    if path is not None and Path(path).suffix.lower() != ".toml" and "mass" not in merged:
        raise PayloadFileError(f"mesh payload {merged['payload']!r} needs a mass: set mass = <kg> for its cases")
    module = {f.name: getattr(ThrustModule(), f.name) for f in dataclasses.fields(ThrustModule)}
    module = {k: list(v) if isinstance(v, tuple) else v for k, v in module.items()}
    module.update(merged.get("module", {}))
    for k in ("thrust_min", "thrust_max", "mount"):
        if k in merged:
            module[k] = merged[k]
    weights = dataclasses.asdict(Weights())
    weights.update(merged.get("weights", {}))
    clearance = merged.get("clearance")
    if clearance is None:
        try:  # the Problem's default, written out so the definition is complete
            built = ThrustModule(**module)
            clearance = 2.0 * built.footprint_radius + built.rotor_gap
        except CodesignError:
            clearance = None  # an invalid module: the case fails with ThrustModule's message
    definition = {
        "payload": merged["payload"],
        "payload_sha256": digest,
        "modules": merged.get("modules", 4 if default_n is None else default_n),
        "mass": float(merged.get("mass", payload.mass)),
        "module": module,
        "weights": weights,
        "disturbance": merged["disturbance"],
        "clearance": clearance,
        "formulation": merged["formulation"],
        "backend": merged["backend"],
        "starts": merged["starts"],
        "options": merged["options"],
    }
    if merged.get("actuation", DEFAULT_ACTUATION) != DEFAULT_ACTUATION:
        # written only when not the default, so studies of versions without it keep their case keys
        definition["actuation"] = merged["actuation"]
    robust = robust_block(merged, definition["mass"], path)
    if robust is not None:
        definition["robust"] = robust
    if "baseline" in merged:
        if robust is not None and robust["mode"] == "optimize":
            raise FieldError(
                "baseline",
                "baseline compares a nominal search with random layouts by their nominal margin, and robust = "
                "'optimize' trades nominal margin for worst case: use the baseline on nominal or robust = "
                "'evaluate' cases",
            )
        definition["baseline"] = merged["baseline"]
    definition["seed"] = merged["seed"] if "seed" in merged else derived_seed(study_seed, definition)
    return definition, path


def _check_options_signature(src: _Source, definition: dict, where: str, index: int | None) -> None:
    """Refuse options the formulation's record does not declare (:meth:`.FormulationSpec.check_options`)."""
    from .. import formulations

    spec = formulations.get(definition["formulation"])
    try:
        spec.check_options(definition["options"])
    except ParameterError as exc:
        raise src.error(str(exc), where, index, "options") from None


def parse_study(data: dict, path: Path | None = None, text: str = "", base_dir: Path | None = None) -> StudySpec:
    """Validate a study (parsed TOML as a dict) and expand it into cases.

    Parameters
    ----------
    data : dict
        The study's tables (``study``, ``defaults``, ``grid``, ``cases``).
    path : Path, optional
        The study file: relative payload paths and the default database are next to it.
    text : str
        The file's text, to name lines in error messages.
    base_dir : Path, optional
        Directory of relative payload and database paths when there is no file
        (default: the file's directory, else the working directory).
    """
    src = _Source(path, text)
    if not isinstance(data, dict):
        raise StudyFileError(f"study {src.name}: expected a table at top level, got {type(data).__name__}")
    if "study" not in data:
        raise StudyFileError(
            f"study file {src.name}: no [study] table, so this is not a study file; a study starts with "
            '[study] (name = "...", seed = 0) and names its cases in [grid] and/or [[cases]]'
        )
    for key in data:
        if key not in _TOP_LEVEL:
            line = next((i for i, s in enumerate(src.lines, 1) if re.match(rf"^\s*\[*\s*{re.escape(key)}\b", s)), None)
            raise StudyFileError(
                f"study file {src.name}{f', line {line}' if line else ''}: unknown top-level key {key!r}; "
                f"valid tables: {', '.join('[' + t + ']' for t in _TOP_LEVEL)}"
            )
    study = data["study"]
    if not isinstance(study, dict):
        raise src.error("must be a table", "study")
    for key in study:
        if key not in _STUDY_KEYS:
            raise src.error(f"unknown key {key!r}; valid keys: {', '.join(_STUDY_KEYS)}", "study", None, key)
    try:
        name = check_str(study.get("name", path.stem if path else "study"), "name")
        seed = check_int(study.get("seed", 0), "seed", 0)
        description = study.get("description", "")
        if not isinstance(description, str):
            raise ValueError(f"description must be a string, got {description!r}")
        database = study.get("database")
        if database is not None:
            check_str(database, "database")
    except ValueError as exc:
        bad = next((k for k in _STUDY_KEYS if k in str(exc).split()[0]), None)
        raise src.error(str(exc), "study", None, bad) from None

    defaults = _check_fields(src, data.get("defaults", {}), "defaults", None, grid=False)
    grids_raw = data.get("grid", [])
    grid_is_array = isinstance(grids_raw, list)
    grids_raw = grids_raw if grid_is_array else [grids_raw]
    grids = [_check_fields(src, g, "grid", i if grid_is_array else None, grid=True) for i, g in enumerate(grids_raw)]
    for i, g in enumerate(grids):
        if not g:
            raise src.error(
                "is empty: give at least one field with a list of values to sweep, e.g. modules = [3, 4]",
                "grid",
                i if grid_is_array else None,
            )
    cases_raw = data.get("cases", [])
    if not isinstance(cases_raw, list):
        raise src.error("must be an array of tables: write [[cases]] once per case", "cases")
    explicit = [_check_fields(src, c, "cases", i, grid=False) for i, c in enumerate(cases_raw)]

    # (fields, where, index, own keys) of every case before expansion
    raw: list[tuple[dict, str, int | None, set]] = []
    for gi, g in enumerate(grids):
        names = list(g)
        for combo in itertools.product(*(g[n] for n in names)):
            raw.append(({**defaults, **dict(zip(names, combo))}, "grid", gi if grid_is_array else None, set(names)))
    for ci, c in enumerate(explicit):
        raw.append(({**defaults, **c}, "cases", ci, set(c)))
    if not grids and not explicit:
        raise StudyFileError(
            f"study file {src.name} names no case: add a [grid] of values to sweep (e.g. modules = [3, 4]) "
            "or [[cases]] tables ([defaults] alone is not a case)"
        )

    def origin(key: str, where: str, index: int | None, own: set) -> tuple[str, int | None]:
        """The table that set ``key`` for this case (its own, else [defaults])."""
        return (where, index) if key in own or key not in defaults else ("defaults", None)

    base_dir = Path(base_dir) if base_dir is not None else (path.parent if path else Path.cwd())
    cache: dict = {}
    cases: list[Case] = []
    seen: set[str] = set()
    duplicates = 0
    for fields, where, index, own in raw:
        try:
            definition, payload_path = _expand_one(fields, base_dir, seed, cache)
        except FieldError as exc:
            raise src.error(str(exc), *origin(exc.key, where, index, own), exc.key) from None
        except (CodesignError, OSError) as exc:
            raise src.error(str(exc), *origin("payload", where, index, own), "payload") from None
        _check_options_signature(src, definition, *origin("options", where, index, own))
        key = case_key(definition)
        if key in seen:
            duplicates += 1
            continue
        seen.add(key)
        cases.append(Case(key=key, index=len(cases), definition=definition, payload_path=payload_path))

    db_path = None
    if database is not None:
        db_path = Path(database)
        if not db_path.is_absolute():
            db_path = base_dir / db_path
    elif path is not None:
        db_path = path.with_suffix(".sqlite")
    source = {
        "defaults": defaults,
        "grid": grids if grid_is_array else (grids[0] if grids else {}),
        "cases": explicit,
        "seed": seed,
    }
    return StudySpec(
        name=name,
        seed=seed,
        cases=cases,
        source=json.loads(canonical_json(source)),
        path=path,
        base=base_dir,
        database=db_path,
        description=description,
        duplicates=duplicates,
        payloads={k: v[0] for k, v in cache.items()},
    )


def load_study_file(path: str | Path) -> StudySpec:
    """Read, validate and expand a study TOML file."""
    from ..checks import check_regular_input

    path = Path(path)
    check_regular_input(path, "study file", StudyFileError)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise StudyFileError(f"study file {str(path)!r} does not exist") from None
    except IsADirectoryError:
        raise StudyFileError(f"study file {str(path)!r} is a folder, not a file") from None
    except UnicodeDecodeError:
        raise StudyFileError(f"{str(path)!r} is not a study file (not UTF-8 text)") from None
    except OSError as exc:
        raise StudyFileError(f"cannot read study file {str(path)!r}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyFileError(f"study file {path} is not valid TOML: {exc}") from None
    return parse_study(data, path=path, text=text)
