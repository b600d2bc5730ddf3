"""A release check that did not fire, for the tests that log or report one."""

from __future__ import annotations

from uavdrop.state import ReleaseCheck


def waiting_check(t: float, miss_m: float | None = None) -> ReleaseCheck:
    """The check at ``t`` [s] of a rule still waiting: every interlock passes, the condition
    does not (``miss_m`` [m], None: no fall computed), nothing fires."""
    return ReleaseCheck(
        t=t,
        t_h=None,
        p_land_I=None,
        p_T_I=None,
        miss_m=miss_m,
        inside_horizon=miss_m is not None,
        fresh=True,
        high_enough=True,
        short_fall=True,
        calm=True,
        satisfied=False,
        count=0,
        fire=False,
    )
