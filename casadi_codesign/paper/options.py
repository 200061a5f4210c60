"""The run's settings: command-line options, the budgets of the default, ``--quick`` and ``--smoke`` runs."""

from __future__ import annotations

import argparse
import math

__all__ = ["DESCRIPTION", "first_line", "parse"]

DESCRIPTION = "The paper's flight experiments in silico (Bosio et al., Sec. IV), claim by claim."


def _parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", default="paper-results", help="output folder (default ./paper-results)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="two Nelder-Mead starts, 4 seeds of 30 s (about two minutes); numbers not for comparison",
    )
    p.add_argument(
        "--smoke",
        action="store_true",
        help="tiny budgets and seconds-long runs: checks that everything runs (numbers meaningless)",
    )
    p.add_argument(
        "--starts", type=int, default=None, help="Nelder-Mead starts per payload and reading (default 6, quick 2)"
    )
    p.add_argument("--seed", type=int, default=0, help="Nelder-Mead seed (default 0)")
    p.add_argument(
        "--max-evaluations",
        type=int,
        default=None,
        help="Nelder-Mead evaluation budget per start (default: the formulation's, 400 N)",
    )
    p.add_argument(
        "--runs", type=int, default=None, help="seeds per hover/wind/circle configuration (default 24, quick 4)"
    )
    p.add_argument("--hover-duration", type=float, default=None, help="s per hover/wind run (default 120, quick 30)")
    p.add_argument("--hinf-runs", type=int, default=None, help="seeds per H2/H∞ controller (default 4, quick 2)")
    p.add_argument("--hinf-duration", type=float, default=None, help="s per H2/H∞ run (default 600, quick 60)")
    return p


def _budgets(args) -> None:
    """The defaults of the options not given, and the fixed durations and counts, for the run's setting."""
    q = args.quick or args.smoke
    args.starts = args.starts or (1 if args.smoke else 2 if q else 6)
    args.runs = args.runs or (2 if args.smoke else 4 if q else 24)
    args.hover_duration = args.hover_duration or (3.0 if args.smoke else 30.0 if q else 120.0)
    args.hinf_runs = args.hinf_runs or (2 if q else 4)
    args.hinf_duration = args.hinf_duration or (3.0 if args.smoke else 60.0 if q else 600.0)
    args.step_duration, args.mass_duration, args.mass_runs = 10.0, 15.0, (2 if args.smoke else 4 if q else 10)
    args.circle_duration = None
    args.cov_runs_linear = 50 if q else 200
    args.cov_runs_nonlinear = 10 if q else 40
    args.cov_duration = 40.0 if q else 100.0
    args.sat_runs = 4 if q else 20
    args.lag_runs = 2 if args.smoke else 4 if q else 8
    args.identify_samples = 100 if args.smoke else 1000 if q else 3000
    args.sat_duration = 30.0 if q else 100.0
    if args.smoke:
        args.max_evaluations = args.max_evaluations or 30
        args.step_duration, args.mass_duration, args.circle_duration = 4.0, 4.0, 4.0
        args.cov_runs_linear, args.cov_runs_nonlinear, args.cov_duration = 10, 2, 12.0
        args.sat_runs, args.sat_duration = 2, 12.0


def parse(argv=None, description: str = DESCRIPTION) -> argparse.Namespace:
    """The options of ``argv`` with every budget filled in (argparse errors exit with status 2)."""
    p = _parser(description)
    args = p.parse_args(argv)
    for name in ("starts", "runs", "hinf_runs", "max_evaluations"):
        v = getattr(args, name)
        if v is not None and v < 1:
            p.error(f"--{name.replace('_', '-')} must be a positive integer")
    for name in ("hover_duration", "hinf_duration"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            p.error(f"--{name.replace('_', '-')} must be a positive number of seconds")
    _budgets(args)
    return args


def first_line(args) -> str:
    """The report's first line: a warning for ``--quick`` and ``--smoke`` runs, empty otherwise."""
    if args.smoke:
        return (
            "**SMOKE RUN: these numbers are not for comparison** (seconds-long runs; checks that everything runs).\n\n"
        )
    if args.quick:
        return (
            "**QUICK RUN: these numbers are not for comparison** (too few seeds and too short runs for their "
            "standard errors to be small).\n\n"
        )
    return ""
