"""Start and end of injection, recorded once for both solvers.

Both solvers integrate the same hybrid system and differ only in how they step and locate
events; what they record about the needle from its mode changes is the same, and lives here:
the first opening is the start of injection, the last closing after a real flight the end.
The functions are compiled: the fast solver calls them inside its compiled loop (where they
are inlined like the model's functions), the reference solver calls them from Python.
"""

from __future__ import annotations

import math

from vinjector.physics import model
from vinjector.physics._jit import jit


@jit
def begin(s, modes, c):
    """The shot's start (t = 0): the bodies resting on their stops are resolved
    (``model.resolve_resting``) and the drive's phase set (``model.settle_drive``), in ``s``
    and ``modes``. Returns ``(start_of_injection_s, flight_max_m)``: 0 when the needle leaves
    its seat at once or is still open from an earlier pulse, else nan; the needle's highest
    lift so far (its lift now)."""
    change = model.resolve_resting(s, modes, c)
    soi = math.nan
    if change > 0 or modes[model.M_NEEDLE] != model.SEAT:
        soi = 0.0
    model.settle_drive(s, modes, c)
    return soi, s[model.I_Y]


@jit
def event(kind, restick, t, s, modes, c, soi, eoi, flight_max):
    """The event ``kind`` located at time ``t`` (``model.handle_event`` on ``s`` and
    ``modes``) and what it means for the injection so far:

    - the first opening of the needle is the start of injection ``soi``;
    - a closing after a flight higher than ``model.NEGLIGIBLE_LIFT_M`` is the end of
      injection ``eoi`` (the last one counts; a rebound off a stop is not a closing, and a
      flutter on the seat moves nothing);
    - a needle that has just left its seat starts a new flight at its lift now
      (``flight_max``, which the solver raises along the flight).

    Returns ``(soi, eoi, flight_max, tiny_step)``; ``tiny_step``: a body has just left a
    stop (released from it, or rebounding), so the next step must start tiny to see its gap
    open before a step can carry it back."""
    was_free_arm = modes[model.M_ARM] == model.FREE
    was_free_needle = modes[model.M_NEEDLE] == model.FREE
    change = model.handle_event(kind, restick, s, modes, c)
    if change > 0 and math.isnan(soi):
        soi = t
    if change < 0 and flight_max > model.NEGLIGIBLE_LIFT_M:
        eoi = t
    if not was_free_needle and modes[model.M_NEEDLE] == model.FREE:
        flight_max = s[model.I_Y]
    released = ((not was_free_arm and modes[model.M_ARM] == model.FREE)
                or (not was_free_needle and modes[model.M_NEEDLE] == model.FREE))
    bounced = model.rebounded(kind, s, modes)
    return soi, eoi, flight_max, released or bounced
