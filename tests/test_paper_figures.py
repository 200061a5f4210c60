"""The reproduction's figures read at print size: one figure legend below the layouts, γ* in the H∞ title."""

from __future__ import annotations

import numpy as np
import pytest

from casadi_codesign import Problem, load_payload
from casadi_codesign.paper import figures
from casadi_codesign.paper.cases import CHANNELS, PANELS


@pytest.fixture
def captured(monkeypatch):
    """The matplotlib figures the figure functions would save, kept open for inspection."""
    kept = []

    def keep(fig, path):
        kept.append(fig)
        return path

    monkeypatch.setattr(figures, "save_figure", keep)
    yield kept
    import matplotlib.pyplot as plt

    for fig in kept:
        plt.close(fig)


def test_layouts_figure_has_one_legend_below_the_panels_and_none_over_a_module(captured, tmp_path):
    lay = {}
    for name in PANELS:
        problem = Problem(*load_payload(name))
        ev = problem.evaluate(problem.evenly_spaced())
        lay[name] = {"opt": ev, "sub": ev, "sub_label": "evenly spaced"}
    figures.layouts_figure(lay, {"panel-a": (0.15, 0.15)}, tmp_path / "layouts.png")
    (fig,) = captured
    assert all(ax.get_legend() is None for ax in fig.axes), "a legend inside a panel covers module labels"
    assert len(fig.legends) == 1
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "added mass" in texts and len(texts) == len(set(texts))
    # Every module label is drawn on its panel.
    for ax in fig.axes:
        labels = [t.get_text() for t in ax.texts if t.get_text().startswith("module ")]
        assert len(labels) == 4 if "panel-a" in ax.get_title() else len(labels) == 3


def test_hinf_figure_title_names_gamma_star(captured, tmp_path):
    rng = np.random.default_rng(0)
    labels = ["H2 (LQR)", "H∞ 1.01 γ*"]
    recs = {
        lab: {
            "rmse": [dict(zip(CHANNELS, rng.uniform(0.01, 0.1, 6))) for _ in range(3)],
            "status": ["ok"] * 3,
            "saturation": [0.1, 0.2, 0.3],
        }
        for lab in labels
    }
    figures.hinf_figure(labels, recs, tmp_path / "hinf.png", title="γ* = 18.04")
    (fig,) = captured
    assert "γ* = 18.04" in fig._suptitle.get_text()
