"""Sizing: module counts, max payload mass, hover limit; consistency with optimize."""

import json
import re

import numpy as np
import pytest

from casadi_codesign import Problem, formulations, load_payload
from casadi_codesign.cli.main import main
from casadi_codesign.payload.uncertainty import Uncertainty
from casadi_codesign.study.sizing import size


@pytest.fixture(scope="module")
def target():
    """A target margin between panel C's best 2-module and 3-module margins (whatever disturbance model).

    Midway between the two best margins found by an independent search (Nelder-Mead, 6 starts at
    2 modules: with 2 starts it ends in a poor pair of keep-out windows; 2 starts at 3 modules).
    """
    payload, _ = load_payload("panel-c")
    return 0.5 * (_best(payload, 2, starts=6) + _best(payload, 3, starts=2))


def _strict_json(path):
    def bad(token):
        raise ValueError(f"non-JSON number {token}")

    return json.loads(path.read_text(), parse_constant=bad)


def _best(payload, n, mass=None, starts=4):
    """Best margin by an independent search (Nelder-Mead from plain uniform starts, ``screen=1``).

    Plain starts keep this search as weak as the sizing's one-start runs below: with
    screened starts it finds better 2-module layouts than ``size --starts 1`` does, and
    the midpoint target then falls where the two searches' basins differ.
    """
    prob = Problem(payload if mass is None else payload.with_mass(mass), n)
    return formulations.solve(prob, "nelder-mead", starts=starts, screen=1).margin


