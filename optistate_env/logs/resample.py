"""Streams of timestamped samples, checked and resampled onto the estimator's tick grid.

A :class:`Stream` is one source of samples with its own timestamps (a CSV file, a bag topic):
an iterator of :class:`Chunk` s. A :class:`Cursor` reads it chunk by chunk, checks each chunk
(timestamps strictly increasing, also across chunks; every value finite), and gives its values
at the grid's tick times, keeping only the samples it still needs (so a log of any length is
resampled in bounded memory). The rule, per kind of column:

- ``"linear"`` (IMU rates and specific force, joint angles, rates and torques, truth position
  and velocities): linear interpolation between the two samples around the tick,
  ``(1 − w) v_a + w v_b``, exact at a sample's instant;
- ``"quat"`` (orientations, (w, x, y, z)): the same on the quaternion with the second one's
  sign aligned to the first, then normalised;
- ``"hold"`` (contact flags): the latest sample at or before the tick (zero-order hold).

A sample within ``1e-6 · dt`` of a tick counts as at the tick (clock rounding in a log written at
the estimator rate). Errors name the stream (file or topic) and the row or message.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Chunk", "Cursor", "LogImportError", "Stream"]


class LogImportError(ValueError):
    """Bad input in a log: the message names the file or topic and the row or message."""


@dataclass
class Chunk:
    """``t`` (m,) s; ``values`` name → (m, k); ``first_row``: the row (file line, message
    index) of its first sample, for messages."""

    t: np.ndarray
    values: dict[str, np.ndarray]
    first_row: int


@dataclass
class Stream:
    """``where``: the file or topic; ``unit``: "row" or "message"; ``kinds``: column → rule."""

    where: str
    unit: str
    kinds: dict[str, str]
    chunks: Iterator[Chunk]
    row_offset: dict[int, int] = field(default_factory=dict)


class Cursor:
    """Reads a :class:`Stream` as the grid asks for it (module docstring)."""

    def __init__(self, stream: Stream, eps: float) -> None:
        self.stream = stream
        self.eps = float(eps)
        self.t = np.empty(0)
        self.v: dict[str, np.ndarray] = {}
        self.done = False
        self._last_t = -np.inf
        self.rows = 0  # samples read so far

    def _where(self, row: int) -> str:
        return f"{self.stream.where}, {self.stream.unit} {row}"

    def _pull(self) -> bool:
        try:
            c = next(self.stream.chunks)
        except StopIteration:
            self.done = True
            return False
        t = np.asarray(c.t, dtype=np.float64)
        if not len(t):
            return True
        bad = ~np.isfinite(t)
        if bad.any():
            i = c.first_row + int(np.argmax(bad))
            raise LogImportError(f"{self._where(i)}: timestamp is not a number")
        d = np.diff(np.concatenate(([self._last_t], t)))
        if (d <= 0).any():
            i = int(np.argmax(d <= 0))
            what = "duplicates" if d[i] == 0 else "goes back from"
            prev = self._last_t if i == 0 else t[i - 1]
            raise LogImportError(
                f"{self._where(c.first_row + i)}: timestamp {t[i]!r} {what} the previous one "
                f"({prev!r}); timestamps must increase strictly"
            )
        for k, a in c.values.items():
            a = np.asarray(a, dtype=np.float64)
            ok = np.isfinite(a).reshape(len(t), -1).all(axis=1)
            if not ok.all():
                i = int(np.argmin(ok))
                raise LogImportError(
                    f"{self._where(c.first_row + i)}: {k} has a missing or non-finite value "
                    f"({a[i].tolist()})"
                )
            if self.stream.kinds.get(k) == "quat":
                norm = np.linalg.norm(a, axis=1)
                small = norm < 1e-6
                if small.any():
                    i = int(np.argmax(small))
                    raise LogImportError(
                        f"{self._where(c.first_row + i)}: {k} quaternion {a[i].tolist()} has "
                        "zero norm"
                    )
                a = a / norm[:, None]
            self.v[k] = a if k not in self.v else np.concatenate((self.v[k], a))
        self.t = np.concatenate((self.t, t))
        self._last_t = float(t[-1])
        self.rows += len(t)
        return True

    def first_time(self) -> float:
        """The stream's first timestamp (reads its first chunk)."""
        while not len(self.t) and not self.done:
            self._pull()
        if not len(self.t):
            raise LogImportError(f"{self.stream.where}: no samples")
        return float(self.t[0])

    def covered(self, times: np.ndarray) -> int:
        """How many of the leading ``times`` the stream covers (reading more as needed)."""
        while not self.done and (not len(self.t) or self.t[-1] < times[-1] - self.eps):
            self._pull()
        if not len(self.t):
            return 0
        return int(np.searchsorted(times, self.t[-1] + self.eps, side="right"))

    def sample(self, times: np.ndarray) -> dict[str, np.ndarray]:
        """Values at ``times`` (covered, increasing), then drop samples no longer needed."""
        t = self.t
        out: dict[str, np.ndarray] = {}
        if len(t) == 1:
            for k, a in self.v.items():
                out[k] = np.repeat(a, len(times), axis=0)
            return out
        shifted = times + self.eps
        ia = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
        w = ((times - t[ia]) / (t[ia + 1] - t[ia]))[:, None]
        near_a = np.abs(times - t[ia]) <= self.eps
        near_b = np.abs(times - t[ia + 1]) <= self.eps
        w = np.where(near_a[:, None], 0.0, np.where(near_b[:, None], 1.0, np.clip(w, 0.0, 1.0)))
        ih = np.clip(np.searchsorted(t, shifted, side="right") - 1, 0, len(t) - 1)
        for k, a in self.v.items():
            kind = self.stream.kinds.get(k, "linear")
            if kind == "hold":
                out[k] = a[ih]
                continue
            va, vb = a[ia], a[ia + 1]
            if kind == "quat":
                vb = np.where((np.sum(va * vb, axis=1) < 0)[:, None], -vb, vb)
                q = (1.0 - w) * va + w * vb
                out[k] = q / np.linalg.norm(q, axis=1)[:, None]
            else:
                out[k] = (1.0 - w) * va + w * vb
        keep = max(int(min(ia[-1], ih[-1])), 0)
        if keep:
            self.t = t[keep:]
            self.v = {k: a[keep:] for k, a in self.v.items()}
        return out
