"""Legs without MuJoCo: the leg record and the names that spell each leg.

Shared by the MuJoCo loader (:mod:`optistate_env.robots.robot`) and the pinocchio-only model
(:mod:`optistate_env.robots.model`). The leg order itself is
:data:`optistate_env.conventions.LEG_NAMES`.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass

__all__ = ["LegSpec", "leg_from_name", "tokens"]

# Accepted spellings of each leg, matched against the tokens of joint / body names.
_LEG_ALIASES: dict[str, tuple[str, ...]] = {
    "FL": ("fl", "lf", "front_left", "left_front", "frontleft", "leftfront", "lfront"),
    "FR": ("fr", "rf", "front_right", "right_front", "frontright", "rightfront", "rfront"),
    "RL": (
        "rl",
        "lh",
        "hl",
        "bl",
        "lb",
        "rear_left",
        "left_rear",
        "hind_left",
        "left_hind",
        "back_left",
        "left_back",
        "rearleft",
        "hindleft",
        "backleft",
    ),
    "RR": (
        "rr",
        "rh",
        "hr",
        "br",
        "rb",
        "rear_right",
        "right_rear",
        "hind_right",
        "right_hind",
        "back_right",
        "right_back",
        "rearright",
        "hindright",
        "backright",
    ),
}


@dataclass(frozen=True)
class LegSpec:
    """One leg: its name in the project's order and the MJCF names of its parts."""

    name: str  # "FL", "FR", "RL" or "RR"
    joints: tuple[str, str, str]  # hinge joint names, hip (proximal) to knee (distal)
    bodies: tuple[str, str, str]  # the bodies those joints move
    foot_geom: str  # name of the foot geom (a sphere)
    foot_body: str  # body the foot geom belongs to
    foot_pos_body: tuple[float, float, float]  # (3,) foot centre in foot_body's frame, m
    foot_radius: float  # m


def tokens(name: str) -> list[str]:
    """Lower-case word tokens of a name (camelCase and any punctuation split)."""
    name = re.sub(r"([a-z])([A-Z])", r"\1_\2", name)  # camelCase -> camel_Case
    return [t for t in re.split(r"[^a-z0-9]+", name.lower()) if t]


def leg_from_name(name: str) -> str | None:
    """The leg (``"FL"`` …) a joint or body name spells, or None when it names none or several."""
    toks = tokens(name)
    pairs = list(itertools.pairwise(toks))
    candidates = set(toks) | {a + "_" + b for a, b in pairs} | {a + b for a, b in pairs}
    found = {leg for leg, aliases in _LEG_ALIASES.items() if candidates & set(aliases)}
    return found.pop() if len(found) == 1 else None
