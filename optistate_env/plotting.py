"""Matplotlib for files only: the non-interactive Agg backend, chosen in one place."""

from __future__ import annotations

__all__ = ["pyplot"]


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib  # heavy, and only the reports and plots need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
