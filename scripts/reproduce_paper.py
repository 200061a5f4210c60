#!/usr/bin/env python3
"""The paper's flight experiments in silico (Bosio et al., Sec. IV), plus the validation of the prediction.

Writes to ``--out`` (default ``./paper-results``): ``report.md`` (every table, with the
paper's Tables II/III beside the simulated ones), one CSV per table, PNG figures and
``results.json``.  Runs in a few minutes on two cores; ``--quick`` in one to two.

Choices (see ``report.md`` for the numbers):

* **Layouts.**  Optimal: ``formulations.solve(problem, "nelder-mead", starts, seed)``.
  Suboptimal (the paper's figure is not available, so these are rules, not fits):
  panel A the modules at the corners (evenly spaced from 45°), panel B the evenly
  spaced layout that is mirror-symmetric about the notch axis with one module at the
  notch (90°, 210°, 330°; the paper used "a symmetric layout"), panel C evenly spaced
  from 45° (``Problem.evenly_spaced()``).
* **Noise.**  White noise of the nominal intensity of the default force/torque
  disturbance model (:data:`casadi_codesign.simulation.NOMINAL_INTENSITY`, ``W = 0.004 I``):
  the optimal layouts then sit about 3σ from saturation.  Not fitted to the paper's RMSE.
* **Controller** at 200 Hz, zero-order hold, rotors clipped; RK4 at the same step.
* **Hover / wind** (Tables II/III): five runs (seeds 0–4) of ``--hover-duration``
  seconds (default 60; the paper's trials were about 15 s), RMSE averaged over runs.
  Wind: 1 m/s along +x with 0.3 m/s gusts (``Wind()`` defaults: drag model there).
* **Step, added mass**: noise-free runs, so the metrics are those of the response, not
  of one noise realisation.  Added mass: 10 % (A) / 7 % (B) of the total mass, two
  thirds of the way to the outline at 45°, 2 cm under the panel, attached at t = 2 s.
* **Circle** (panel C): 2 m diameter, 0.5 m/s, z = 2 m, nominal noise, five seeds.
* **H2 vs H∞** (panel B, optimal layout): γ* by γ-iteration, H∞ gains at 1.01, 1.1 and
  1.5 γ*; ten-minute nonlinear hovers at the nominal noise (``--hinf-duration``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from casadi_codesign import (  # noqa: E402
    Problem,
    formulations,  # noqa: E402
    load_payload,
)
from casadi_codesign.control.hinf import hinf_design_gain, hinf_norm  # noqa: E402
from casadi_codesign.files import atomic_write_bytes, write_json_atomic  # noqa: E402
from casadi_codesign.plots.layout import draw_layout, pyplot, save_figure  # noqa: E402
from casadi_codesign.plots.simulation import plot_runs  # noqa: E402
from casadi_codesign.simulation import (  # noqa: E402
    NOMINAL_INTENSITY,
    ClosedLoop,
    Wind,
    added_mass_metrics,
    scenario_options,
    step_metrics,
    tracking_metrics,
)
from casadi_codesign.simulation.monte_carlo import covariance_check, predicted_saturation  # noqa: E402

CHANNELS = ("x", "y", "z", "yaw", "pitch", "roll")  # the paper's row order
UNITS = {"x": "m", "y": "m", "z": "m", "yaw": "rad", "pitch": "rad", "roll": "rad"}
SUBOPTIMAL_DEG = {"panel-a": [45.0, 135.0, 225.0, 315.0], "panel-b": [90.0, 210.0, 330.0],
                  "panel-c": [45.0, 165.0, 285.0]}
ADDED_MASS_FRACTION = {"panel-a": 0.10, "panel-b": 0.07}
# The paper's Tables II and III (flight data, RMSE averaged over five trials): S-opt., Opt.
PAPER_HOVER = {
    "panel-a": {"x": (0.284, 0.1390), "y": (0.1440, 0.0775), "z": (0.0713, 0.0674), "yaw": (0.0547, 0.0537),
                "pitch": (0.0235, 0.0163), "roll": (0.0213, 0.0149)},
    "panel-b": {"x": (0.320, 0.0547), "y": (0.1240, 0.0909), "z": (0.0690, 0.0619), "yaw": (0.0687, 0.0608),
                "pitch": (0.0231, 0.0146), "roll": (0.0206, 0.0161)},
}
PAPER_WIND = {
    "panel-a": {"x": (0.6374, 0.216), "y": (0.1520, 0.1373), "z": (0.5203, 0.465), "yaw": (0.1168, 0.0890),
                "pitch": (0.0257, 0.0182), "roll": (0.0232, 0.0156)},
    "panel-b": {"x": (None, 0.1285), "y": (None, 0.1144), "z": (None, 0.0773), "yaw": (None, 0.1031),
                "pitch": (None, 0.0282), "roll": (None, 0.0407)},
}


# ---------------------------------------------------------------------- small helpers
def pct(sub, opt):
    """Relative improvement of the optimal over the suboptimal value, % (the paper's bold column)."""
    if sub is None or opt is None or not math.isfinite(sub) or sub == 0:
        return None
    return 100.0 * (sub - opt) / sub


def fmt(v, digits=4):
    if v is None:
        return "N/A"
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)):
        return str(v)
    if not math.isfinite(v):
        return str(v)
    return f"{v:.{digits}g}"


