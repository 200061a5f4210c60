"""``casadi_codesign.paper`` sits on top of the package: it imports the rest, nothing in the package imports it."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = "casadi_codesign.paper"


def _module_name(path: Path) -> str:
    """Dotted name of a package source file (``formulations/`` installs as ``casadi_codesign.formulations``)."""
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "formulations":
        parts = ["casadi_codesign", *parts]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def paper_imports(source: str, name: str, is_package: bool = False) -> list[int]:
    """Lines of ``source`` (module ``name``) that import :mod:`casadi_codesign.paper` or one of its modules."""
    package = name if is_package else name.rpartition(".")[0]
    lines = []
    for node in ast.walk(ast.parse(source)):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            targets = [module] + [f"{module}.{a.name}" for a in node.names]
        if any(t == PAPER or t.startswith(PAPER + ".") for t in targets):
            lines.append(node.lineno)
    return lines


def test_the_scanner_finds_every_way_of_importing_the_paper():
    planted = [
        "import casadi_codesign.paper.run",
        "from casadi_codesign import paper",
        "from casadi_codesign.paper.findings import Findings",
        "from .. import paper",
        "from ..paper import report",
        "def f():\n    from ..paper.cases import MAIN",
    ]
    for source in planted:
        assert paper_imports(source, "casadi_codesign.cli.main"), source
    clean = "from .. import formulations\nfrom ..plots import layout\nimport casadi_codesign.simulation\n"
    assert paper_imports(clean, "casadi_codesign.cli.main") == []
    # Inside the sub-package its own imports are not violations of this rule, but they are found.
    assert paper_imports("from .report import Report", "casadi_codesign.paper.run") == [1]


def test_nothing_outside_the_paper_imports_it():
    files = [*(ROOT / "casadi_codesign").rglob("*.py"), *(ROOT / "formulations").rglob("*.py")]
    assert len(files) > 50
    bad = []
    for path in files:
        name = _module_name(path)
        if name == PAPER or name.startswith(PAPER + "."):
            continue
        bad += [
            f"{path.relative_to(ROOT)}:{line}"
            for line in paper_imports(path.read_text(), name, path.name == "__init__.py")
        ]
    assert not bad, "modules outside casadi_codesign/paper/ import it:\n" + "\n".join(bad)


def test_the_package_and_its_cli_load_without_the_paper():
    code = (
        "import sys, casadi_codesign, casadi_codesign.cli, casadi_codesign.simulation, casadi_codesign.plots; "
        f"print(any(m == {PAPER!r} or m.startswith({PAPER!r} + '.') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_every_paper_module_says_what_it_is_for():
    for path in sorted((ROOT / "casadi_codesign" / "paper").glob("*.py")):
        doc = ast.get_docstring(ast.parse(path.read_text()))
        assert doc and len(doc.split()) >= 8, path.name
