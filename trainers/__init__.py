"""Training programs (importable): arrive with the learning milestone."""