def md_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_csv(path: Path, header, rows) -> None:
    text = ",".join(header) + "\n" + "\n".join(",".join("" if c is None else str(c) for c in r) for r in rows) + "\n"
    atomic_write_bytes(path, text.encode())


class Report:
    def __init__(self, out: Path):
        self.out = out
        self.parts: list[str] = []
        self.data: dict = {}

    def section(self, title, text=""):
        self.parts.append(f"\n## {title}\n\n{text}".rstrip() + "\n")

    def table(self, name, header, rows, caption=""):
        write_csv(self.out / f"{name}.csv", header, rows)
        self.parts.append((f"{caption}\n\n" if caption else "") + md_table(header, rows) + f"\n\n(`{name}.csv`)\n")

    def figure(self, name, caption):
        self.parts.append(f"![{caption}]({name})\n\n*{caption}*\n")

    def write(self, header):
        atomic_write_bytes(self.out / "report.md", (header + "\n".join(self.parts)).encode())
        write_json_atomic(self.out / "results.json", self.data)


def log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ---------------------------------------------------------------------- experiments
def designs(args, report):
    out = {}
    rows = []
    for name in ("panel-a", "panel-b", "panel-c"):
        payload, n = load_payload(name)
        problem = Problem(payload, n)
        t0 = time.perf_counter()
        design = formulations.solve(problem, "nelder-mead", starts=args.starts, seed=args.seed,
                                    max_evaluations=args.max_evaluations)
        wall = time.perf_counter() - t0
        opt = design.evaluation
        sub = problem.evaluate(np.radians(SUBOPTIMAL_DEG[name]), backend="qp")
        out[name] = {"problem": problem, "opt": opt, "sub": sub}
        for label, ev in (("Opt.", opt), ("S-opt.", sub)):
            rms = np.sqrt(np.diag(NOMINAL_INTENSITY * ev.S2))
            rows.append([name, label, " ".join(f"{d:.1f}" for d in np.degrees(ev.theta)), round(ev.margin_closed_form, 5),
                         round(ev.margin_qp, 5), round(ev.margin_closed_form / math.sqrt(NOMINAL_INTENSITY), 3),
                         round(ev.h2_cost, 2), round(problem.spacing_violation(ev.theta), 6),
                         round(float(rms[0]), 4), round(float(rms[1]), 4), round(float(rms[2]), 4),
                         round(float(rms[8]), 4), round(float(rms[7]), 4), round(float(rms[6]), 4)])
        report.data.setdefault("designs", {})[name] = {
            "optimal_theta_deg": np.degrees(opt.theta).tolist(), "suboptimal_theta_deg": SUBOPTIMAL_DEG[name],
            "optimal_margin": opt.margin_closed_form, "suboptimal_margin": sub.margin_closed_form,
            "nelder_mead_evaluations": design.evaluations, "nelder_mead_seconds": wall, "starts": args.starts,
        }
        log(f"{name}: optimal {np.degrees(opt.theta).round(2)} deg, margin {opt.margin_closed_form:.4f} "
            f"({design.evaluations} evaluations, {wall:.1f} s); suboptimal margin {sub.margin_closed_form:.4f}")
    report.section("Layouts", f"Optimal layouts from multi-start Nelder–Mead ({args.starts} starts, seed "
                   f"{args.seed}); suboptimal layouts by the rules in the script's docstring. Margin in standard "
                   "deviations at unit intensity (closed form and the 8N QPs) and at the nominal intensity "
                   f"W = {NOMINAL_INTENSITY} I; predicted RMS from the Lyapunov equation at the nominal intensity.")
    report.table("designs", ["payload", "layout", "theta [deg]", "margin (unit)", "margin QP", "margin (nominal W)",
                             "J*", "spacing violation [m]", "pred. x [m]", "pred. y [m]", "pred. z [m]",
                             "pred. yaw [rad]", "pred. pitch [rad]", "pred. roll [rad]"], rows)
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 9))
    for j, name in enumerate(("panel-a", "panel-b", "panel-c")):
        for i, key in enumerate(("opt", "sub")):
            ev = out[name][key]
            draw_layout(axes[i, j], ev, f"{name} {'optimal' if key == 'opt' else 'suboptimal'}: margin "
                                         f"{ev.margin_closed_form:.4f}")
    save_figure(fig, report.out / "layouts.png")
    report.figure("layouts.png", "Optimal (top) and suboptimal (bottom) layouts; hover thrust per rotor in N.")
    return out


