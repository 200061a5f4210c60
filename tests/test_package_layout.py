"""The package's shape: no import cycles, no private names used across modules, small modules.

The import graph is read from the source files with ``ast`` (every ``import`` statement,
also those inside functions, except ``if TYPE_CHECKING:`` blocks), so a cycle fails
here even when it would only bite at run time.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "casadi_codesign"
#: Source folder of each mapped sub-package (see [tool.setuptools.package-dir] in pyproject.toml).
MAPPED = {f"{PACKAGE}.formulations": ROOT / "formulations"}
#: Most lines of a module *after* ``ruff format`` (so joining lines cannot meet it): split by concept.
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the package."""
    out: dict[str, Path] = {}
    roots = {PACKAGE: ROOT / PACKAGE, **MAPPED}
    for prefix, folder in roots.items():
        for path in sorted(folder.rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([prefix, *parts])] = path
    return out


MODULES = _modules()
PACKAGES = {name for name, path in MODULES.items() if path.name == "__init__.py"}


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _imports(name: str, path: Path) -> list[tuple[str, list[str], int]]:
    """``(target module, imported names, line)`` for every import in a module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if name in PACKAGES else name.rpartition(".")[0]
    found = []

    def visit(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit(sub)
                continue
            if isinstance(child, ast.Import):
                for alias in child.names:
                    found.append((alias.name, [], child.lineno))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[: len(base) - (child.level - 1)]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                found.append((target, [a.name for a in child.names], child.lineno))
            visit(child)

    visit(tree)
    return found


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {name: set() for name in MODULES}
    for name, path in MODULES.items():
        for target, names, _ in _imports(name, path):
            if target not in MODULES:
                continue
            # "from pkg import sub" imports the sub-module; other names come from the package itself.
            subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in MODULES]
            graph[name].update(subs)
            if len(subs) < len(names) or not names:
                graph[name].add(target)
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if nxt == node:
                continue
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state:
                cycle = dfs(nxt)
                if cycle:
                    return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = dfs(node)
            if cycle:
                return cycle
    return None


def test_the_module_list_covers_the_layers():
    for sub in (
        "payload",
        "vehicle",
        "control",
        "cost",
        "cost.codegen",
        "formulations",
        "simulation",
        "study",
        "cli",
        "plots",
    ):
        assert f"{PACKAGE}.{sub}" in PACKAGES


def test_no_import_cycle_inside_the_package():
    cycle = _find_cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_cycle_finder_finds_a_planted_cycle():
    """The check itself can fail: a graph with a cycle three modules long is reported."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    cycle = _find_cycle(graph)
    assert cycle is not None and cycle[0] == cycle[-1] and set(cycle) == {"a", "b", "c"}
    assert _find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_private_name_imported_from_another_module():
    bad = []
    for name, path in MODULES.items():
        for target, names, line in _imports(name, path):
            if not (target == PACKAGE or target.startswith(PACKAGE + ".")) or target == name:
                continue
            bad += [
                f"{path.relative_to(ROOT)}:{line}: {n} from {target}"
                for n in names
                if n.startswith("_") and n != "__version__"
            ]
    assert not bad, "private names imported across modules:\n" + "\n".join(bad)


def _module_aliases(name: str, tree: ast.AST) -> dict[str, str]:
    """Local name -> package module, for every name an ``import`` binds to a module of the package.

    ``import casadi_codesign.x.y as z`` binds ``z``; ``import casadi_codesign.x`` binds
    ``casadi_codesign`` (attribute chains are followed); ``from casadi_codesign.x import y``
    and ``from . import y`` bind ``y`` when ``y`` is a module.
    """
    package = name if name in PACKAGES else name.rpartition(".")[0]
    aliases: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in MODULES:
                    if alias.asname:
                        aliases[alias.asname] = alias.name
                    else:
                        top = alias.name.split(".")[0]
                        if top in MODULES:
                            aliases[top] = top
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                if f"{target}.{alias.name}" in MODULES:
                    aliases[alias.asname or alias.name] = f"{target}.{alias.name}"
    return aliases


def _dotted(node: ast.AST) -> list[str] | None:
    """``["a", "b", "c"]`` for the expression ``a.b.c``, else None."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    return [node.id, *reversed(parts)]


def _private_attribute_uses(name: str, source: str) -> list[tuple[str, int]]:
    """``(module._name, line)`` for every use of another package module's private name as ``alias._name``."""
    tree = ast.parse(source)
    aliases = _module_aliases(name, tree)
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")):
            continue
        chain = _dotted(node.value)
        if chain is None or chain[0] not in aliases:
            continue
        module = aliases[chain[0]]
        for part in chain[1:]:  # casadi_codesign.cost.problem._x: follow sub-modules
            if f"{module}.{part}" not in MODULES:
                module = None
                break
            module = f"{module}.{part}"
        if module is not None and module != name:
            found.append((f"{module}.{node.attr}", node.lineno))
    return found


