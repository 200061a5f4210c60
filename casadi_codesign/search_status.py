"""Whether a search converged or ran out of its budget, in words a status line can carry.

Kept free of numerical imports so that study tools can classify stored statuses cheaply.
"""

from __future__ import annotations

__all__ = ["BUDGET_STATUS", "budget_status", "is_budget_status"]


#: Prefix of :attr:`Design.status` when a search ran out of its evaluation budget.
BUDGET_STATUS = "budget reached"


def budget_status(starts: list, best, budget: str) -> str | None:
    """The status of a multi-start search some of whose starts ran out of budget, else ``None``.

    A start cut off by its budget may have been on its way to a better layout than the
    best one found, so the whole search is reported as budget-stopped, naming how many
    starts stopped, the budget, and whether the returned layout is from such a start.
    """
    stopped = [r for r in starts if r.budget_stopped]
    if not stopped:
        return None
    which = "a budget-stopped start" if best.budget_stopped else "a converged start"
    return (
        f"{BUDGET_STATUS}: {len(stopped)} of {len(starts)} starts stopped at {budget} before converging "
        f"(best layout from {which}); raise the budget or use another formulation"
    )


def is_budget_status(status: str | None) -> bool:
    """Whether a design status (or a study row's ``solver_status``) says the search ran out of budget."""
    # "max evaluations reached": what Nelder-Mead wrote when all of its starts ran out.
    return bool(status) and str(status).startswith((BUDGET_STATUS, "max evaluations reached"))
