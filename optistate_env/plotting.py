"""Matplotlib for files only: the non-interactive Agg backend, chosen in one place; one colour
per label, the same in every figure of a report."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["label_colours", "pyplot"]


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib  # heavy, and only the reports and plots need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def label_colours(labels: Sequence[str]) -> dict[str, str]:
    """``{label: colour}`` in the order given, from matplotlib's ``tab10`` cycle (``C0``,
    ``C1``, ...; repeating after ten), so a label keeps its colour across a report's plots."""
    return {label: f"C{i % 10}" for i, label in enumerate(dict.fromkeys(labels))}
