"""Uncertain-payload options shared by ``evaluate``, ``optimize``, ``size`` and ``robust-check``."""

from __future__ import annotations

from dataclasses import replace

from ..errors import ParameterError

__all__ = ["add_uncertainty_options", "uncertainty_from_args", "robust_evaluate", "apply_com_offset", "check_count"]


def add_uncertainty_options(p, with_gain: bool = True) -> None:
    """The ``--mass-range``, ``--com-radius``/``--com-box``, ``--inertia-scale``, ``--gain`` options."""
    g = p.add_argument_group(
        "uncertain payload",
        "a region of payloads around the nominal one (also read from the payload TOML's [uncertainty] table; "
        "flags override it)",
    )
    g.add_argument(
        "--mass-range", metavar="LO,HI", help="payload mass range in kg, containing the nominal mass, e.g. 0.816,1.224"
    )
    com = g.add_mutually_exclusive_group()
    com.add_argument(
        "--com-radius",
        metavar="R",
        type=float,
        help="centre-of-mass offset disk radius about the nominal centre of mass, m",
    )
    com.add_argument(
        "--com-box",
        metavar="XLO,XHI,YLO,YHI",
        help="centre-of-mass offset box about the nominal centre of mass, m (must contain 0); "
        "write --com-box=-0.05,0.05,-0.02,0.02 (with =) since XLO is negative",
    )
    g.add_argument(
        "--inertia-scale",
        metavar="LO,HI",
        help="range of the factor on the payload inertia about its centre of mass (contains 1)",
    )
    if with_gain:
        g.add_argument(
            "--gain",
            choices=("fixed", "rescheduled"),
            default="fixed",
            help="fixed: the nominal LQR gain flies every payload (default); "
            "rescheduled: gain and hover thrust recomputed per payload",
        )
        g.add_argument(
            "--scenario-samples",
            type=int,
            default=0,
            metavar="K",
            help="random scenarios added to the region's corners before the worst-case search (default 0)",
        )
        g.add_argument(
            "--no-refine",
            action="store_true",
            help="worst case over the corners (and samples) only, without the local search in the region",
        )


def uncertainty_from_args(args, problem):
    """An :class:`Uncertainty` from the payload file's table and the flags, or ``None`` when neither gives one."""
    from ..payload.uncertainty import UNCERTAINTY_KEYS, Uncertainty, load_uncertainty_table, parse_number_list

    # With --design the payload comes from the design file (args.payload is None): its
    # uncertainty, if any, is given by the flags.
    table = dict(load_uncertainty_table(args.payload) or {}) if args.payload else {}
    source = f"[uncertainty] of {args.payload!r}"
    unknown = set(table) - set(UNCERTAINTY_KEYS)
    if unknown:
        from ..errors import PayloadFileError

        raise PayloadFileError(f"{source}: unknown key(s) {sorted(unknown)}; valid keys are {list(UNCERTAINTY_KEYS)}")
    if getattr(args, "mass_range", None) is not None:
        table["mass"] = parse_number_list(args.mass_range, 2, "--mass-range", "0.8,1.2")
    if getattr(args, "com_radius", None) is not None:
        table.pop("com_box", None)
        table["com_radius"] = args.com_radius
    if getattr(args, "com_box", None) is not None:
        x0, x1, y0, y1 = parse_number_list(args.com_box, 4, "--com-box", "-0.05,0.05,-0.02,0.02")
        table.pop("com_radius", None)
        table["com_box"] = [[x0, x1], [y0, y1]]
    if getattr(args, "inertia_scale", None) is not None:
        table["inertia_scale"] = parse_number_list(args.inertia_scale, 2, "--inertia-scale", "0.9,1.1")
    if not table:
        return None
    unc = Uncertainty.from_table(table, source)
    return unc.check_nominal(problem.payload)


def check_count(name: str, value: int) -> int:
    if value < 0:
        raise ParameterError(f"{name} must be a non-negative integer, got {value}")
    return value


def robust_evaluate(args, problem, theta, unc):
    """Worst case of ``theta`` under the uncertainty ``unc`` (``None`` without one)."""
    from ..cost.robust import ScenarioEvaluator

    if unc is None:
        return None
    evaluator = ScenarioEvaluator(problem, unc, args.gain)
    return evaluator.worst_case(
        theta,
        refine=not args.no_refine,
        samples=check_count("--scenario-samples", args.scenario_samples),
        seed=getattr(args, "seed", 0) or 0,
        dense_check=check_count("--dense-check", getattr(args, "dense_check", 0)),
    )


def apply_com_offset(args, problem):
    """``problem`` with the payload's centre of mass moved by ``--com-offset DX,DY`` (m)."""
    from ..payload.uncertainty import Scenario, parse_number_list, perturbed_payload

    if getattr(args, "com_offset", None) is None:
        return problem
    dx, dy = parse_number_list(args.com_offset, 2, "--com-offset", "0.03,-0.01")
    sc = Scenario(problem.payload.mass, (dx, dy))
    return replace(problem, payload=perturbed_payload(problem.payload, sc))