def hover_tables(args, report, d):
    res = {}
    examples = {}
    for scenario in ("hover", "wind"):
        for name in ("panel-a", "panel-b"):
            for key in ("sub", "opt"):
                ev = d[name][key]
                loop = ClosedLoop(ev)
                runs = []
                for seed in range(args.runs):
                    opts = scenario_options(scenario, ev, duration=args.hover_duration, seed=seed)
                    runs.append(loop.run(opts))
                res[(scenario, name, key)] = runs
                examples[(scenario, name, key)] = runs[0]
            log(f"{scenario} {name}: done")
    sat_rows = []
    for scenario, paper, table_name, title in (("hover", PAPER_HOVER, "table2_hover", "Hover without wind (Table II)"),
                                               ("wind", PAPER_WIND, "table3_wind", "Hover in a 1 m/s wind (Table III)")):
        rows = []
        for ch in CHANNELS:
            row = [f"{ch} [{UNITS[ch]}]"]
            for name in ("panel-a", "panel-b"):
                vals = []
                for key in ("sub", "opt"):
                    runs = res[(scenario, name, key)]
                    ok = [r for r in runs if r.status == "ok"]
                    vals.append(float(np.mean([r.rmse()[ch] for r in ok])) if len(ok) == len(runs) else None)
                p_sub, p_opt = paper[name][ch]
                row += [vals[0], vals[1], pct(*vals), p_sub, p_opt, pct(p_sub, p_opt)]
            rows.append(row)
        diverged = {f"{name} {key}": sum(r.status != "ok" for r in res[(scenario, name, key)])
                    for name in ("panel-a", "panel-b") for key in ("sub", "opt")}
        report.section(title, f"Simulated RMSE averaged over {args.runs} runs of {args.hover_duration:g} s "
                       f"(seeds 0–{args.runs - 1}) next to the paper's flight data. N/A: at least one run "
                       f"diverged (diverged runs per configuration: {diverged}).")
        header = ["", "A S-opt.", "A Opt.", "A %", "A paper S-opt.", "A paper Opt.", "A paper %",
                  "B S-opt.", "B Opt.", "B %", "B paper S-opt.", "B paper Opt.", "B paper %"]
        report.table(table_name, header, rows)
        report.data[table_name] = {"header": header, "rows": rows, "diverged_runs": diverged}
        for name in ("panel-a", "panel-b"):
            for key in ("sub", "opt"):
                ev = d[name][key]
                runs = res[(scenario, name, key)]
                pred = predicted_saturation(ev.ubar, ev.K, NOMINAL_INTENSITY * ev.S2, ev.problem.u_min,
                                            ev.problem.u_max, seed=0)
                obs = [r.saturation_fraction for r in runs]
                steps = [r.time.size for r in runs]
                pooled = float(np.dot(obs, steps) / max(sum(steps), 1))
                sat_rows.append([scenario, name, key, round(pooled, 5), round(pred.lower_bound, 5),
                                 round(pred.monte_carlo, 5), round(pred.union_bound, 5),
                                 round(min(r.min_mahalanobis for r in runs), 3),
                                 round(ev.margin_closed_form / math.sqrt(NOMINAL_INTENSITY), 3),
                                 sum(r.status != "ok" for r in runs)])
    report.section("Saturation: observed vs predicted",
                   "Fraction of controller steps in which at least one rotor command left [u_l, u_h], pooled over "
                   "the runs above, against the Gaussian prediction u ~ N(ū, Σ_u) at the nominal intensity: "
                   "the largest facet probability (a lower bound, Φ(−margin)), a Monte Carlo estimate "
                   "(200 000 samples) and the union bound. The prediction ignores wind. Minimum Mahalanobis "
                   "distance over time in standard deviations at the nominal intensity; at hover it equals the "
                   "nominal margin.")
    report.table("saturation", ["scenario", "payload", "layout", "observed", "pred. lower", "pred. MC",
                                "pred. union", "min Mahalanobis (runs)", "nominal margin", "diverged runs"], sat_rows)
    for (scenario, name) in (("hover", "panel-a"), ("hover", "panel-b"), ("wind", "panel-a"), ("wind", "panel-b")):
        fn = f"{scenario}_{name}.png"
        plot_runs({"S-opt.": examples[(scenario, name, "sub")], "Opt.": examples[(scenario, name, "opt")]},
                  report.out / fn, f"{name} {scenario}, seed 0")
        report.figure(fn, f"{name}, {scenario}: one run (seed 0), suboptimal (solid) vs optimal (dashed).")
    return res


