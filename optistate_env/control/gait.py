"""Periodic gait scheduler: per-leg phase, the reference contact ``c`` (4,) and its horizon plan.

A gait is a period ``T``, a duty factor ``d`` (fraction of the cycle in stance) and a phase offset
per leg (FL, FR, RL, RR). Leg ``i`` is in stance when ``((t / T + offset_i) mod 1) < d``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GAITS", "Gait", "GaitScheduler"]


@dataclass(frozen=True)
class Gait:
    """Period (s), duty factor in (0, 1] and phase offsets (4,) in [0, 1)."""

    name: str
    period: float
    duty: float
    offsets: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period) and 0.05 <= self.period <= 5.0):
            raise ValueError(f"gait period: expected a number in [0.05, 5] s, got {self.period}")
        if not 0.0 < self.duty <= 1.0:
            raise ValueError(f"gait duty: expected a number in (0, 1], got {self.duty}")
        if len(self.offsets) != 4 or not all(0.0 <= o < 1.0 for o in self.offsets):
            raise ValueError(f"gait offsets: expected 4 numbers in [0, 1), got {self.offsets}")


GAITS: dict[str, Gait] = {
    "stand": Gait("stand", 0.5, 1.0, (0.0, 0.0, 0.0, 0.0)),
    "trot": Gait("trot", 0.36, 0.5, (0.0, 0.5, 0.5, 0.0)),
    "walk": Gait("walk", 0.8, 0.75, (0.0, 0.5, 0.75, 0.25)),
    "pace": Gait("pace", 0.36, 0.5, (0.0, 0.5, 0.0, 0.5)),
}


class GaitScheduler:
    """Phases and contact plans of one gait over time.

    Args:
        gait: a :class:`Gait` or the name of one in :data:`GAITS`.
    """

    def __init__(self, gait: Gait | str = "trot") -> None:
        if isinstance(gait, str):
            if gait not in GAITS:
                raise ValueError(f"unknown gait {gait!r}: expected one of {sorted(GAITS)}")
            gait = GAITS[gait]
        self.gait = gait
        self._offsets = np.asarray(gait.offsets)
        # one-entry caches: the controller and the env ask for the same instant several times
        self._phase_t: float | None = None
        self._phase: np.ndarray = np.zeros(4)
        self._contact_t: float | None = None
        self._contact: np.ndarray = np.zeros(4)

    @property
    def stance_time(self) -> float:
        return self.gait.period * self.gait.duty

    @property
    def swing_time(self) -> float:
        return self.gait.period * (1.0 - self.gait.duty)

    def phase(self, t: float) -> np.ndarray:
        """(4,) cycle phase in [0, 1) of each leg at time ``t`` (a read-only array)."""
        if t != self._phase_t:
            ph = np.mod(t / self.gait.period + self._offsets, 1.0)
            ph.flags.writeable = False
            self._phase_t, self._phase = t, ph
        return self._phase

    def contact(self, t: float) -> np.ndarray:
        """(4,) reference contact (1 stance, 0 swing) at time ``t`` (a read-only array)."""
        if t != self._contact_t:
            c = (self.phase(t) < self.gait.duty).astype(float)
            c.flags.writeable = False
            self._contact_t, self._contact = t, c
        return self._contact

    def plan(self, t: float, horizon: int, dt: float) -> np.ndarray:
        """(horizon, 4) contact plan for the steps starting at ``t + k dt``."""
        times = t + dt * np.arange(horizon)
        phases = np.mod(times[:, None] / self.gait.period + self._offsets[None, :], 1.0)
        return (phases < self.gait.duty).astype(float)

    def swing_progress(self, t: float) -> np.ndarray:
        """(4,) fraction of the swing completed (0 at lift-off, 1 at touch-down); 0 in stance."""
        ph = self.phase(t)
        d = self.gait.duty
        if d >= 1.0:
            return np.zeros(4)
        return np.where(ph >= d, (ph - d) / (1.0 - d), 0.0)
