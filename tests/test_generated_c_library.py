"""The generated library as a C or C++ program uses it: the examples of docs/generated-code.md, compiled and run.

The C and C++ programs and the commands that build them are taken from the page itself
(its ```c and ```cpp blocks and the ```sh block that builds and runs them), so the page
cannot go stale: every number they print is checked against the Python side, at
buildable and unbuildable layouts.
"""

from __future__ import annotations

import math
import re
import shlex
import subprocess
from pathlib import Path

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.cli.main import build_parser
from casadi_codesign.cost import codegen
from casadi_codesign.cost.codegen import CodegenOptions
from casadi_codesign.cost.codegen.c_api import write_numbers_header
from casadi_codesign.cost.codegen.numbers import number_record

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "generated-code.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
PROGRAMS = {"c": "cost_demo.c", "cpp": "cost_demo.cpp"}


def _page_blocks() -> dict[str, list[str]]:
    blocks: dict[str, list[str]] = {}
    for m in FENCE.finditer(PAGE.read_text()):
        blocks.setdefault(m.group(1), []).append(m.group(2))
    return blocks


def _build_commands() -> list[str]:
    """The lines of the page's sh block that builds and runs the examples."""
    (block,) = [b for b in _page_blocks()["sh"] if "cost_demo.c" in b]
    return [line.strip() for line in block.splitlines() if line.strip() and not line.startswith("#")]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """``(problem, artifact, folder)``: the page's library (built at -O0) and both programs compiled as the page says."""
    folder = tmp_path_factory.mktemp("c-demo")
    commands = _build_commands()
    args = build_parser().parse_args(shlex.split(commands[0])[1:])
    assert args.command == "codegen" and args.out == "gen/"
    problem = Problem(load_payload(args.payload)[0], args.modules)
    cache = tmp_path_factory.getbasetemp() / "c-demo-cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CASADI_CODESIGN_CACHE", str(cache))
        art = codegen.generate_library(problem, out_dir=folder / "gen", options=CodegenOptions(compiler_flags=("-O0",)))
    # What codegen --out writes beside the library: this problem's numbers p.
    write_numbers_header(art.directory, art.options.name, number_record(problem, art.options.shift), "the demo")
    blocks = _page_blocks()
    for lang, name in PROGRAMS.items():
        (code,) = blocks[lang]
        (folder / name).write_text(code)
    compiles = [c for c in commands if c.startswith(("gcc ", "g++ "))]
    assert [c.split()[0] for c in compiles] == ["gcc", "g++"]
    for command in compiles:
        run = subprocess.run(
            shlex.split(command.replace("$PWD", str(folder))), cwd=folder, capture_output=True, text=True, timeout=300
        )
        assert run.returncode == 0, f"{command}\n{run.stderr}"
        assert "warning" not in run.stderr, run.stderr
    return problem, art, folder


def _run(folder: Path, program: str, theta) -> dict:
    run = subprocess.run(
        [str(folder / program), *(repr(float(t)) for t in theta)], capture_output=True, text=True, timeout=60
    )
    assert run.returncode == 0, run.stderr
    out: dict = {"violations": []}
    for line in run.stdout.splitlines():
        key, _, value = line.partition(" ")
        if key == "violation":
            words = value.split()
            out["violations"].append((int(words[1]), " ".join(words[2:-1]), float(words[-1])))
        else:
            out[key] = value
    return out


def _layouts(problem: Problem) -> list[np.ndarray]:
    """The page's layouts, the evenly spaced one, a crowded one and random ones: buildable and not."""
    commands = [shlex.split(c) for c in _build_commands() if c.startswith("./")]
    written = [np.array([float(t) for t in c[1:]]) for c in commands]
    rng = np.random.default_rng(25)
    crowded = np.array([0.0, 0.2, 3.0])
    return [*written, problem.evenly_spaced(), crowded, *(rng.uniform(0, 2 * np.pi, 3) for _ in range(4))]


@pytest.mark.parametrize("lang", sorted(PROGRAMS))
def test_doc_example_prints_the_python_numbers(demo, lang):
    """Margin and J* of the same library to 1e-12 (scipy's to 1e-9), spacing and payload clearance to 1e-12 m."""
    problem, art, folder = demo
    program = Path(PROGRAMS[lang]).stem + ("_cpp" if lang == "cpp" else "")
    cost = codegen.compiled_cost(problem, "c", options=art.options, out_dir=art.directory)
    kinds = set()
    for theta in _layouts(problem):
        got = _run(folder, program, theta)
        assert got["problem_hash"] == art.hash
        res = cost.evaluate(theta)
        assert not res.fallback and got["converged"] == "1"
        ref = problem.evaluate(theta, backend="python")
        margin, h2 = float(got["margin"]), float(got["h2_cost"])
        assert abs(margin - res.margin) <= 1e-12 * abs(res.margin)
        assert abs(h2 - res.h2_cost) <= 1e-12 * abs(res.h2_cost)
        assert abs(margin - ref.margin_closed_form) <= 1e-9 * abs(ref.margin_closed_form)
        assert abs(h2 - ref.h2_cost) <= 1e-9 * abs(ref.h2_cost)
        assert math.isclose(float(got["spacing_violation"]), problem.spacing_violation(theta), rel_tol=0, abs_tol=1e-12)
        report = problem.clearance_report(theta)
        assert abs(float(got["payload_clearance"]) - report.payload_clearance) <= 1e-12
        expected = [(v.module, v.part, v.clearance) for v in report.violations if v.kind == "payload"]
        assert [(m, p) for m, p, _ in got["violations"]] == [(m, p) for m, p, _ in expected]
        for (_, _, c), (_, _, e) in zip(got["violations"], expected):
            assert abs(c - e) <= 1e-12
        assert got["buildable"] == ("1" if report.buildable else "0")
        kinds.add((report.payload_clearance >= 0, problem.spacing_violation(theta) > 0))
    # buildable, rotor over the payload, modules too close: every branch of the programs ran
    assert {(True, False), (False, False), (True, True)} <= kinds


def test_cpp_example_evaluates_a_heavier_payload_with_the_same_library(demo):
    """The C++ program's third evaluation (mass and inertia × 1.25 in p): scipy's numbers of that problem to 1e-9."""
    problem, _, folder = demo
    heavier = Problem(problem.payload.with_mass(1.25 * problem.payload.mass), problem.n_modules)
    for theta in _layouts(problem)[:4]:
        got = _run(folder, "cost_demo_cpp", theta)
        assert float(got["heavier_mass"]) == pytest.approx(heavier.payload.mass, rel=1e-15)
        ref = heavier.evaluate(theta, backend="python")
        assert got["heavier_converged"] == "1"
        assert abs(float(got["heavier_margin"]) - ref.margin_closed_form) <= 1e-9 * abs(ref.margin_closed_form)
        assert abs(float(got["heavier_h2_cost"]) - ref.h2_cost) <= 1e-9 * abs(ref.h2_cost)
        assert abs(float(got["heavier_margin"]) - float(got["margin"])) > 1e-3 * abs(ref.margin_closed_form)


def test_header_declares_every_function_for_cplusplus(demo):
    """Every declaration of the header is inside an extern "C" block (a C++ program links against the library)."""
    _, art, _ = demo
    depth, outside = 0, []
    for line in art.header.read_text().splitlines():
        if line.startswith('extern "C" {'):
            depth += 1
        elif line.startswith('} /* extern "C" */'):
            depth -= 1
        elif "(" in line and line.rstrip().endswith(");") and depth == 0:
            outside.append(line)
    assert depth == 0 and not outside, outside
