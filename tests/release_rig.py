"""A release check that did not fire, and a load hanging still, for the tests that need one."""

from __future__ import annotations

import math

import numpy as np

from uavdrop.state import LoadEstimate, ReleaseCheck


def hanging_load(t: float, d_std_mps2: float = math.inf) -> LoadEstimate:
    """The estimate at ``t`` [s] of a load hanging straight down, at rest; ``d_std_mps2``: its
    drag's std (the default, infinite, is a drag not yet estimated)."""
    return LoadEstimate(
        t=t,
        n_I=np.array([0.0, 0.0, -1.0]),
        ndot_I=np.zeros(3),
        eta_L=(0.0, 0.0),
        etadot_L=(0.0, 0.0),
        d_std_mps2=d_std_mps2,
    )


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
