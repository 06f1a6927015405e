"""Velocity commands for data collection: random piecewise-constant, straight runs, or fixed.

A command is ``(vx, vy, yaw_rate)`` in the body (heading) frame, m/s and rad/s. Random commands
hold each value for a random duration; all draws come from the generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["CommandConfig", "CommandGenerator", "paper_command_mode"]

COMMAND_MODES = ("random", "straight", "fixed")


@dataclass(frozen=True)
class CommandConfig:
    """Command ranges (paper's data collection: forward up to 0.8 m/s, lateral 0.3, yaw 0.5)."""

    mode: str = "random"
    vx_range: tuple[float, float] = (-0.3, 0.8)
    vy_max: float = 0.3
    yaw_rate_max: float = 0.5
    hold_range: tuple[float, float] = (2.0, 5.0)  # s per random segment
    straight_speed: float = 0.5  # m/s forward for straight runs
    fixed: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_delay: float = 0.5  # s standing still before the first command

    def __post_init__(self) -> None:
        if self.mode not in COMMAND_MODES:
            raise ValueError(f"command mode: expected one of {COMMAND_MODES}, got {self.mode!r}")
        vals = [
            *self.vx_range,
            self.vy_max,
            self.yaw_rate_max,
            *self.hold_range,
            self.straight_speed,
            *self.fixed,
            self.start_delay,
        ]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            raise ValueError(f"command config: expected finite numbers, got {vals}")
        if self.vx_range[0] > self.vx_range[1] or self.hold_range[0] > self.hold_range[1]:
            raise ValueError("command config: ranges must be (low, high) with low <= high")
        if abs(self.straight_speed) > 3.0 or max(abs(v) for v in self.fixed) > 3.0:
            raise ValueError("command config: speeds above 3 m/s (rad/s) are out of range")
        if self.hold_range[0] <= 0:
            raise ValueError("command config: hold_range must be positive")

    def froude_scaled(self, time_scale: float) -> CommandConfig:
        """The same commands for a robot whose time scale (``√λ``, λ its leg length over the
        built-in robot's) is ``time_scale``, at equal Froude number: linear speeds × ``√λ``,
        yaw rates ÷ ``√λ``, hold times × ``√λ`` (see
        :func:`optistate_env.control.config.froude_command`)."""
        t = float(time_scale)
        if not (math.isfinite(t) and t > 0):
            raise ValueError(f"time_scale: expected a positive number, got {time_scale!r}")
        return replace(
            self,
            vx_range=(self.vx_range[0] * t, self.vx_range[1] * t),
            vy_max=self.vy_max * t,
            yaw_rate_max=self.yaw_rate_max / t,
            hold_range=(self.hold_range[0] * t, self.hold_range[1] * t),
            straight_speed=self.straight_speed * t,
            fixed=(self.fixed[0] * t, self.fixed[1] * t, self.fixed[2] / t),
        )


class CommandGenerator:
    """Yields the command in force at each time of an episode."""

    def __init__(self, config: CommandConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self._until = config.start_delay
        self._current = np.zeros(3)

    def __call__(self, t: float) -> np.ndarray:
        """(3,) command (vx, vy, yaw_rate) at time ``t`` (s, non-decreasing across calls)."""
        c = self.config
        if t < c.start_delay:
            return np.zeros(3)
        if c.mode == "fixed":
            return np.asarray(c.fixed, dtype=float)
        if c.mode == "straight":
            return np.array([c.straight_speed, 0.0, 0.0])
        while t >= self._until:
            self._current = np.array(
                [
                    self.rng.uniform(*c.vx_range),
                    self.rng.uniform(-c.vy_max, c.vy_max),
                    self.rng.uniform(-c.yaw_rate_max, c.yaw_rate_max),
                ]
            )
            self._until += self.rng.uniform(*c.hold_range)
        return self._current.copy()


def paper_command_mode(terrain: str) -> str:
    """The paper's data collection: ``"straight"`` runs on slippery and incline ground,
    ``"random"`` commands elsewhere."""
    return "straight" if terrain in ("slippery", "incline") else "random"
