"""Property-based fuzzing of the input layer: payload TOML documents, CLI argument vectors, study files.

The inputs include hostile files: FIFOs, a link to a device, a mesh of two disjoint
plates, garbage bytes, and outputs that name an input of the same command; every run
must leave them as they were.

Every run must end in a result or one of the package's own errors (``CodesignError``;
for the CLI: exit status 0, 1 or 2 with no traceback), never another exception; every
result must pass its own residual checks.  The default run uses a small budget; the
``slow`` variants run the same properties longer (``pytest -m slow``).

CLI vectors run the real argument parsing, validation and output-path checks;
``evaluate`` computes for real, while the long computations behind the other commands
(an optimization, a simulation run, a compile, a benchmark, a study run) are replaced
by a stub that records that validation was passed (their inputs are checked by it).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import stat
import string
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from casadi_codesign import Problem, load_payload
from casadi_codesign.cli import main
from casadi_codesign.errors import CodesignError
from casadi_codesign.study import Study

FAST = settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
LONG = settings(max_examples=400, deadline=None, suppress_health_check=list(HealthCheck))

#: Residual bound every evaluated result must meet (its own checks print these).
RESIDUAL_TOL = 1e-8


# ---------------------------------------------------------------------- TOML rendering
def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def toml_doc(tables: dict) -> str:
    lines = []
    for name, table in tables.items():
        if isinstance(table, list):
            for t in table:
                lines.append(f"[[{name}]]")
                lines += [f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in t.items()]
        else:
            lines.append(f"[{name}]")
            lines += [f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-10, 10),
    st.integers(),
    st.text(max_size=8),
    st.booleans(),
)
numbers = st.one_of(
    st.floats(0.001, 5.0),
    st.floats(-1e3, 1e6),
    st.sampled_from([0.0, -1.0, 1e-12, 1e30, math.inf, -math.inf, math.nan]),
    st.integers(-3, 20),
)


@st.composite
def convex_polygon(draw):
    n = draw(st.integers(3, 9))
    angles = sorted(draw(st.lists(st.floats(0, 2 * math.pi), min_size=n, max_size=n)))
    radius = draw(st.floats(0.005, 12.0))
    cx, cy = draw(st.floats(-5, 5)), draw(st.floats(-5, 5))
    return [[cx + radius * math.cos(a), cy + radius * math.sin(a)] for a in angles]


vertex_lists = st.one_of(
    convex_polygon(),
    st.lists(st.lists(st.floats(-2, 2), min_size=2, max_size=2), min_size=0, max_size=8),
    st.lists(st.lists(scalars, min_size=0, max_size=3), max_size=4),
    scalars,
)


@st.composite
def payload_docs(draw) -> str:
    table = {}
    for key, strat in (
        ("name", st.one_of(st.text(max_size=12), st.sampled_from(["../escaped", "/abs/x", "a/b/c"]), scalars)),
        ("vertices", vertex_lists),
        ("thickness", numbers),
        ("mass", numbers),
        ("modules", st.one_of(st.integers(-2, 9), scalars)),
        (
            "mesh",
            st.one_of(
                st.sampled_from(["missing.stl", ".", "part.stl", "two.stl", "fifo.stl", "zero.stl", "garbage.stl"]),
                scalars,
            ),
        ),
        ("colour", scalars),
    ):
        if draw(st.floats(0, 1)) < {"vertices": 0.95, "mass": 0.9, "thickness": 0.9}.get(key, 0.2):
            table[key] = draw(strat)
    tables = {"payload": table}
    if draw(st.floats(0, 1)) < 0.1:
        tables = {"other": table}
    text = toml_doc(tables)
    # Broken documents: random edits of the text.
    for _ in range(draw(st.integers(0, 2)) if draw(st.booleans()) else 0):
        i = draw(st.integers(0, len(text)))
        text = text[:i] + draw(st.text(alphabet=string.printable, max_size=3)) + text[i + draw(st.integers(0, 3)) :]
    return text


def check_evaluation(ev) -> None:
    """The result's own checks: residuals, finite numbers, agreeing paths, strict JSON."""
    res = ev.residuals()
    assert res["care"] <= RESIDUAL_TOL and res["lyapunov"] <= RESIDUAL_TOL and res["hover"] <= RESIDUAL_TOL, res
    assert math.isfinite(ev.margin_closed_form) and math.isfinite(ev.h2_cost)
    assert ev.consistent, ev.disagreements()
    d = ev.to_dict(matrices=False)
    text = json.dumps(d, allow_nan=False)  # only valid JSON numbers
    assert "Infinity" not in text and "NaN" not in text


