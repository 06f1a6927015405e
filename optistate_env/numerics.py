"""Small compiled helpers of the per-tick hot paths (the env, the controller, the filters).

``np.isfinite(a).all()`` costs about 2 µs a call on a 12-vector, mostly in dispatch; a tick
checks some twenty arrays, so the checks alone took a tenth of the env's step. The compiled
:func:`all_finite` answers the same question in a fraction of that.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["all_finite"]


@nb.njit(cache=True)
def all_finite(a: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Whether every element of the float array ``a`` is finite (neither NaN nor ±inf)."""
    for v in a.flat:
        if not np.isfinite(v):
            return False
    return True