def test_size_is_consistent_with_optimize_quick(tmp_path, target, capsys):
    """Default-run variant: Nelder-Mead sizing, coarse bisection, N = 3 checked against optimize."""
    out = tmp_path / "size.json"
    assert (
        main(
            [
                "size",
                "--payload",
                "panel-c",
                "--target-margin",
                str(target),
                "--max-modules",
                "3",
                "--formulation",
                "nelder-mead",
                "--starts",
                "1",
                "--mass-tolerance",
                "0.3",
                "--noise-intensity",
                "1",
                "--screen",
                "0",
                "--seeds",
                "1",
                "--quiet",
                "--no-plot",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    # The printed table's columns carry their units (the module count is a count).
    printed = capsys.readouterr().out.splitlines()
    header = next(line for line in printed if line.startswith("  modules"))
    columns = re.split(r"\s{2,}", header.strip())
    assert columns[0] == "modules" and all(re.search(r"\[[^\]]+\]$", c) for c in columns[1:]), header
    assert " σ " in printed[0] and "W = " in printed[0], printed[0]
    d = _strict_json(out)
    rows = {r["modules"]: r for r in d["rows"]}
    assert d["smallest_modules"] == 3 and rows[2]["margin"] < target <= rows[3]["margin"]
    payload, _ = load_payload("panel-c")
    assert _best(payload, 2, starts=6) < target
    lo, hi = rows[3]["max_mass_bracket"]
    assert _best(payload, 3, lo, starts=2) >= target * (1 - 1e-6)
    assert _best(payload, 3, hi * 1.02, starts=2) < target
    _check_row_against_insertions(payload, rows[2], rows[3], d["noise_intensity"])


def _check_row_against_insertions(payload, previous, row, intensity):
    """A row is never below the previous row's layout with one module added anywhere allowed.

    Independent of the sizing search: every allowed angle of a 720-point grid for the added
    module, each layout checked for buildability and evaluated on the scipy pipeline.
    """
    prob = Problem(payload, row["modules"])
    grid = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    best = -np.inf
    for phi in grid:
        lay = np.sort(np.append(np.mod(previous["theta"], 2 * np.pi), phi))
        if prob.spacing_violation(lay) == 0.0 and prob.buildable(lay):
            best = max(best, prob.evaluate(lay).margin_closed_form / np.sqrt(intensity))
    assert np.isfinite(best)
    assert row["margin"] >= best - 1e-6 * abs(best), (row["margin"], best)
    assert row["search"]["insertion_best_layout_margin"] == pytest.approx(best, rel=1e-9)
    # The row keeps the best of its searches, and says which.
    kept = row["search"]["kept"]
    assert row["margin"] == pytest.approx(row["search"][kept], rel=1e-12)
    others = [row["search"][k] for k in ("formulation", "insertion", "screened") if row["search"][k] is not None]
    assert row["margin"] >= max(others) * (1 - 1e-12)
    assert row["note"] == "" or row["margin"] < previous["margin"]


def test_size_has_no_modules_option(capsys):
    with pytest.raises(SystemExit):
        main(["size", "--help"])
    text = capsys.readouterr().out
    assert "--modules" not in text.replace("--max-modules", "").replace("--min-modules", "")
    assert "--screen K" in text and "default 48" in text
    assert main(["size", "--payload", "panel-a", "--target-margin", "1", "--modules", "3"]) == 2
    assert "unrecognized arguments: --modules 3" in capsys.readouterr().err
    assert main(["size", "--payload", "panel-a", "--target-margin", "1", "--seeds", "0"]) == 2
    assert "--seeds must be an integer >= 1, got 0" in capsys.readouterr().err


@pytest.mark.slow
def test_size_is_consistent_with_optimize(tmp_path, target):
    out, png = tmp_path / "size.json", tmp_path / "size.png"
    assert (
        main(
            [
                "size",
                "--payload",
                "panel-c",
                "--target-margin",
                str(target),
                "--max-modules",
                "3",
                "--starts",
                "2",
                "--mass-tolerance",
                "0.08",
                "--noise-intensity",
                "1",
                "--quiet",
                "--json",
                str(out),
                "--plot",
                str(png),
            ]
        )
        == 0
    )
    assert png.stat().st_size > 10_000
    d = _strict_json(out)
    rows = {r["modules"]: r for r in d["rows"]}
    assert set(rows) == {2, 3}
    assert {"modules", "theta", "margin", "max_mass", "hover_limit_mass"} <= set(rows[2])
    assert d["smallest_modules"] == 3
    payload, _ = load_payload("panel-c")
    # N - 1 modules below the target, N at or above it, by an independent search.
    assert _best(payload, 2) < target <= _best(payload, 3)
    for n in (2, 3):
        row = rows[n]
        prob = Problem(payload, n)
        assert abs(prob.evaluate(row["theta"]).margin_closed_form - row["margin"]) <= 1e-9 * row["margin"]
        lo, hi = row["max_mass_bracket"]
        assert lo == row["max_mass"] and hi <= lo * 1.09
        # max_mass meets the target; a step above the bracket does not.
        assert _best(payload, n, row["max_mass"]) >= target * (1 - 1e-6)
        assert _best(payload, n, hi * 1.02) < target
        assert row["hover_limit_mass"] > row["max_mass"]
    # N = 2 does not meet the target at the nominal mass, so its max mass is below it.
    assert rows[2]["max_mass"] < payload.mass < rows[3]["max_mass"]
    _check_row_against_insertions(payload, rows[2], rows[3], d["noise_intensity"])
    assert rows[3]["search"]["screened_layouts"] == 48


def test_size_skips_counts_that_do_not_fit():
    payload, _ = load_payload("panel-a")
    res = size(payload, 1.0, max_modules=3, min_modules=3, problem_options={"clearance": 2.0})
    assert res.rows == [] and res.skipped[0]["modules"] == 3 and "too small" in res.skipped[0]["reason"]
    assert res.smallest_modules is None
    json.dumps(res.to_dict(), allow_nan=False)


def test_size_margin_scales_with_noise_intensity():
    payload, _ = load_payload("panel-b")
    kw = {"max_modules": 2, "mass_tolerance": 0.5, "starts": 1, "screened": 0, "seeds": 1}
    m1 = size(payload, 0.1, noise_intensity=1.0, **kw).rows[0].margin
    m4 = size(payload, 0.1, noise_intensity=4.0, **kw).rows[0].margin
    assert abs(m4 - 0.5 * m1) <= 1e-12 * m1


@pytest.mark.slow
def test_robust_size_is_below_nominal_size(target):
    payload, _ = load_payload("panel-c")
    unc = Uncertainty(mass=(0.8 * payload.mass, 1.2 * payload.mass), com_radius=0.05)
    kw = {"max_modules": 3, "mass_tolerance": 0.1, "starts": 1}
    nominal = size(payload, target, **kw)
    robust = size(payload, target, uncertainty=unc, robust_options={"refine": False}, **kw)
    for rn, rr in zip(nominal.rows, robust.rows):
        assert rr.margin <= rn.margin + 1e-9
        assert rr.max_mass <= rn.max_mass * 1.1
    assert np.isfinite(robust.rows[-1].margin)


def test_layout_capacity_hover_limit_is_the_thrust_limit_at_panel_a_corners():
    """Corners of panel A share the load equally: hover is lost when every rotor reaches u_h."""
    from casadi_codesign.study.sizing import layout_capacity

    payload, _ = load_payload("panel-a")
    prob = Problem(payload, 4)
    corners = np.pi / 4 + np.pi / 2 * np.arange(4)
    cap = layout_capacity(prob, corners, target_margin=2.5, noise_intensity=0.01, mass_tolerance=1e-6)
    analytic = 16 * prob.module.thrust_max / prob.model.gravity - 4 * prob.module.mass
    assert abs(cap["hover_limit_mass"] - analytic) <= 2e-6 * analytic
    m = cap["max_mass"]
    above = Problem(payload.with_mass(m * (1 + 1e-4)), 4).evaluate(corners).margin_closed_form / 0.1
    below = Problem(payload.with_mass(m), 4).evaluate(corners).margin_closed_form / 0.1
    assert below >= 2.5 > above


def test_screening_on_the_formulations_own_graph_matches_scipy(monkeypatch):
    """Sizing screens its seeds on the default formulation's NLP graph: same margins and seeds as the scipy path.

    The graph is the formulation's own (its record's ``screen``), run interpreted here so that
    nothing is compiled; the reference is each layout's scipy evaluation.
    """
    from casadi_codesign.formulations import DEFAULT, ipopt_symbolic
    from casadi_codesign.study import sizing_search
    from casadi_codesign.study.layouts import Screening, random_buildable_layouts, screen_layouts

    built = []
    original = ipopt_symbolic.SymbolicBuilder

    def interpreted(problem, path, *args, **kwargs):
        built.append(path)
        return original(problem, "casadi", *args, **kwargs)

    monkeypatch.setattr(ipopt_symbolic, "SymbolicBuilder", interpreted)
    problem = Problem(load_payload("panel-c")[0], 3)
    layouts = random_buildable_layouts(problem, 8, np.random.default_rng(5))
    score = sizing_search.screen_score(problem, DEFAULT)
    assert built == ["c"]  # the formulation asks for its generated library
    kept, record = screen_layouts(problem, layouts, 3, score=score)
    scipy_margins = np.array([problem.evaluate(th, backend="python").margin for th in layouts])
    assert isinstance(record, Screening) and record.statuses == ["ok"] * 8
    assert np.allclose(record.margins, scipy_margins, rtol=1e-9, atol=0)
    assert np.array_equal(kept, layouts[np.argsort(-scipy_margins)[:3]])
    kept_scipy, _ = screen_layouts(problem, layouts, 3)
    assert np.array_equal(kept, kept_scipy)
    # A formulation without generated code screens on the scipy path.
    assert sizing_search.screen_score(problem, "nelder-mead") is None