_TWO_PLATES: list[bytes] = []


def two_plates_stl() -> bytes:
    """An STL of two disjoint plates (a mid-plane section of two pieces), made once."""
    if not _TWO_PLATES:
        import trimesh

        a = trimesh.creation.box((0.6, 0.5, 0.02))
        b = trimesh.creation.box((0.3, 0.3, 0.02))
        b.apply_translation((0.8, 0.0, 0.0))
        _TWO_PLATES.append(trimesh.util.concatenate([a, b]).export(file_type="stl"))
    return _TWO_PLATES[0]


def write_hostile_files(folder: Path) -> None:
    """Files a payload or an output may name: a multi-piece mesh, a FIFO, a device link, garbage."""
    (folder / "two.stl").write_bytes(two_plates_stl())
    os.mkfifo(folder / "fifo.stl")
    os.mkfifo(folder / "fifo.toml")
    (folder / "zero.stl").symlink_to("/dev/zero")  # reading it never ends
    (folder / "null.json").symlink_to("/dev/null")  # writing it must not replace the device
    (folder / "garbage.stl").write_bytes(bytes(range(256)) * 8)


def _run_payload_doc(text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.toml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        write_hostile_files(Path(tmp))
        try:
            payload, modules = load_payload(path)
            problem = Problem(payload, 4 if modules is None else modules)
            ev = problem.evaluate(problem.evenly_spaced(), backend="qp")
        except CodesignError:
            return
        check_evaluation(ev)


@FAST
@given(payload_docs())
def test_fuzz_payload_toml(text):
    _run_payload_doc(text)


@pytest.mark.slow
@LONG
@given(payload_docs())
def test_fuzz_payload_toml_long(text):
    _run_payload_doc(text)


# ---------------------------------------------------------------------- CLI vectors
class Reached(Exception):
    """Raised by the stubs: validation passed and the long computation would start here."""


@pytest.fixture(scope="module")
def cli_stubs():
    """Stub the long computations behind the commands (their inputs are checked here)."""
    from casadi_codesign import benchmark, formulations
    from casadi_codesign.cost import codegen
    from casadi_codesign.cost.codegen import runtime
    from casadi_codesign.formulations import comparison
    from casadi_codesign.simulation import simulators
    from casadi_codesign.study import Study as StudyClass

    def solve(problem, formulation="nelder-mead", **kw):
        assert isinstance(problem, Problem) and kw["seed"] >= 0 and kw["starts"] >= 1
        raise Reached

    def run(self, options=None, **kw):
        assert options.steps >= 1
        raise Reached

    def stub(*a, **k):
        raise Reached

    mp = pytest.MonkeyPatch()
    mp.setattr(formulations, "solve", solve)
    mp.setattr(comparison, "compare_formulations", stub)
    mp.setattr(simulators.ClosedLoop, "run", run)
    mp.setattr(codegen, "load_verified", stub)
    mp.setattr(runtime, "load_verified", stub)
    mp.setattr(benchmark, "run_benchmark", stub)
    mp.setattr(StudyClass, "run", stub)
    yield
    mp.undo()


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory):
    """A folder with a file, a sub-folder, a payload TOML, a study file and a read-only-ish target."""
    root = tmp_path_factory.mktemp("fuzz")
    (root / "file.txt").write_text("x")
    (root / "dir").mkdir()
    (root / "box.toml").write_text(
        '[payload]\nname = "../box"\nvertices = [[0,0],[0.6,0],[0.6,0.5],[0,0.5]]\nthickness = 0.02\nmass = 0.9\n'
        "modules = 3\n"
    )
    (root / "s.toml").write_text('[study]\nname = "s"\n[grid]\nmodules = [3]\npayload = ["panel-c"]\n')
    write_hostile_files(root)
    (root / "link.json").symlink_to("out.json")  # written through
    return root