def step_experiment(args, report, d):
    rows, runs = [], {}
    for key, label in (("sub", "S-opt."), ("opt", "Opt.")):
        ev = d["panel-a"][key]
        r = ClosedLoop(ev).run(scenario_options("step", ev, duration=args.step_duration, noise_intensity=0.0))
        runs[label] = r
        m = step_metrics(r)
        peak_z = float(np.max(np.abs(r.error[:, 2])))
        rows.append([label, m["overshoot_percent"], m["settling_time"], m["rise_time"], peak_z,
                     float(np.degrees(np.max(np.abs(r.state[:, 7])))), r.saturation_fraction, r.min_mahalanobis,
                     r.status])
    report.section("Reference step (panel A)", "1 m step of the x reference at t = 1 s, noise-free. Settling: last "
                   "entry into the ±5 % band; rise: 10–90 %.")
    report.table("step", ["layout", "overshoot [%]", "settling time [s]", "rise time [s]", "peak |z error| [m]",
                          "peak |pitch| [deg]", "saturation fraction", "min Mahalanobis", "status"], rows)
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for label, r in runs.items():
        axes[0].plot(r.time, r.state[:, 0], label=f"x {label}")
        axes[0].plot(r.time, r.state[:, 2], "--", label=f"z {label}")
        axes[1].plot(r.state[:, 0], r.state[:, 2], label=label)
    axes[0].plot(runs["Opt."].time, runs["Opt."].reference[:, 0], "k:", label="x reference")
    axes[0].set_xlabel("time [s]")
    axes[0].set_ylabel("position [m]")
    axes[1].set_xlabel("x [m]")
    axes[1].set_ylabel("z [m]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    save_figure(fig, report.out / "step_panel-a.png")
    report.figure("step_panel-a.png", "Panel A, 1 m step in x: x(t), z(t) and the x–z path (paper Fig. 7).")
    report.data["step"] = rows


def added_mass_experiment(args, report, d):
    rows = []
    for name in ("panel-a", "panel-b"):
        runs = {}
        for key, label in (("sub", "S-opt."), ("opt", "Opt.")):
            ev = d[name][key]
            opts = scenario_options("added-mass", ev, duration=args.mass_duration, noise_intensity=0.0,
                                    added_mass_fraction=ADDED_MASS_FRACTION[name])
            r = ClosedLoop(ev).run(opts)
            runs[label] = r
            m = added_mass_metrics(r) if r.status == "ok" else {}
            rows.append([name, label, round(opts.added_mass.mass, 4), " ".join(f"{c:.3f}" for c in opts.added_mass.position),
                         r.status, m.get("peak_position_deviation"), m.get("peak_attitude_deviation_deg"),
                         m.get("recovery_time"), m.get("module_thrust_spread_before"),
                         m.get("module_thrust_spread_after"), m.get("peak_module_thrust"),
                         " ".join(f"{v:.2f}" for v in m.get("module_thrust_after", [])),
                         r.saturation_fraction, m.get("min_mahalanobis_after", r.min_mahalanobis)])
        fn = f"added_mass_{name}.png"
        plot_runs(runs, report.out / fn, f"{name}: {ADDED_MASS_FRACTION[name]:.0%} of the total mass added at t = 2 s")
        report.figure(fn, f"{name}, added mass: suboptimal (solid) vs optimal (dashed); bottom: least Mahalanobis "
                          "distance to saturation over time (paper Fig. 9).")
        log(f"added mass {name}: done")
    report.section("Added mass (disturbance rejection)",
                   "A point mass is attached at t = 2 s (noise-free run); the controller keeps its design gain and "
                   "feedforward. Peak deviation of the position and attitude after attachment, recovery (within 10 % "
                   "of the peak deviation from the new steady state), spread of the per-module thrusts (max − min, N) "
                   "before and after, and the least Mahalanobis distance after attachment (nominal-intensity σ).")
    report.table("added_mass", ["payload", "layout", "mass [kg]", "position [m]", "status", "peak deviation [m]",
                                "peak attitude [deg]", "recovery [s]", "thrust spread before [N]",
                                "thrust spread after [N]", "peak module thrust [N]", "module thrusts after [N]",
                                "saturation fraction", "min Mahalanobis after"], rows)
    report.data["added_mass"] = rows


def circle_experiment(args, report, d):
    rows, examples = [], {}
    for key, label in (("sub", "S-opt."), ("opt", "Opt.")):
        ev = d["panel-c"][key]
        loop = ClosedLoop(ev)
        ms, stat = [], []
        for seed in range(args.runs):
            r = loop.run(scenario_options("circle", ev, seed=seed, duration=args.circle_duration))
            stat.append(r.status)
            if seed == 0:
                examples[label] = r
            if r.status == "ok":
                ms.append(tracking_metrics(r))
        mean = {k: float(np.mean([m[k] for m in ms])) for k in ms[0]} if ms else {}
        rows.append([label, mean.get("rms_error_after_ramp"), mean.get("rms_horizontal_error_after_ramp"),
                     mean.get("max_error"), mean.get("mean_radius_after_ramp"),
                     sum(s != "ok" for s in stat)])
    report.section("Circle tracking (panel C)", f"2 m diameter circle at 0.5 m/s and z = 2 m (position and velocity "
                   f"reference, no acceleration feedforward), nominal noise, mean over {args.runs} seeds.")
    report.table("circle", ["layout", "RMS error after ramp [m]", "RMS horizontal error [m]", "max error [m]",
                            "mean radius [m]", "diverged runs"], rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 6))
    ref = examples["Opt."].reference
    ax.plot(ref[:, 0], ref[:, 1], "k:", label="reference")
    for label, r in examples.items():
        ax.plot(r.state[:, 0], r.state[:, 1], label=label)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    save_figure(fig, report.out / "circle_panel-c.png")
    report.figure("circle_panel-c.png", "Panel C, circle: horizontal paths (seed 0) (paper Fig. 8).")
    report.data["circle"] = rows


