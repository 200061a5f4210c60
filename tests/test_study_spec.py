"""Study files: validation naming file, key and line; stable keys, seeds and definitions."""

from __future__ import annotations

import hashlib
import json

import pytest

from casadi_codesign import Problem, ThrustModule, Weights, load_payload
from casadi_codesign.cli.main import main
from casadi_codesign.errors import StudyDatabaseError, StudyFileError
from casadi_codesign.study import Study
from casadi_codesign.study.execute import build_case_problem
from casadi_codesign.study.spec import load_base_payload

from _studies import ROOT, SMALL_STUDY, write_study


# ---------------------------------------------------------------------- file format
def test_expansion_keys_seeds_and_definitions(tmp_path):
    study = Study.from_file(write_study(tmp_path))
    assert len(study.cases) == 5
    again = Study.from_file(write_study(tmp_path, name="copy.toml"))
    assert [c.key for c in again.cases] == [c.key for c in study.cases]
    for case in study.cases:
        # the key is the SHA-256 of the canonical JSON of the definition, computed here independently
        text = json.dumps(case.definition, sort_keys=True, separators=(",", ":"))
        assert case.key == hashlib.sha256(text.encode()).hexdigest()[:16]
    # an integer mass is the same case as the float; another mass or study seed is another case
    alt = SMALL_STUDY.replace("mass = 0.7", "mass = 0.70").replace("mass = [0.5, 0.9]", "mass = [0.5, 0.9]")
    assert [c.key for c in Study.from_file(write_study(tmp_path, alt, "alt.toml")).cases] == study.spec.keys
    other_seed = Study.from_file(write_study(tmp_path, SMALL_STUDY.replace("seed = 7", "seed = 8"), "s8.toml"))
    assert set(other_seed.spec.keys).isdisjoint(study.spec.keys)
    assert all(a.definition["seed"] != b.definition["seed"] for a, b in zip(study.cases, other_seed.cases))
    # the definition is complete: its Problem is the one built by hand from the same numbers
    d = study.cases[2].definition
    assert (d["payload"], d["modules"], d["mass"], d["module"]["thrust_max"]) == ("panel-b", 3, 0.7, 5.0)
    payload, _ = load_payload("panel-b", 0.7)
    by_hand = Problem(payload, 3, module=ThrustModule(thrust_max=5.0), weights=Weights())
    from_definition = build_case_problem(d, load_base_payload("panel-b", None)[0])
    assert json.dumps(from_definition.describe(), sort_keys=True) == json.dumps(by_hand.describe(), sort_keys=True)
    # explicit seeds are used as given
    seeded = Study.from_dict({"study": {"name": "x"}, "grid": {"seed": [3, 11], "payload": ["panel-c"]}})
    assert [c.definition["seed"] for c in seeded.cases] == [3, 11]


def test_payload_file_weights_disturbance_clearance(tmp_path):
    box = tmp_path / "box.toml"
    box.write_text(
        '[payload]\nname = "box"\nvertices = [[0, 0], [0.6, 0], [0.6, 0.4], [0, 0.4]]\n'
        "thickness = 0.01\nmass = 0.8\nmodules = 3\n"
    )
    data = {
        "study": {"name": "files", "seed": 3},
        "defaults": {"starts": 1, "options": {"xatol": 1e-3, "fatol": 1e-6, "max_evaluations": 60}},
        "cases": [{"payload": "box.toml", "weights": {"yaw": 20.0}, "disturbance": "physical", "clearance": 0.5}],
    }
    study = Study.from_dict(data, database=tmp_path / "files.sqlite", base_dir=tmp_path)
    (case,) = study.cases
    d = case.definition
    assert d["payload_sha256"] == hashlib.sha256(box.read_bytes()).hexdigest()
    assert (d["modules"], d["mass"], d["weights"]["yaw"], d["weights"]["position_z"]) == (3, 0.8, 20.0, 10.0)
    payload, _ = load_payload(box)
    by_hand = Problem(payload, 3, weights=Weights(yaw=20.0), disturbance="physical", clearance=0.5)
    built = build_case_problem(d, study.spec.payloads["box.toml"])
    assert json.dumps(built.describe(), sort_keys=True) == json.dumps(by_hand.describe(), sort_keys=True)
    assert study.run(executor="serial", progress=False).done == 1
    row = study.results().rows()[0]
    assert abs(by_hand.evaluate(row["theta"]).margin_closed_form - row["margin"]) <= 1e-12 * abs(row["margin"])
    # the file's content is part of the definition: another thickness is another case
    box.write_text(box.read_text().replace("thickness = 0.01", "thickness = 0.02"))
    changed = Study.from_dict(data, database=tmp_path / "files.sqlite", base_dir=tmp_path)
    assert changed.cases[0].key != case.key
    with pytest.raises(StudyDatabaseError, match="1 case"):
        changed.run(executor="serial", progress=False)


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("mass = [0.5, 0.9]", "mas = [0.5, 0.9]"), ["unknown key 'mas'", "line 12", "[grid]"]),
        (
            ("modules = 3\nmass = 0.7", 'modules = "three"\nmass = 0.7'),
            ["modules must be an integer", "'three'", "line 16", "[[cases]] #1"],
        ),
        (
            ("starts = 1", 'starts = 1\nformulation = "simplex"'),
            ["unknown formulation 'simplex'", "nelder-mead", "line 7", "[defaults]"],
        ),
        (("[defaults]", "[defaults]\noptions = { xtol = 1 }\n[oops]"), ["unknown top-level key 'oops'"]),
        (
            (
                "starts = 1\noptions = { xatol = 1e-3, fatol = 1e-6, max_evaluations = 60 }",
                "starts = 1\noptions = { xtol = 1 }",
            ),
            ["no option(s) ['xtol']", "xatol", "[defaults]"],
        ),
        (('payload = ["panel-c"]', 'payload = "panel-c"'), ["must be a non-empty array", "line 10"]),
        (('payload = ["panel-c"]', 'payload = ["missing.toml"]'), ["missing.toml", "does not exist"]),
        (("seed = 7", "seed = 7\nworkers = 3"), ["unknown key 'workers'", "[study]", "line 4"]),
    ],
)
def test_bad_study_files_name_key_file_and_line(tmp_path, edit, expected):
    path = write_study(tmp_path, SMALL_STUDY.replace(*edit))
    with pytest.raises(StudyFileError) as err:
        Study.from_file(path)
    message = str(err.value)
    assert str(path) in message
    for part in expected:
        assert part in message


def test_cli_reports_bad_file_in_one_line(tmp_path, capsys):
    path = write_study(tmp_path, SMALL_STUDY.replace("modules = [3]", "modules = [3.5]"))
    assert main(["study", "run", str(path), "--executor", "serial", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "modules must be an integer" in err and "line 11" in err
    assert not path.with_suffix(".sqlite").exists()


def test_example_studies_parse():
    quick = Study.from_file(ROOT / "studies" / "quick.toml")
    realistic = Study.from_file(ROOT / "studies" / "realistic.toml")
    assert len(quick.cases) >= 10 and len(realistic.cases) > len(quick.cases)