#: Inputs of the sandbox that no command may change (an output equal to an input is refused).
PROTECTED = ("box.toml", "s.toml", "two.stl")


def check_sandbox_intact(root: Path, before: dict) -> None:
    """FIFOs and device links are still what they were; input files are unchanged."""
    for name in ("fifo.stl", "fifo.toml"):
        assert stat.S_ISFIFO(os.lstat(root / name).st_mode), name
    for name, target in (("zero.stl", "/dev/zero"), ("null.json", "/dev/null")):
        assert os.readlink(root / name) == target and stat.S_ISCHR(os.stat(root / name).st_mode), name
    assert (root / "link.json").is_symlink()
    for name, content in before.items():
        assert (root / name).read_bytes() == content, f"{name} was overwritten"


def _tokens(root: Path):
    paths = [
        str(root / "file.txt"),
        str(root / "dir"),
        str(root / "missing" / "x.json"),
        str(root / "file.txt/x"),
        str(root / "out.json"),
        str(root / "box.toml"),
        str(root / "s.toml"),
        "",
        "-",
    ]
    numbers_ = [
        "0",
        "1",
        "-1",
        "2",
        "3",
        "4",
        "0.5",
        "1e9",
        "1e308",
        "-1e308",
        "nan",
        "inf",
        "-inf",
        "1e-12",
        "x",
        "1,2",
        "0.1,1.7,3.2",
        "0.8,2.4,3.9,5.5",
        "1e308,1,2,3",
    ]
    return st.sampled_from(paths + numbers_) | st.text(max_size=6)


COMMAND_OPTIONS = {
    "optimize": [
        "--payload",
        "--modules",
        "--mass",
        "--clearance",
        "--thrust-max",
        "--thrust-min",
        "--rod-length",
        "--starts",
        "--seed",
        "--json",
        "--plot",
        "--formulation",
        "--backend",
        "--disturbance",
    ],
    "evaluate": [
        "--payload",
        "--modules",
        "--mass",
        "--clearance",
        "--thrust-max",
        "--theta",
        "--json",
        "--backend",
        "--yaw-drag",
        "--orientation",
    ],
    "simulate": [
        "--payload",
        "--modules",
        "--theta",
        "--duration",
        "--control-rate",
        "--seed",
        "--substeps",
        "--noise-intensity",
        "--wind-speed",
        "--scenario",
        "--json",
        "--csv",
        "--plot",
        "--added-mass",
        "--controller",
        "--added-mass-position",
    ],
    "compare": ["--payload", "--modules", "--starts", "--seed", "--json", "--formulations"],
    "codegen": ["--payload", "--modules", "--out", "--json", "--iterations", "--shift", "--name", "--cflags"],
    "bench": ["--modules", "--backends", "--seed", "--out", "--json"],
    "study run": ["--workers", "--executor", "--database", "--json", "--connect-timeout"],
    "study status": ["--database", "--json"],
    "study export": ["--csv", "--database", "--json"],
    "study report": ["--out", "--database", "--json"],
    "export": ["--design", "--out", "--json", "--timestep"],
}
FLAGS = {
    "optimize": ["--no-plot", "--quiet"],
    "simulate": ["--quiet"],
    "codegen": ["--gradient", "--force"],
    "study run": ["--quiet", "--retry-failed"],
}