def hinf_experiment(args, report, d):
    ev = d["panel-b"]["opt"]
    prob = ev.problem
    C, D = prob.weights.C(prob.n_inputs), prob.weights.D(prob.n_inputs)
    rows = []
    best = None
    controllers = [("H2 (LQR)", None, None)]
    for factor in (1.01, 1.1, 1.5):
        best, used = hinf_design_gain(ev, factor)
        controllers.append((f"H∞ γ = {factor:g} γ*", used, factor))
    for label, sol, _factor in controllers:
        K = ev.K if sol is None else sol.K
        loop = ClosedLoop(ev, None if sol is None else K, "h2" if sol is None else "hinf")
        r = loop.run(scenario_options("hover", ev, duration=args.hinf_duration, seed=0))
        pred = np.sqrt(np.diag(loop.predicted_covariance(NOMINAL_INTENSITY)))
        rm = r.rmse()
        norm = hinf_norm(ev.A - ev.B @ K, ev.Bd, C - D @ K)
        h2 = float(np.trace((C - D @ K) @ loop.S2_unit @ (C - D @ K).T))
        rows.append([label, r.status] + [rm[c] for c in CHANNELS]
                    + [float(pred[i]) for i in (0, 1, 2, 8, 7, 6)]
                    + [r.saturation_fraction, float(np.linalg.norm(K, 2)), norm, h2])
    report.section("H2 vs H∞ (panel B, optimal layout)",
                   f"Least γ by γ-iteration: γ* = {best.gamma:.6g} (bracket ({best.gamma_infeasible:.6g}, "
                   f"{best.gamma:.6g}], {best.iterations} Riccati solves, residual {best.residual():.1e}). "
                   f"Nonlinear hover of {args.hinf_duration:g} s at the nominal noise (seed 0). Predicted RMS: "
                   "Lyapunov equation of each closed loop (no saturation). ‖T_zd‖∞ by Hamiltonian bisection, "
                   "H2 cost tr(C_z S2 C_zᵀ) at unit intensity.")
    header = (["controller", "status"] + [f"RMSE {c}" for c in CHANNELS] + [f"pred. {c}" for c in CHANNELS]
              + ["saturation fraction", "‖K‖₂", "‖T_zd‖∞", "H2 cost"])
    report.table("hinf", header, rows)
    report.data["hinf"] = {"gamma_star": best.gamma, "gamma_infeasible": best.gamma_infeasible,
                           "iterations": best.iterations, "rows": rows}
    h2 = rows[0]
    for row in rows[1:]:
        log(f"{row[0]}: RMSE ratio H2/H∞ " + ", ".join(
            f"{c} {h2[2 + i] / row[2 + i]:.2f}" if row[2 + i] else f"{c} -" for i, c in enumerate(CHANNELS)))


