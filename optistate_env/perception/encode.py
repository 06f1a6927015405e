"""Moved to :mod:`optistate_env.data.encode` (encoding a dataset is the data wing's work). The names
stay importable from here for code not yet updated (``cli.py`` at the last commit); delete this
module once nothing imports it."""

from optistate_env.data.encode import ENCODE_DEFAULTS, ENCODE_HELP, encode_dataset

__all__ = ["ENCODE_DEFAULTS", "ENCODE_HELP", "encode_dataset"]
