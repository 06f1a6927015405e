"""Why a robot fell: the last second of foot motion, read back when the episode ends in a fall.

A trial records, every tick, the feet's positions (MuJoCo's foot geoms) and the gait's reference
contact into a ring buffer of the last ``window`` seconds (:class:`FallWatch`, a copy of 4 × 3
numbers a tick). When the robot falls, :meth:`FallWatch.cause` names the cause:

- ``slip``: a foot the gait had in stance, on the ground, moving horizontally faster than
  ``slip_speed`` for at least ``min_seconds`` in all;
- ``stumble``: a foot the gait had in swing, on the ground and dragged faster than
  ``slip_speed`` for at least ``min_seconds`` (a swing foot caught by the terrain);
- otherwise the fall's condition: ``tilt`` (roll or pitch past the world's ``fall_tilt``) or
  ``low`` (the trunk below the fall height).

``leg`` is the leg with the most slipping (or stumbling) time, else None. "On the ground" is the
foot within ``contact_gap`` of the terrain's height below it (the terrain's own height function:
the analysis reads the simulator, which the controller and the estimators never do, DESIGN §2).
``slip_speed`` scales with the robot at equal Froude number (× √λ, λ its leg-length ratio).
With the fall's time, position, seed and episode time, every fall can be replayed
(``run_trial`` with that seed, or ``OptiState/ClosedLoop-v0`` reset with it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from optistate_env.conventions import LEG_NAMES
from optistate_env.robots.scale import length_ratio

__all__ = ["FALL_CAUSES", "FallWatch"]

FALL_CAUSES: tuple[str, ...] = ("slip", "stumble", "tilt", "low")


class FallWatch:
    """Ring buffer of the last ``window`` seconds of foot positions and reference contact.

    Args:
        core: the env's core (``env.unwrapped``): its world, controller and ``dt``.
        window: seconds kept.
        slip_speed: horizontal foot speed counted as slipping, m/s, for the built-in robot
            (scaled by √λ).
        contact_gap: a foot this close to the ground (below its sphere) is on it, m.
        min_seconds: slipping or stumbling time that names the cause, s.
    """

    def __init__(
        self,
        core: Any,
        window: float = 1.0,
        slip_speed: float = 0.3,
        contact_gap: float = 0.005,
        min_seconds: float = 0.02,
    ) -> None:
        self.world, self.controller, self.dt = core.world, core.controller, float(core.dt)
        self.n = max(2, round(window / self.dt))
        self.feet = np.asarray(self.world.index.foot_geoms)
        self.radius = np.array([leg.foot_radius for leg in self.world.robot.legs])
        self.slip_speed = slip_speed * math.sqrt(length_ratio(self.world.robot))
        self.contact_gap, self.min_seconds = contact_gap, min_seconds
        self.pos = np.zeros((self.n, 4, 3))
        self.ref = np.zeros((self.n, 4))
        self.k = 0

    def record(self) -> None:
        """Keep this tick's foot positions and reference contact (call after each step)."""
        i = self.k % self.n
        self.pos[i] = self.world.data.geom_xpos[self.feet]
        self.ref[i] = self.controller.last_contact
        self.k += 1

    def cause(self, state: np.ndarray) -> dict[str, Any]:
        """The fall's cause from the buffer and the true state at the fall (DESIGN §3).

        Returns ``{"cause", "leg", "condition", "slip_seconds", "stumble_seconds"}``: the
        last two per leg (FL, FR, RL, RR) over the window."""
        roll, pitch = float(state[0]), float(state[1])
        tilt = self.world.config.fall_tilt
        condition = "tilt" if max(abs(roll), abs(pitch)) > tilt else "low"
        m = min(self.k, self.n)
        order = (np.arange(self.k - m, self.k)) % self.n
        pos, ref = self.pos[order], self.ref[order]
        slip = stumble = np.zeros(4)
        if m >= 2:
            speed = np.linalg.norm(np.diff(pos[:, :, :2], axis=0), axis=2) / self.dt  # (m-1, 4)
            ground = np.array([[self.world.terrain.height(x, y) for x, y in p[:, :2]]
                               for p in pos[1:]])  # fmt: skip
            on = pos[1:, :, 2] - self.radius - ground < self.contact_gap
            fast = on & (speed > self.slip_speed)
            stance = ref[1:] > 0.5
            slip = (fast & stance).sum(axis=0) * self.dt
            stumble = (fast & ~stance).sum(axis=0) * self.dt
        cause, leg = condition, None
        for name, t in (("slip", slip), ("stumble", stumble)):
            if t.max() >= self.min_seconds:
                cause, leg = name, LEG_NAMES[int(np.argmax(t))]
                break
        return {
            "cause": cause,
            "leg": leg,
            "condition": condition,
            "slip_seconds": [round(float(v), 4) for v in slip],
            "stumble_seconds": [round(float(v), 4) for v in stumble],
        }