def validation(args, report, d):
    rows = []
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 5))
    for name in ("panel-a", "panel-b"):
        ev = d[name]["opt"]
        for sim, W, kw in (("linear", 1.0, dict(runs=args.cov_runs_linear, duration=200.0)),
                           ("nonlinear", 1e-4, dict(runs=args.cov_runs_nonlinear, duration=args.cov_duration,
                                                    step=0.01))):
            t0 = time.perf_counter()
            c = covariance_check(ev, sim, intensity=W, burn_in=min(10.0, kw["duration"] / 2), seed=11, **kw)
            wall = time.perf_counter() - t0
            rows.append([name, sim, W, c.runs, c.duration, c.samples, c.relative_frobenius, c.max_relative_diagonal,
                         float(np.max(c.diagonal_standard_error)), c.saturation_fraction, round(wall, 2)])
            ax.loglog(np.diag(c.predicted) / W, np.diag(c.empirical) / W, "o" if sim == "linear" else "x",
                      label=f"{name} {sim}")
            report.data.setdefault("covariance", {})[f"{name} {sim}"] = c.to_dict()
        log(f"covariance checks {name}: done")
    lim = ax.get_xlim()
    ax.plot(lim, lim, "k:", lw=1)
    ax.set_xlabel("predicted variance / W (Lyapunov S2)")
    ax.set_ylabel("empirical variance / W")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    save_figure(fig, report.out / "covariance.png")
    report.section("Validation of the predicted covariance",
                   "Independent hover runs started at hover; a 10 s burn-in is discarded, so S2 is not used to "
                   "generate the data. Linear: exact discretisation (Van Loan) of the closed loop at unit "
                   "intensity, 0.05 s samples. Nonlinear: CasADi RK4 plant, zero-order-hold control at 100 Hz, "
                   "rotor clipping, W = 1e-4 I so that saturation and nonlinearity are negligible. Standard error "
                   "of each diagonal ratio from the spread across runs.")
    report.table("validation", ["payload", "simulator", "W", "runs", "s per run", "samples", "rel. Frobenius error",
                                "max rel. diagonal error", "max diagonal std. error", "saturation fraction",
                                "wall [s]"], rows)
    report.figure("covariance.png", "Diagonal of the empirical vs predicted stationary covariance (12 states).")
    rows = []
    for name in ("panel-a", "panel-b"):
        for key, label in (("sub", "S-opt."), ("opt", "Opt.")):
            ev = d[name][key]
            c = covariance_check(ev, "nonlinear", intensity=NOMINAL_INTENSITY, runs=args.sat_runs,
                                 duration=args.sat_duration, burn_in=min(10.0, args.sat_duration / 2), step=0.005,
                                 seed=12)
            pred = predicted_saturation(ev.ubar, ev.K, NOMINAL_INTENSITY * ev.S2, ev.problem.u_min,
                                        ev.problem.u_max, seed=0)
            rows.append([name, label, round(ev.margin_closed_form / math.sqrt(NOMINAL_INTENSITY), 3),
                         c.saturation_fraction, c.saturation_standard_error, pred.lower_bound, pred.monte_carlo,
                         pred.union_bound, c.relative_frobenius, c.max_relative_diagonal])
            report.data.setdefault("saturation_long", {})[f"{name} {key}"] = {
                "check": {k: v for k, v in c.to_dict().items() if "covariance" not in k},
                "prediction": pred.to_dict()}
        log(f"saturation check {name}: done")
    report.section("Saturation in long nominal hovers",
                   f"{args.sat_runs} independent nonlinear hovers of {args.sat_duration:g} s at the nominal "
                   f"intensity (200 Hz, 10 s burn-in): observed fraction of steps with any rotor command outside "
                   "its limits (standard error from the spread across runs) against the Gaussian prediction, and "
                   "how far the empirical covariance is from S2 at this noise level.")
    report.table("saturation_long", ["payload", "layout", "nominal margin", "observed", "std. error",
                                     "pred. lower", "pred. MC", "pred. union", "cov. rel. Frobenius",
                                     "cov. max rel. diagonal"], rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="paper-results", help="output folder (default ./paper-results)")
    p.add_argument("--quick", action="store_true", help="two Nelder-Mead starts and shorter runs (one to two minutes)")
    p.add_argument("--smoke", action="store_true",
                   help="tiny budgets and seconds-long runs: checks that everything runs (numbers meaningless)")
    p.add_argument("--starts", type=int, default=None, help="Nelder-Mead starts per payload (default 6, quick 2; fewer may stop at a local optimum)")
    p.add_argument("--seed", type=int, default=0, help="Nelder-Mead seed (default 0)")
    p.add_argument("--max-evaluations", type=int, default=None,
                   help="Nelder-Mead evaluation budget per start (default: the formulation's, 400 N)")
    p.add_argument("--runs", type=int, default=None, help="runs per hover/circle configuration (default 5, quick 2)")
    p.add_argument("--hover-duration", type=float, default=None, help="s per hover run (default 60, quick 15)")
    p.add_argument("--hinf-duration", type=float, default=None, help="s per H2/H∞ run (default 600, quick 60)")
    args = p.parse_args(argv)
    q = args.quick or args.smoke
    args.starts = args.starts or (1 if args.smoke else 2 if q else 6)
    args.runs = args.runs or (2 if q else 5)
    args.hover_duration = args.hover_duration or (15.0 if q else 60.0)
    args.hinf_duration = args.hinf_duration or (60.0 if q else 600.0)
    args.step_duration = 10.0
    args.mass_duration = 12.0
    if args.max_evaluations is not None and args.max_evaluations < 1:
        p.error("--max-evaluations must be a positive integer")
    args.cov_runs_linear = 50 if q else 200
    args.cov_runs_nonlinear = 10 if q else 40
    args.cov_duration = 40.0 if q else 100.0
    args.sat_runs = 4 if q else 20
    args.sat_duration = 30.0 if q else 100.0
    args.circle_duration = None
    if args.smoke:
        args.max_evaluations = args.max_evaluations or 30
        args.runs, args.hover_duration, args.hinf_duration = 1, 3.0, 3.0
        args.step_duration, args.mass_duration, args.circle_duration = 4.0, 4.0, 4.0
        args.cov_runs_linear, args.cov_runs_nonlinear, args.cov_duration = 10, 2, 12.0
        args.sat_runs, args.sat_duration = 2, 12.0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = Report(out)
    t0 = time.perf_counter()
    timings = {}
    for label, fn in (("designs", designs),):
        t = time.perf_counter()
        d = fn(args, report)
        timings[label] = time.perf_counter() - t
    for label, fn in (("hover and wind", hover_tables), ("step", step_experiment),
                      ("added mass", added_mass_experiment), ("circle", circle_experiment),
                      ("H2 vs H-infinity", hinf_experiment), ("covariance validation", validation)):
        t = time.perf_counter()
        fn(args, report, d)
        timings[label] = time.perf_counter() - t
        log(f"{label}: {timings[label]:.1f} s")
    total = time.perf_counter() - t0
    report.data["timings_seconds"] = timings
    report.data["settings"] = {k: v for k, v in vars(args).items()}
    header = (f"# The paper's experiments in silico\n\nGenerated by `scripts/reproduce_paper.py"
              f"{' --smoke' if args.smoke else ' --quick' if args.quick else ''}` in {total:.0f} s "
              f"({', '.join(f'{k} {v:.0f} s' for k, v in timings.items())}). Nominal noise W = "
              f"{NOMINAL_INTENSITY} I (force/torque disturbance model), controller 200 Hz. Wind: {Wind()}.\n")
    report.write(header)
    log(f"wrote {out / 'report.md'} ({total:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
