"""Input checks shared by the API and the CLI: seeds, counts, angles, output paths, JSON, slugs."""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from casadi_codesign import Problem, formulations, load_payload
from casadi_codesign.checks import check_count, check_output_dir, check_output_file, check_seed, safe_slug
from casadi_codesign.cli import main
from casadi_codesign.cli.common import default_plot_path
from casadi_codesign.errors import CodesignError, ParameterError, PayloadFileError
from casadi_codesign.files import json_text, to_jsonable, write_json_atomic


def _strict_load(text):
    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def _walk(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _walk(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _walk(v)
    else:
        yield obj


# ------------------------------------------------------------------ JSON
def test_json_writer_maps_every_non_finite_float_to_null(tmp_path):
    data = {
        "a": math.inf,
        "b": [np.float64("nan"), np.float32("-inf"), 1.5],
        "c": np.array([np.inf, 2.0]),
        "d": {"e": (float("nan"),)},
        "f": "text",
    }
    path = write_json_atomic(tmp_path / "x.json", data)
    text = path.read_text()
    back = _strict_load(text)
    assert back == {"a": None, "b": [None, None, 1.5], "c": [None, 2.0], "d": {"e": [None]}, "f": "text"}
    for token in ("NaN", "Infinity", '"inf"', '"nan"', '"-inf"'):
        assert token not in text


@given(
    st.recursive(
        st.floats() | st.integers() | st.text(max_size=5) | st.none() | st.booleans(),
        lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=4),
        max_leaves=20,
    )
)
@settings(max_examples=60, deadline=None)
def test_json_text_is_standard_json_for_any_floats(obj):
    back = _strict_load(json_text(obj))
    for v in _walk(back):
        assert not (isinstance(v, float) and not math.isfinite(v))
    finite = [v for v in _walk(to_jsonable(obj)) if isinstance(v, float)]
    assert all(math.isfinite(v) for v in finite)


def test_evaluation_json_has_only_numbers(tmp_path, panel_problems):
    prob = panel_problems["panel-a"]
    out = tmp_path / "ev.json"
    assert main(["evaluate", "--theta", ",".join(map(str, prob.evenly_spaced())), "--json", str(out)]) == 0
    back = _strict_load(out.read_text())
    assert back["theta"] == pytest.approx(list(prob.evenly_spaced()))


# ------------------------------------------------------------------ angles
@pytest.mark.parametrize("bad", [1e308, -1e308, math.inf, math.nan, 1e3])
def test_api_refuses_non_finite_and_absurd_angles(panel_problems, bad):
    prob = panel_problems["panel-a"]
    theta = prob.evenly_spaced()
    theta[1] = bad
    with pytest.raises(ParameterError, match="theta"):
        prob.evaluate(theta)


def test_api_accepts_a_few_turns_only_with_wrap(panel_problems):
    prob = panel_problems["panel-a"]
    base = prob.evaluate(prob.evenly_spaced())
    with pytest.raises(ParameterError, match="wrap=True"):  # beyond one turn: degrees by mistake?
        prob.evaluate(prob.evenly_spaced() + 6 * 2 * np.pi)
    turned = prob.evaluate(prob.evenly_spaced() + 6 * 2 * np.pi, wrap=True)  # six turns: the same layout
    assert abs(turned.margin - base.margin) <= 1e-9 * abs(base.margin)


# ------------------------------------------------------------------ seeds and counts
@pytest.mark.parametrize("seed", [-1, 1.5, "3", True, 2**64])
def test_check_seed_refuses(seed):
    with pytest.raises(ParameterError, match="non-negative integer"):
        check_seed(seed)


def test_check_seed_and_count_accept():
    assert check_seed(np.int64(7)) == 7 and check_seed(0) == 0
    assert check_count(np.int32(3), "modules") == 3


@pytest.mark.parametrize("value", [0, -2, 2.5, 4.0, "4", None, False])
def test_check_count_refuses(value):
    with pytest.raises(ParameterError, match="integer >= 1"):
        check_count(value, "modules")


def test_solve_refuses_a_negative_seed(panel_problems):
    with pytest.raises(ParameterError, match="non-negative integer"):
        formulations.solve(panel_problems["panel-a"], "nelder-mead", starts=1, seed=-1)


@pytest.mark.parametrize(
    "argv",
    [
        ["optimize", "--seed", "-1"],
        ["compare", "--seed", "-1"],
        ["simulate", "--theta", "0,1,2,3", "--seed", "-1"],
        ["optimize", "--modules", "0"],
        ["evaluate", "--theta", "1", "--modules", "-3"],
        ["compare", "--starts", "0"],
        ["optimize", "--starts", "2.5"],
        ["bench", "--seed", "x"],
    ],
)
def test_cli_refuses_bad_seeds_and_counts_with_usage_error(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "integer" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) <= 2 and "--help" in err


@pytest.mark.parametrize("modules", ["0", "-1", "2.5", '"4"', "true"])
def test_payload_toml_modules_must_be_a_positive_integer(tmp_path, modules):
    path = tmp_path / "p.toml"
    path.write_text(
        f"[payload]\nvertices = [[0,0],[1,0],[1,1],[0,1]]\nthickness = 0.02\nmass = 1.0\nmodules = {modules}\n"
    )
    with pytest.raises(PayloadFileError, match="modules must be a positive integer"):
        load_payload(path)


def test_problem_refuses_zero_modules():
    payload, _ = load_payload("panel-a")
    for n in (0, -1, 2.0):
        with pytest.raises(ParameterError, match="modules"):
            Problem(payload, n)


# ------------------------------------------------------------------ simulation memory
def test_simulation_refuses_runs_that_do_not_fit(capsys):
    rc = main(["simulate", "--theta", "0.785,2.356,3.927,5.498", "--control-rate", "1e9", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "GiB" in err and "limit" in err and "--control-rate" in err
    assert "Traceback" not in err


def test_memory_estimate_grows_with_steps():
    from casadi_codesign.simulation import SimulationOptions

    a = SimulationOptions(duration=10.0).memory_estimate(16)
    b = SimulationOptions(duration=20.0).memory_estimate(16)
    # Linear in the number of steps (plus one stored initial state), at least 8 bytes per state entry.
    assert b == pytest.approx(2 * a, rel=1e-3)
    assert a >= 8 * 12 * 2000


# ------------------------------------------------------------------ output paths
def test_output_file_checks_name_the_path_and_the_problem(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(ParameterError, match="is a folder"):
        check_output_file(tmp_path, "--json")
    with pytest.raises(ParameterError, match="is a file, not a folder"):
        check_output_file(f / "x.json", "--json")
    with pytest.raises(ParameterError, match="is a file, not a folder"):
        check_output_dir(f, "--out")
    assert check_output_file(tmp_path / "new" / "x.json", "--json") == tmp_path / "new" / "x.json"
    assert not (tmp_path / "new").exists()  # checking creates nothing
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def test_output_file_in_unwritable_folder(tmp_path):
    # A folder no process may create files in, root included: the probe write fails.
    with pytest.raises(ParameterError, match="files cannot be created in the folder '/proc'"):
        check_output_file(Path("/proc") / "x.json", "--json")
    if os.geteuid() != 0:  # permission bits bind only non-root users
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            with pytest.raises(ParameterError, match="not writable"):
                check_output_file(ro / "x.json", "--json")
        finally:
            ro.chmod(0o700)


@pytest.mark.parametrize(
    "argv_tail, expect",
    [
        (["codegen", "--out", "{file}"], "is a file, not a folder"),
        (["evaluate", "--theta", "0,1,2,3", "--json", "{dir}"], "is a folder"),
        (["evaluate", "--theta", "0,1,2,3", "--json", "{file}/x.json"], "is a file, not a folder"),
        (["simulate", "--theta", "0,1,2,3", "--csv", "{file}/x.csv"], "is a file, not a folder"),
        (["optimize", "--plot", "{dir}"], "is a folder"),
        (["evaluate", "--payload", "{dir}", "--theta", "0,1,2,3"], "is a folder"),
    ],
)
def test_cli_checks_paths_before_computing(tmp_path, capsys, monkeypatch, argv_tail, expect):
    f = tmp_path / "file.txt"
    f.write_text("x")
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path / "cache"))
    argv = [a.format(file=f, dir=tmp_path) for a in argv_tail]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and str(tmp_path) in err
    assert "Errno" not in err and len(err.splitlines()) == 1
    assert not (tmp_path / "cache").exists()  # nothing generated before the check


# ------------------------------------------------------------------ default output names
@pytest.mark.parametrize(
    "name, slug",
    [
        ("../escaped", "escaped"),
        ("/etc/passwd", "etc-passwd"),
        ("a/b/c", "a-b-c"),
        ("..", "payload"),
        ("", "payload"),
        ("panel a (v2)", "panel-a-v2"),
    ],
)
def test_safe_slug(name, slug):
    assert safe_slug(name) == slug


@given(st.text(max_size=80))
@settings(max_examples=200, deadline=None)
def test_default_plot_path_stays_in_the_working_directory(name):
    path = default_plot_path(name)
    assert path.parent == Path.cwd()
    assert path.name.endswith("-layout.png") and not path.name.startswith(".")
    assert os.sep not in path.name and (os.altsep is None or os.altsep not in path.name)


def test_errors_are_codesign_errors():
    assert issubclass(ParameterError, CodesignError)


@pytest.mark.parametrize("modules", ["0,2", "-4", ",", "2,x"])
def test_bench_module_list_must_be_positive_integers(modules, capsys):
    assert main(["bench", "--modules", modules, "--quiet"]) == 2
    assert "--modules must be comma-separated" in capsys.readouterr().err
