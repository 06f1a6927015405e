"""Real robot logs: import (the proprioceptive benchmark's CSV, ROS 1 and ROS 2 bags), export,
and the imported-log folder every estimator replays on (``docs/logs.md``).

- :func:`~optistate_env.logs.csvlog.import_csv`, :func:`~optistate_env.logs.bag.import_bag`:
  a log → an imported-log folder (:mod:`optistate_env.logs.format`), resampled to the
  estimator rate (:mod:`optistate_env.logs.resample`), with what the log lacks substituted
  (:mod:`optistate_env.logs.attitude`, :mod:`optistate_env.logs.forces`) and declared;
- :func:`~optistate_env.logs.csvlog.export_csv`, :func:`~optistate_env.logs.bag.export_bag`:
  any recording (a dataset trajectory, a trial, an imported log) → either format;
- :func:`~optistate_env.logs.format.open_log`: the folder → a
  :class:`~optistate_env.estimation.recording.Recording`.
"""

from __future__ import annotations

from optistate_env.logs.format import ImportedLog, is_log, open_log
from optistate_env.logs.resample import LogImportError

__all__ = ["ImportedLog", "LogImportError", "is_log", "open_log"]
