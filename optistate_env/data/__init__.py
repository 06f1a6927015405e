"""Data: estimator policies, TorchRL collection into on-disk datasets, windowed loaders.

Also holds the package's data files (the filters' default noise, ``noise_*.json``).
"""