@st.composite
def cli_vectors(draw, root: Path, command: str):
    argv = command.split()
    tokens = _tokens(root)
    if command.startswith("study"):
        argv.append(
            draw(
                st.sampled_from(
                    [
                        str(root / "s.toml"),
                        str(root / "file.txt"),
                        str(root / "box.toml"),
                        str(root / "dir"),
                        str(root / "missing.toml"),
                        str(root / "x.sqlite"),
                        str(root / "fifo.toml"),
                    ]
                )
            )
        )
    if command in ("evaluate", "simulate") and draw(st.floats(0, 1)) < 0.8:
        argv += ["--theta", draw(st.sampled_from(["0.8,2.4,3.9,5.5", "0.5,2.6,4.7", "1e308,1,2,3", "nan,1,2,3"]))]
    opts = draw(st.lists(st.sampled_from(COMMAND_OPTIONS[command]), max_size=5, unique=True))
    for o in opts:
        if o == "--payload":
            argv += [
                o,
                draw(
                    st.sampled_from(
                        [
                            "panel-a",
                            "panel-b",
                            "panel-c",
                            str(root / "box.toml"),
                            str(root / "dir"),
                            str(root / "file.txt"),
                            "nope",
                            str(root / "two.stl"),
                            str(root / "fifo.toml"),
                            str(root / "fifo.stl"),
                            str(root / "zero.stl"),
                        ]
                    )
                ),
            ]
        elif o in ("--json", "--plot", "--csv", "--out", "--database"):
            # Outputs only inside the sandbox (or places that must be refused).
            argv += [
                o,
                draw(
                    st.sampled_from(
                        [
                            str(root / "out.json"),
                            str(root / "dir"),
                            str(root / "file.txt"),
                            str(root / "file.txt/x.json"),
                            str(root / "new" / "x.png"),
                            "",
                            str(root / "fifo.toml"),
                            str(root / "null.json"),
                            str(root / "link.json"),
                            str(root / "box.toml"),
                            str(root / "s.toml"),
                            str(root / "two.stl"),
                        ]
                    )
                ),
            ]
        else:
            argv += [o, draw(tokens)]
    argv += draw(st.lists(st.sampled_from(FLAGS.get(command, ["--help"])), max_size=1))
    if command in ("optimize", "simulate", "compare", "bench") and "--quiet" not in argv:
        argv.append("--quiet")
    if command == "optimize" and "--plot" not in argv:
        argv.append("--no-plot")
    return argv


def _run_cli(argv: list[str]) -> None:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse: usage errors and --help
            rc = exc.code
        except Reached:
            return
    assert rc in (0, 1, 2), (argv, rc)
    text = err.getvalue()
    assert "Traceback" not in text, (argv, text)
    if rc == 2:
        lines = [line for line in text.strip().splitlines() if "warning" not in line]
        assert 1 <= len(lines) <= 2, (argv, text)
    written = [line.split(None, 1)[1] for line in out.getvalue().splitlines() if line.strip().startswith("json ")]
    if rc == 0 and argv[0] == "evaluate" and written:
        d = json.loads(Path(written[-1]).read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
        assert d["residuals"]["care"] <= RESIDUAL_TOL and d["consistent"] is True, d["disagreements"]


def _cli_property(root, command, examples_settings):
    before = {name: (root / name).read_bytes() for name in PROTECTED}

    @examples_settings
    @given(cli_vectors(root, command))
    def prop(argv):
        _run_cli(argv)
        check_sandbox_intact(root, before)

    prop()


@pytest.mark.parametrize("command", sorted(COMMAND_OPTIONS))
def test_fuzz_cli_argument_vectors(cli_stubs, sandbox, monkeypatch, command):
    monkeypatch.chdir(sandbox / "dir")  # default outputs land here, never elsewhere
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(sandbox / "cache"))
    outside = set(sandbox.parent.iterdir())
    _cli_property(sandbox, command, settings(FAST, max_examples=10))
    assert set(sandbox.parent.iterdir()) == outside  # nothing written next to the sandbox (no "../" escapes)


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(COMMAND_OPTIONS))
def test_fuzz_cli_argument_vectors_long(cli_stubs, sandbox, monkeypatch, command):
    monkeypatch.chdir(sandbox / "dir")
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(sandbox / "cache"))
    _cli_property(sandbox, command, settings(LONG, max_examples=200))


