"""Moved: the feature columns to :mod:`optistate_env.conventions`, the row builder and the window
to :mod:`optistate_env.features`. These names stay importable from here for code not yet updated
(``envs/base.py`` at the last commit); delete this module once nothing imports it."""

from optistate_env.conventions import FEATURE_NAMES, FEATURE_SLICES, N_FEATURES
from optistate_env.features import FeatureWindow, feature_row

__all__ = ["FEATURE_NAMES", "FEATURE_SLICES", "N_FEATURES", "FeatureWindow", "feature_row"]