def test_no_private_name_used_through_a_module_alias():
    """No ``alias._name`` where ``alias`` is another package module (``self._x`` and a module's own are fine)."""
    bad = [
        f"{path.relative_to(ROOT)}:{line}: {what}"
        for name, path in MODULES.items()
        for what, line in _private_attribute_uses(name, path.read_text())
    ]
    assert not bad, "private names of other modules used through an alias:\n" + "\n".join(bad)


def test_private_attribute_finder_finds_planted_uses():
    """The check itself can fail: uses through ``import … as``, ``from pkg import module`` and dotted chains."""
    here = f"{PACKAGE}.formulations.planted"
    source = (
        f"import {PACKAGE}.cost.problem\n"
        f"from {PACKAGE}.cost.codegen import symbolic as cg_sym\n"
        "from . import ipopt_nlp\n"
        "from .ipopt_nlp import spacing_constraints\n"
        "def _own():\n"
        "    return 1\n"
        "class A:\n"
        "    def f(self, problem):\n"
        "        k = cg_sym._kernels()\n"
        "        e = ipopt_nlp._Builder\n"
        f"        c = {PACKAGE}.cost.problem._private\n"
        "        return self._x, _own(), problem._Q, spacing_constraints, cg_sym.kernels, k, e, c\n"
    )
    found = _private_attribute_uses(here, source)
    assert sorted(found) == [
        (f"{PACKAGE}.cost.codegen.symbolic._kernels", 9),
        (f"{PACKAGE}.cost.problem._private", 11),
        (f"{PACKAGE}.formulations.ipopt_nlp._Builder", 10),
    ]
    # A module's own privates through an alias of itself are its own business.
    own = _private_attribute_uses(f"{PACKAGE}.cost.codegen.symbolic", source)
    assert [what for what, _ in own] == [f"{PACKAGE}.cost.problem._private"]


def test_generated_backends_are_not_imported_with_the_package():
    """Importing the package and listing backends does not load the code generator (lazy registration)."""
    import subprocess
    import sys

    code = (
        "import sys, casadi_codesign, casadi_codesign.cli; from casadi_codesign.cost import backend_names; "
        "assert {'python', 'qp', 'casadi', 'c'} <= set(backend_names()); "
        "print(any(m.startswith('casadi_codesign.cost.codegen') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _formatted_lines(text: str, filename: str = "module.py") -> int:
    """Lines of ``text`` once ``ruff format`` (configured in pyproject.toml) has formatted it."""
    import subprocess

    from ruff.__main__ import find_ruff_bin

    out = subprocess.run(
        [find_ruff_bin(), "format", "--stdin-filename", str(ROOT / filename), "-"],
        input=text,
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    )
    return out.stdout.count("\n")


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_is_small(name):
    path = MODULES[name]
    lines = _formatted_lines(path.read_text(), str(path.relative_to(ROOT)))
    assert lines <= MAX_LINES, f"{path.relative_to(ROOT)} has {lines} formatted lines; split it by concept"


def test_size_is_measured_on_formatted_code():
    """Squeezing does not pass the size check: statements joined with ';' count as the formatter lays them out."""
    squeezed = "def f(a, b):\n    x = a + b; y = a * b; z = {'a': a, 'b': b}; return x, y, z\n" * 3
    assert squeezed.count("\n") == 6
    assert _formatted_lines(squeezed) >= 6 * 3


@pytest.mark.parametrize("name", sorted(PACKAGES))
def test_every_sub_package_says_what_it_owns(name):
    doc = ast.get_docstring(ast.parse(MODULES[name].read_text()))
    assert doc and len(doc.split()) >= 10, f"{name} needs a docstring saying what it owns"


def test_wheel_lists_every_sub_package_and_maps_formulations():
    """pyproject's explicit package list covers every package of the tree (else the wheel silently lacks one)."""
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert set(config["packages"]) == PACKAGES
    assert config["package-dir"] == {f"{PACKAGE}.formulations": "formulations"}
    assert all(name == PACKAGE or name.startswith(PACKAGE + ".") for name in config["packages"])


@pytest.mark.wheel
def test_formulations_import_under_the_package_name():
    import casadi_codesign.formulations as formulations

    assert formulations.__name__ == f"{PACKAGE}.formulations"
    assert Path(formulations.__file__).resolve().parent in {
        MAPPED[formulations.__name__].resolve(),
        Path(__import__(PACKAGE).__file__).resolve().parent / "formulations",
    }
    assert set(formulations.names()) >= {"nelder-mead", "ipopt-closed-form", "ipopt-kkt"}


def test_every_top_level_name_resolves():
    """Each name of ``casadi_codesign.__all__`` is importable from the package (the lazy exports included)."""
    import casadi_codesign
    from casadi_codesign.vehicle.actuation import ACTUATIONS

    for name in casadi_codesign.__all__:
        assert getattr(casadi_codesign, name) is not None, name
    assert casadi_codesign.ACTUATIONS is ACTUATIONS and "module-collective" in casadi_codesign.ACTUATIONS
