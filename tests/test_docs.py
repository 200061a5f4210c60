"""The README and docs/ pages: their code blocks run, their commands parse, their names exist.

* Every ```python block is executed as written in a temporary directory: it defines
  every name it uses (no prelude from the page's text).  Blocks that take minutes as written run in the default suite with the
  reduced arguments listed in :data:`REDUCED` (the same calls, shorter durations and
  fewer runs); :func:`test_python_block_as_written` runs them as written under
  ``-m slow``.
* Every ```bash line that calls ``casadi-codesign`` is parsed by the CLI's own argparse
  parser; the cheap ones (:data:`RUN`) are also run.  The README's two set-up commands
  are checked to be the install-and-run and the test commands.
* The README's layout section names only modules that exist, and every public name
  the pages show as ``from casadi_codesign... import name`` imports from there.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from casadi_codesign.cli.main import build_parser, main

pytestmark = pytest.mark.wheel

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)

#: (page, text as written, text run in the default suite): long computations shortened.
REDUCED = {
    "README.md": [
        (
            'formulations.solve(problem, "nelder-mead", starts=8, seed=0)',
            'formulations.solve(problem, "nelder-mead", starts=1, seed=0)',
        ),
    ],
    "generated-code.md": [
        # The same calls on the CasADi virtual machine instead of a C compile (minutes at -O3 on a loaded machine).
        (
            'compiled_cost(problem, "c", options=CodegenOptions(gradient=True))',
            'compiled_cost(problem, "casadi", options=CodegenOptions(gradient=True))',
        ),
    ],
    "simulation-and-paper.md": [
        ("SimulationOptions(duration=60,", "SimulationOptions(duration=2,"),
        (
            'covariance_check(ev, "linear", runs=200, duration=200)',
            'covariance_check(ev, "linear", runs=4, duration=20)',
        ),
    ],
    "studies.md": [
        ('Study.from_file("studies/quick.toml")', 'Study.from_file("small.toml")'),
        ('study.run(executor="processes", workers=2)', 'study.run(executor="serial")'),
    ],
}

#: A two-case study the studies page's Python block runs on in the default suite.
SMALL_STUDY = """[study]
name = "small"
seed = 1

[defaults]
formulation = "nelder-mead"
backend = "python"
starts = 1
options = { xatol = 1e-2, fatol = 1e-4, max_evaluations = 30 }

[grid]
payload = ["panel-a"]
modules = [3, 4]
"""

#: casadi-codesign commands run (not only parsed) in the default suite: each takes seconds.
RUN = {
    "casadi-codesign evaluate --payload panel-b --theta 1.5708,3.4,6.02 --json eval.json",
    "casadi-codesign evaluate --payload panel-b --theta-deg 90,195,345",
    "casadi-codesign evaluate --design eval.json",  # the design file the line before in the same block wrote
    "casadi-codesign simulate --payload panel-a --theta 0,1.5708,3.1416,4.7124 --scenario step --noise-intensity 0",
}


def _blocks(lang: str) -> list[tuple[str, int, str]]:
    out = []
    for page in PAGES:
        for i, m in enumerate(b for b in FENCE.finditer(page.read_text()) if b.group(1) == lang):
            out.append((page.name, i, m.group(2)))
    return out


PYTHON = _blocks("python")
BASH = _blocks("bash")


def _commands(text: str) -> list[str]:
    """Shell lines of a block without comments (``a && b`` gives both)."""
    out = []
    for line in text.splitlines():
        line = line.split(" #")[0].strip()
        if line and not line.startswith("#"):
            out += [part.strip() for part in line.split("&&")]
    return out


def _run_block(page: str, code: str, tmp_path, monkeypatch, reduced: bool) -> None:
    if reduced:
        for written, shortened in REDUCED.get(page, []):
            assert written in code, f"{page}: the reduced call {written!r} is no longer in the block; update REDUCED"
            code = code.replace(written, shortened)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path / "cache"))
    (tmp_path / "small.toml").write_text(SMALL_STUDY)
    namespace: dict = {"__name__": "__main__"}
    exec(compile(code, f"{page}:python", "exec"), namespace)


def test_pages_have_code_blocks():
    assert {p for p, _, _ in PYTHON} >= {"README.md", "simulation-and-paper.md", "studies.md", "generated-code.md"}
    assert len(BASH) >= 8


@pytest.mark.parametrize("page,index,code", PYTHON, ids=[f"{p}-{i}" for p, i, _ in PYTHON])
def test_python_block_runs(page, index, code, tmp_path, monkeypatch):
    _run_block(page, code, tmp_path, monkeypatch, reduced=True)


@pytest.mark.slow
@pytest.mark.parametrize(
    "page,index,code", [b for b in PYTHON if b[0] in REDUCED], ids=[f"{p}-{i}" for p, i, _ in PYTHON if p in REDUCED]
)
def test_python_block_as_written(page, index, code, tmp_path, monkeypatch):
    if page == "studies.md":
        # The block reads the repository's study file; run it on a copy so nothing is written in the tree.
        (tmp_path / "studies").mkdir()
        (tmp_path / "studies" / "quick.toml").write_text((ROOT / "studies" / "quick.toml").read_text())
    _run_block(page, code, tmp_path, monkeypatch, reduced=False)


@pytest.mark.parametrize("page,index,text", BASH, ids=[f"{p}-{i}" for p, i, _ in BASH])
def test_bash_block_commands_are_valid(page, index, text, tmp_path, monkeypatch, capsys):
    parser = build_parser()
    for command in _commands(text):
        argv = shlex.split(command)
        if argv[0] == "casadi-codesign":
            try:
                parser.parse_args(argv[1:])
            except SystemExit as exc:
                pytest.fail(
                    f"{page}: `{command}` is not a valid invocation (argparse exit {exc.code}): "
                    f"{capsys.readouterr().err.strip()}"
                )
            if command in RUN:
                monkeypatch.chdir(tmp_path)
                monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path / "cache"))
                assert main(argv[1:]) == 0, command
        elif argv[0] == "python" and argv[1].endswith(".py"):
            assert (ROOT / argv[1]).is_file(), f"{page}: `{command}` names a script that does not exist"
        else:
            assert argv[0] in {"python3", "pip", "python", ".", "sqlite3"}, f"{page}: unexpected command `{command}`"


def test_readme_set_up_commands():
    text = (ROOT / "README.md").read_text()
    setup = text[text.index("## Set up") : text.index("## Command line")]
    blocks = [b.group(2).strip() for b in FENCE.finditer(setup) if b.group(1) == "bash"]
    assert blocks == [
        "python3 -m venv .venv && . .venv/bin/activate && pip install -e . && casadi-codesign optimize",
        "pip install -q -e '.[test]' && python -m pytest -q",
    ]
    ci = (ROOT / ".ci" / "run").read_text()
    assert blocks[1] in ci, ".ci/run must run the README's test command"


def _shown_imports() -> list[tuple[str, str, str]]:
    """``(page, module, name)`` for every ``from casadi_codesign... import name`` in a page's code blocks and text."""
    found = set()
    for page in PAGES:
        for m in re.finditer(r"from (casadi_codesign[\w.]*) import (\([^)]*\)|[^\n#`]+)", page.read_text()):
            for name in re.split(r"[,\s()]+", m.group(2)):
                if name:
                    found.add((page.name, m.group(1), name))
    return sorted(found)


