"""Translational physics the simulated autopilot flies: the vehicle as a thrust-driven body.

The simulated autopilot decides the attitude ^I R_B and the mass-specific thrust F (Eq. 7); an
:class:`Airframe` turns them into motion. :class:`PointMassAirframe` is the vehicle alone; the
world simulator's ``World`` implements the same protocol with the cable-suspended load, whose
tension then shows in ``a_I``. Frames: ENU inertial I, body B (FLU); SI units.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from uavdrop.state import Vec

G = 9.80665
"""gravity g [m/s^2]"""
E3: Vec = np.array([0.0, 0.0, 1.0])


class Airframe(Protocol):
    """A body flown by thrust along its z axis; ``step`` advances it by ``dt``."""

    @property
    def p_I(self) -> Vec:
        """Position of the centre of mass, ENU [m]."""

    @property
    def v_I(self) -> Vec:
        """Velocity, ENU [m/s]."""

    @property
    def a_I(self) -> Vec:
        """Acceleration, ENU [m/s^2] (what an accelerometer reads, with gravity added back)."""

    def step(self, dt: float, R_I_B: Vec, thrust_accel_mps2: float) -> None:
        """Advance ``dt`` [s] with attitude ``R_I_B`` and thrust F = thrust / mass [m/s^2]."""


class PointMassAirframe:
    """The vehicle alone: v_dot = -g e3 + F R e3 - (c/m) v + f_ext/m; the ground z = 0 holds it.

    Semi-implicit Euler. On the ground (z <= 0) the vehicle rests (v = 0, a = 0) until the
    forces lift it; sliding along the ground is not modelled.
    """

    def __init__(
        self,
        mass_kg: float,
        drag_nspm: float,
        p0_I: Vec | None = None,
    ) -> None:
        if not mass_kg > 0:
            raise ValueError(f"mass_kg = {mass_kg!r}: must be positive [kg]")
        if drag_nspm < 0:
            raise ValueError(f"drag_nspm = {drag_nspm!r}: must be >= 0 [N s/m]")
        self.mass_kg = mass_kg
        self.drag_nspm = drag_nspm
        self.p_I: Vec = np.zeros(3) if p0_I is None else np.array(p0_I, dtype=float)
        self.v_I: Vec = np.zeros(3)
        self.a_I: Vec = np.zeros(3)
        self.f_ext_I: Vec = np.zeros(3)
        """external force on the vehicle, ENU [N] (wind, a load's pull); held between steps"""

    @property
    def on_ground(self) -> bool:
        """Whether the vehicle rests on the ground plane z = 0."""
        return bool(self.p_I[2] <= 0.0 and self.v_I[2] <= 0.0)

    def step(self, dt: float, R_I_B: Vec, thrust_accel_mps2: float) -> None:
        """Advance ``dt`` [s] with attitude ``R_I_B`` and thrust per unit mass [m/s^2]."""
        a: Vec = (
            -G * E3
            + thrust_accel_mps2 * (R_I_B @ E3)
            + (self.f_ext_I - self.drag_nspm * self.v_I) / self.mass_kg
        )
        if self.on_ground and a[2] <= 0.0:
            self.p_I[2] = 0.0
            self.v_I = np.zeros(3)
            self.a_I = np.zeros(3)
            return
        self.a_I = a
        self.v_I = self.v_I + a * dt
        self.p_I = self.p_I + self.v_I * dt
        if self.p_I[2] < 0.0:  # touchdown within this step
            self.p_I[2] = 0.0
            self.v_I = np.zeros(3)
