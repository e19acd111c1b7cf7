"""The step kinds of a scenario file, one module each, and the one table of them.

Each module (``inject.py``, ``raw.py``, ...) holds a kind's dataclass, how it is read from
its ``[[steps]]`` table (its keys, checks and mistakes), how it runs on the bus, and what
it counts towards the file's limits, as its ``KIND`` (a ``base.StepKind``). ``KINDS`` maps
each kind's name to it; the parser (``vinjector.scenario.parse``), the runner
(``vinjector.scenario.runner``) and the totals of ``model.Scenario`` look kinds up there and
nowhere else, so a new kind is one new module here, registered below (or with ``register``
from outside, as tests do). What a kind's parsing shares is in ``checks.py``.
"""

from __future__ import annotations

from vinjector.scenario.steps import (
    count_frames,
    engine_cycle,
    engine_state,
    expect_message,
    fault,
    inject,
    raw,
    stream,
    sweep,
    wait,
)
from vinjector.scenario.steps.base import Step, StepKind

KINDS: dict[str, StepKind] = {}


def register(kind: StepKind) -> StepKind:
    """Add ``kind`` to ``KINDS`` under its name (its dataclass's ``kind``); a name already
    registered, or a dataclass that is not a ``Step``, is a ``ValueError``."""
    if not (isinstance(kind.step, type) and issubclass(kind.step, Step)):
        raise ValueError(f"step kind {kind.step!r}: its dataclass must be a Step")
    name = kind.name
    if not isinstance(name, str) or not name.isidentifier() or name == Step.kind:
        raise ValueError(f"step kind name {name!r}: set `kind = \"...\"` (an identifier) on "
                         f"{kind.step.__name__}")
    if name in KINDS:
        raise ValueError(f"step kind {name!r} is registered already "
                         f"({KINDS[name].step.__name__})")
    KINDS[name] = kind
    return kind


# The order is the one mistakes list the kinds in ("expected one of: ...").
for _module in (engine_state, inject, engine_cycle, sweep, wait, fault, raw, stream,
                expect_message, count_frames):
    register(_module.KIND)
del _module

#: The kinds shipped with vinjector (``KINDS`` may hold more, registered later).
STEP_KINDS = tuple(KINDS)

__all__ = ["KINDS", "STEP_KINDS", "StepKind", "register"]
