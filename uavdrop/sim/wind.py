"""The simulated wind in I (ENU): a constant mean plus seeded Ornstein-Uhlenbeck gusts.

Each axis' gust is a first-order Gauss-Markov process (the low-order core of the Dryden model)
with standard deviation ``gust_intensity_mps`` on the horizontal axes and half of it on the
vertical axis (MIL-F-8785C near the ground, ~5 m: sigma_w / sigma_u ~ 0.5), correlation time
``gust_time_constant_s``. It is sampled exactly for any step, so its statistics do not depend on
the step size: g_{k+1} = g_k e^{-dt/tau} + sigma sqrt(1 - e^{-2 dt/tau}) N(0, 1). The gust starts
from a draw of its stationary distribution. Space is uniform: vehicle and load feel the same wind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uavdrop.config import SimWindConfig, Vec3
from uavdrop.model.frames import Vec

VERTICAL_GUST_RATIO = 0.5
"""vertical gust intensity as a fraction of the horizontal one (MIL-F-8785C, low altitude)"""

_BLOCK = 4096  # normal draws fetched at a time: one Generator call per ~1300 steps


@dataclass(frozen=True)
class WindParams:
    """What the wind is: mean [m/s] in I (ENU), gust intensity [m/s], time constant [s], seed."""

    mean_I: Vec3 = (0.0, 0.0, 0.0)
    gust_intensity_mps: float = 0.0
    gust_time_constant_s: float = 3.0
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.mean_I) != 3 or not all(math.isfinite(c) for c in self.mean_I):
            raise ValueError(f"wind mean_I = {self.mean_I!r}: give 3 finite numbers [m/s]")
        if not (math.isfinite(self.gust_intensity_mps) and self.gust_intensity_mps >= 0):
            raise ValueError(
                f"wind gust_intensity_mps = {self.gust_intensity_mps!r}: must be >= 0 [m/s]"
            )
        if not (math.isfinite(self.gust_time_constant_s) and self.gust_time_constant_s > 0):
            raise ValueError(
                f"wind gust_time_constant_s = {self.gust_time_constant_s!r}: must be > 0 [s]"
            )

    @classmethod
    def from_config(cls, cfg: SimWindConfig) -> WindParams:
        """The parameters of ``[sim.wind]``."""
        return cls(
            mean_I=cfg.mean_mps,
            gust_intensity_mps=cfg.gust_intensity_mps,
            gust_time_constant_s=cfg.gust_time_constant_s,
            seed=cfg.seed,
        )


class Wind:
    """The wind velocity in I, advanced by :meth:`step`; ``value`` is (east, north, up) [m/s]."""

    def __init__(self, params: WindParams) -> None:
        self.params = params
        self._rng = np.random.default_rng(params.seed)
        self._sigma = (
            params.gust_intensity_mps,
            params.gust_intensity_mps,
            params.gust_intensity_mps * VERTICAL_GUST_RATIO,
        )
        self._normals: list[float] = []
        self._next = 0
        self._dt = math.nan
        self._decay = 1.0
        self._kick = 0.0
        self._gust = [s * self._normal() for s in self._sigma] if self.gusty else [0.0] * 3
        self._extra: Vec3 = (0.0, 0.0, 0.0)
        self.value: Vec3 = (0.0, 0.0, 0.0)
        self._update_value()

    @property
    def gusty(self) -> bool:
        """Whether there are gusts at all (intensity > 0)."""
        return self.params.gust_intensity_mps > 0.0

    @property
    def velocity_I(self) -> Vec:
        """Wind velocity in I (ENU) [m/s], a fresh array."""
        return np.array(self.value)

    @property
    def gust_I(self) -> Vec:
        """The gust part of the wind in I [m/s], a fresh array."""
        return np.array(self._gust)

    def step(self, dt: float) -> None:
        """Advance the gusts by ``dt`` [s] (exact discretisation; nothing to do without gusts)."""
        if not self.gusty:
            return
        if dt != self._dt:
            tau = self.params.gust_time_constant_s
            self._dt = dt
            self._decay = math.exp(-dt / tau)
            self._kick = math.sqrt(max(0.0, 1.0 - self._decay * self._decay))
        g = self._gust
        for i in range(3):
            g[i] = g[i] * self._decay + self._sigma[i] * self._kick * self._normal()
        self._update_value()

    def set_extra(self, extra_I: Vec3) -> None:
        """Add a scripted wind ``extra_I`` (I, ENU) [m/s] on top of mean and gusts until reset."""
        self._extra = extra_I
        self._update_value()

    def _normal(self) -> float:
        if self._next >= len(self._normals):
            self._normals = self._rng.standard_normal(_BLOCK).tolist()
            self._next = 0
        x = self._normals[self._next]
        self._next += 1
        return x

    def _update_value(self) -> None:
        m, g, e = self.params.mean_I, self._gust, self._extra
        self.value = (m[0] + g[0] + e[0], m[1] + g[1] + e[1], m[2] + g[2] + e[2])