# ---------------------------------------------------------------------- study files
case_values = {
    "payload": st.sampled_from(["panel-a", "panel-b", "panel-c", "pallet", "nope", "box.toml"]) | scalars,
    "modules": st.integers(-1, 9) | scalars,
    "mass": numbers,
    "starts": st.integers(-1, 4) | scalars,
    "seed": st.integers(-2, 2**70) | scalars,
    "formulation": st.sampled_from(["nelder-mead", "ipopt-epigraph", "x"]) | scalars,
    "backend": st.sampled_from(["python", "qp", "c", "x"]),
    "clearance": numbers,
    "thrust_max": numbers,
    "nonsense": scalars,
    "uncertainty": st.fixed_dictionaries(
        {},
        optional={
            "mass_scale": st.lists(numbers, max_size=3) | scalars,
            "mass": st.lists(numbers, max_size=3) | scalars,
            "com_radius": numbers,
            "com_box": st.lists(st.lists(numbers, max_size=2), max_size=3) | scalars,
            "spin": scalars,
        },
    )
    | scalars,
    "robust": st.sampled_from(["none", "evaluate", "optimize", "x"]) | scalars,
    "gain": st.sampled_from(["fixed", "rescheduled", "x"]) | scalars,
    "robust_options": st.dictionaries(st.sampled_from(["rounds", "refine", "tol", "x"]), scalars, max_size=2) | scalars,
    "baseline": st.integers(-1, 70) | scalars,
}


@st.composite
def study_docs(draw) -> dict:
    data = {}
    if draw(st.floats(0, 1)) < 0.85:
        data["study"] = draw(
            st.fixed_dictionaries(
                {},
                optional={
                    "name": st.text(max_size=6) | scalars,
                    "seed": st.integers(-2, 2**64) | scalars,
                    "colour": scalars,
                },
            )
        )
    keys = st.sampled_from(sorted(case_values))
    if draw(st.booleans()):
        data["defaults"] = {k: draw(case_values[k]) for k in draw(st.lists(keys, max_size=3, unique=True))}
    if draw(st.booleans()):
        data["grid"] = {
            k: draw(st.lists(case_values[k], max_size=3) | case_values[k])
            for k in draw(st.lists(keys, max_size=3, unique=True))
        }
    if draw(st.booleans()):
        data["cases"] = [
            {k: draw(case_values[k]) for k in draw(st.lists(keys, max_size=4, unique=True))}
            for _ in range(draw(st.integers(0, 3)))
        ]
    return data


def _run_study_doc(data: dict, root: Path) -> None:
    path = root / "fuzz-study.toml"
    try:
        path.write_text(toml_doc(data), encoding="utf-8", errors="surrogatepass")
        study = Study.from_file(path)
    except CodesignError:
        return
    # A study that loads names at least one case, each with a valid count and seed.
    assert len(study.cases) >= 1
    for case in study.cases:
        d = case.definition
        assert isinstance(d["modules"], int) and d["modules"] >= 1
        assert isinstance(d["seed"], int) and d["seed"] >= 0
        assert isinstance(d["starts"], int) and d["starts"] >= 1
        assert math.isfinite(d["mass"]) and d["mass"] > 0


def test_fuzz_study_files(sandbox):
    @settings(FAST, max_examples=60)
    @given(study_docs())
    def prop(data):
        _run_study_doc(data, sandbox)

    prop()


@pytest.mark.slow
def test_fuzz_study_files_long(sandbox):
    @LONG
    @given(study_docs())
    def prop(data):
        _run_study_doc(data, sandbox)

    prop()


def test_strategies_reach_valid_results():
    """The payload strategy is not all noise: a plain convex outline evaluates and passes its checks."""
    text = toml_doc(
        {
            "payload": {
                "vertices": [[0, 0], [0.7, 0], [0.7, 0.5], [0, 0.5]],
                "thickness": 0.02,
                "mass": 0.8,
                "modules": 3,
            }
        }
    )
    payload, modules = load_payload_text(text)
    problem = Problem(payload, modules)
    check_evaluation(problem.evaluate(problem.evenly_spaced(), backend="qp"))
    assert np.isclose(payload.area, 0.35)


def load_payload_text(text: str):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.toml"
        path.write_text(text)
        return load_payload(path)