@pytest.mark.parametrize("page,module,name", _shown_imports())
def test_public_name_imports_from_where_the_docs_say(page, module, name):
    mod = __import__(module, fromlist=[name])
    assert hasattr(mod, name), f"{page} shows `from {module} import {name}`, which fails"
    assert not name.startswith("_")


def test_dotted_names_in_the_pages_exist():
    """``casadi_codesign.x.y`` in the text names a module or an attribute that exists."""
    import importlib

    for page in PAGES:
        for dotted in set(re.findall(r"`(casadi_codesign(?:\.\w+)+)", page.read_text())):
            parts = dotted.split(".")
            for i in range(len(parts), 0, -1):
                try:
                    obj = importlib.import_module(".".join(parts[:i]))
                except ModuleNotFoundError:
                    continue
                for attr in parts[i:]:
                    assert hasattr(obj, attr), f"{page}: `{dotted}` does not exist"
                    obj = getattr(obj, attr)
                break


def test_paths_in_the_pages_exist():
    for page in PAGES:
        for path in set(
            re.findall(
                r"`((?:casadi_codesign|formulations|scripts|benchmarks|studies)/[\w/.]+\.(?:py|toml|md))`",
                page.read_text(),
            )
        ):
            assert (ROOT / path).is_file(), f"{page.name} names `{path}`, which does not exist"


def test_readme_layout_matches_the_tree():
    """Every module the layout section names exists, and every module of the package is named there."""
    text = (ROOT / "README.md").read_text()
    layout = text[text.index("## Layout") :]
    files = [*(ROOT / "casadi_codesign").rglob("*.py"), *(ROOT / "formulations").glob("*.py")]
    modules = {f.stem for f in files if not f.stem.startswith("__")}
    folders = {f.parent.name for f in files if f.name == "__init__.py"} - {"casadi_codesign"}
    # Module names are the backticked lower-case words outside parentheses (those list public names).
    named = set(re.findall(r"`([a-z_]+)`(?![/\w])", re.sub(r"\([^)]*\)", "", layout)))
    named_folders = set(re.findall(r"`([a-z_]+)/`", layout))
    assert named <= modules | {"formulations"}, f"README layout names modules that do not exist: {named - modules}"
    assert modules <= named, f"README layout does not name: {sorted(modules - named)}"
    assert folders <= named_folders | {"formulations"}, (
        f"README layout does not list: {sorted(folders - named_folders)}"
    )


def test_no_machine_paths_in_pages():
    for page in PAGES:
        assert not re.search(r"/(work|root|tmp)/", page.read_text()), page.name
