"""The compile-time announcement of a generated NLP: proportional to the C really generated, learnt from the cache."""

from __future__ import annotations

import json
from pathlib import Path

from casadi_codesign import Problem, load_payload
from casadi_codesign.cost.codegen import CodegenOptions
from casadi_codesign.formulations import nlp_library

#: Largest accepted ratio between an announced compile time and the measured one (either way).
FACTOR = 2.5


def _record(meta: dict) -> dict:
    return json.loads((Path(meta["library"]).parent / f"{Path(meta['source']).stem}.json").read_text())


def test_estimate_from_one_size_predicts_another_within_a_factor(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CASADI_CODESIGN_CACHE", str(tmp_path))
    opts = CodegenOptions(compiler_flags=("-O0",))
    flags = nlp_library.nlp_compiler_flags(opts)
    assert nlp_library.compile_rate(flags) == (nlp_library.SECONDS_PER_MB, 0)  # empty cache: the default rate
    small = Problem(load_payload("panel-c")[0], 2)
    large = Problem(load_payload("panel-a")[0], 6)
    first = _record(nlp_library.nlp_library(small, options=opts))
    assert "at the default rate" in capsys.readouterr().err
    rate, builds = nlp_library.compile_rate(flags)
    assert builds == 1
    second = _record(nlp_library.nlp_library(large, options=opts))
    assert "from 1 earlier build(s) in the cache" in capsys.readouterr().err
    sizes = [r["artifacts"][r["source"]]["bytes"] for r in (first, second)]
    assert sizes[1] > 1.3 * sizes[0]  # two sizes, not one
    # The announced time of the second build came from the first's rate and the second's size.
    assert abs(second["estimated_compile_seconds"] - rate * sizes[1] / 1e6) <= 1e-9 * rate
    for record, size in zip((first, second), sizes):
        predicted = rate * size / 1e6
        measured = record["compile_seconds"]
        assert 1 / FACTOR <= predicted / measured <= FACTOR, (predicted, measured)
    # Other flags do not mix in: their rate is the default.
    assert nlp_library.compile_rate(("-O2",))[1] == 0
