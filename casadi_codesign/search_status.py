"""How a search ended, as a :class:`Status` with the human message beside it.

:class:`Status` is one of ``ok``, ``budget-stopped``, ``infeasible`` and ``failed``; the
detail (IPOPT's return status, "stopped after 3 of 16 starts", the budget, the
violations) is the design's ``message``.  :func:`parse_status` reads a status text of any
package version, so design files and study databases written when statuses were whole
sentences (``"ok (Solved_To_Acceptable_Level)"``, ``"budget reached: 2 of 8 starts
stopped ..."``, ``"not converged (IPOPT: ...)"``) still load.

Kept free of numerical imports so that study tools can classify stored statuses cheaply.
"""

from __future__ import annotations

from enum import Enum

__all__ = [
    "BUDGET_STATUS",
    "OK_MESSAGE",
    "Status",
    "budget_message",
    "budget_status",
    "is_budget_status",
    "join_messages",
    "parse_status",
    "status_line",
]


#: The message of a search that converged to a feasible, buildable layout and said nothing more
#: (``Design.message``); :func:`status_line` leaves it out, so stored statuses read ``"ok"``.
OK_MESSAGE = (
    "converged to a feasible, buildable layout (hover thrust within the rotor limits, keep-out and spacing met)"
)


class Status(str, Enum):
    """How a search ended; a ``str`` whose value is what the JSON ``status`` holds."""

    #: Converged to a feasible, buildable layout.
    OK = "ok"
    #: Some start ran out of its evaluation or iteration budget before converging.
    BUDGET_STOPPED = "budget-stopped"
    #: The best layout breaks a constraint (hover limits, payload clearance, spacing).
    INFEASIBLE = "infeasible"
    #: No start converged (or none reached a finite margin).
    FAILED = "failed"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


#: Prefix of the status texts :func:`budget_status` writes (and that older versions stored).
BUDGET_STATUS = "budget reached"
#: Prefixes of older status texts and the status they mean (after the current values).
_LEGACY = (
    (BUDGET_STATUS, Status.BUDGET_STOPPED),
    ("max evaluations reached", Status.BUDGET_STOPPED),  # what Nelder-Mead wrote when all of its starts ran out
    ("not converged", Status.FAILED),
)


def _groups(text: str) -> list[str]:
    """The top-level parenthesised groups of ``text`` (``"(a (b)) (c)"`` -> ``["a (b)", "c"]``).

    ``[text]`` when anything but spaces lies outside the groups or the brackets do not balance.
    """
    groups, outside, depth, start = [], "", 0, 0
    for i, ch in enumerate(text):
        if ch == "(":
            if depth == 0:
                start = i + 1
            depth += 1
        elif ch == ")" and depth:
            depth -= 1
            if depth == 0:
                groups.append(text[start:i].strip())
        elif depth == 0:
            outside += ch
    if depth or outside.strip() or not groups:
        return [text.strip()]
    return groups


def join_messages(*parts: str) -> str:
    """The non-empty ``parts`` joined by ``"; "``."""
    return "; ".join(p for p in parts if p)


def parse_status(text) -> tuple[Status, str]:
    """``(status, message)`` of a status text of this or an older version (module docstring).

    ``"<value>"`` and ``"<value>: <message>"`` for the current values; older texts by their
    prefix (``"ok (...)"``, ``"budget reached: ..."``, ``"not converged ..."``, ``"failed"``,
    ``"infeasible"``).  Anything else is :attr:`Status.FAILED` with the text as its message.
    """
    if isinstance(text, Status):
        return text, ""
    text = "" if text is None else str(text).strip()
    for status in Status:
        value = status.value
        if text == value:
            return status, ""
        if text.startswith(value + ":"):
            return status, text[len(value) + 1 :].strip()
        if text.startswith(value + " ") or text.startswith(value + ";"):
            rest = text[len(value) :].strip().lstrip(";").strip()
            return status, join_messages(*_groups(rest)) if rest.startswith("(") else rest
    for prefix, status in _LEGACY:
        if text.startswith(prefix):
            if prefix == BUDGET_STATUS:
                return status, text[len(prefix) :].lstrip(":").strip()
            return status, text
    return Status.FAILED, text


def status_line(status, message: str = "") -> str:
    """``"<status>"`` or ``"<status>: <message>"``: one text that :func:`parse_status` reads back.

    :data:`OK_MESSAGE` is left out (it says no more than ``ok``).
    """
    status = parse_status(status)[0] if not isinstance(status, Status) else status
    return f"{status.value}: {message}" if message and message != OK_MESSAGE else status.value


def budget_message(starts: list, best, budget: str) -> str | None:
    """What a multi-start search some of whose starts ran out of budget says, else ``None``.

    A start cut off by its budget may have been on its way to a better layout than the
    best one found, so the whole search is reported as budget-stopped, naming how many
    starts stopped, the budget, and whether the returned layout is from such a start.
    """
    stopped = [r for r in starts if r.budget_stopped]
    if not stopped:
        return None
    which = "a budget-stopped start" if best.budget_stopped else "a converged start"
    return (
        f"{len(stopped)} of {len(starts)} starts stopped at {budget} before converging "
        f"(best layout from {which}); raise the budget or use another formulation"
    )


def budget_status(starts: list, best, budget: str) -> str | None:
    """:func:`budget_message` as a status text (``"budget reached: ..."``, read by :func:`parse_status`)."""
    message = budget_message(starts, best, budget)
    return None if message is None else f"{BUDGET_STATUS}: {message}"


def is_budget_status(status) -> bool:
    """Whether a design status (or a study row's ``solver_status``, of any version) says the budget ran out."""
    return bool(status) and parse_status(status)[0] is Status.BUDGET_STOPPED
