"""The layout plot: legible thrust labels with units, a spin legend, module labels clear of the arms."""

from __future__ import annotations

import numpy as np

from casadi_codesign.plots.layout import draw_layout, plot_layout, pyplot


def test_layout_labels_legend_and_title(panel_problems, tmp_path):
    problem = panel_problems["panel-b"]
    ev = problem.evaluate(np.radians([90, 195, 345]))
    plt = pyplot()
    fig, ax = plt.subplots()
    handles = draw_layout(ax, ev)
    texts = [t for t in ax.texts]
    thrust = [t for t in texts if t.get_text().endswith(" N")]
    assert len(thrust) == problem.n_inputs and all(t.get_fontsize() >= 8 for t in thrust)
    # each label is the hover thrust of the rotor it sits on, to 2 decimals
    rotors = ev.rotor_positions[:2].T
    for t in thrust:
        k = int(np.argmin(np.linalg.norm(rotors - np.asarray(t.xy), axis=1)))
        assert t.get_text() == f"{ev.ubar[k]:.2f} N"
    labels = [h.get_label() for h in handles]
    assert any("clockwise" in s and "spin +1" in s for s in labels) and any("spin -1" in s for s in labels)
    assert f"margin {ev.margin_closed_form:.4f} σ" in ax.get_title()
    # module labels sit outside every rotor disk of their module (clear of the arms)
    centres = ev.module_centres[:2].T
    modules = [t for t in texts if t.get_text().startswith("module ")]
    assert len(modules) == problem.n_modules
    for t in modules:
        i = int(t.get_text().split()[1].split("\n")[0]) - 1
        assert np.linalg.norm(np.asarray(t.xy) - centres[i]) > problem.module.footprint_radius
    plt.close(fig)
    assert plot_layout(ev, tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"


def test_keepout_violations_are_drawn_red_with_their_values(panel_problems):
    from dataclasses import replace

    from casadi_codesign import Problem

    base = panel_problems["panel-a"]
    problem = Problem(base.payload, 4, module=replace(base.module, rod_length=0.15))  # rotors over the payload
    ev = problem.evaluate(np.radians([0, 90, 180, 270]))
    violations = ev.clearance.violations
    assert violations and not ev.clearance.buildable
    plt = pyplot()
    fig, ax = plt.subplots()
    handles = draw_layout(ax, ev)
    red = sorted(t.get_text() for t in ax.texts if t.get_color() == "red")
    # one red value per violated rotor or hub (its deepest), one per pair of modules too close
    parts = {}
    for v in violations:
        key = (v.module, v.part) if v.kind == "payload" else (v.module, v.other)
        parts[key] = min(parts.get(key, 0.0), v.clearance)
    expected = sorted(("hub " if key[1] == "hub" else "") + f"{1000 * c:.0f} mm" for key, c in parts.items())
    assert red == expected
    assert "NOT BUILDABLE" in ax.get_title() and ax.title.get_color() == "red"
    assert any("keep-out" in h.get_label() for h in handles)
    plt.close(fig)


def test_every_rotor_is_numbered_on_the_layout_plot_beside_its_disk(tmp_path):
    """ "module 3 rotor 2" of the text is found on the plot: each rotor's number 1-4 is a text by its disk."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from casadi_codesign import Problem, load_payload
    from casadi_codesign.plots.layout import draw_layout

    payload, _ = load_payload("panel-c")
    problem = Problem(payload, 3)
    ev = problem.evaluate([0.4, 2.5, 4.4])
    fig, ax = plt.subplots()
    draw_layout(ax, ev)
    texts = [t for t in ax.texts if t.get_gid() and t.get_gid().startswith("rotor-label-")]
    rotors = ev.rotor_positions[:2].T
    radius = problem.module.propeller_diameter / 2
    assert len(texts) == problem.n_inputs
    for k in range(len(rotors)):
        (label,) = [t for t in texts if t.get_gid() == f"rotor-label-{k}"]
        assert label.get_text() == str(k % 4 + 1)
        # inside its own disk, and nearer to it than to any other rotor
        xy = np.asarray(label.xy)
        dist = np.linalg.norm(rotors - xy, axis=1)
        assert dist[k] <= radius and int(np.argmin(dist)) == k
    module_labels = [t.get_text().split("\n")[0] for t in ax.texts if t.get_text().startswith("module ")]
    assert module_labels == [f"module {i + 1}" for i in range(problem.n_modules)]
    plt.close(fig)
