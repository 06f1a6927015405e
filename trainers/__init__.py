"""Training programs (importable): ``train_gru`` (the GRU estimator) and ``train_vit`` (the ViT
depth autoencoder), run by ``optistate train-gru`` / ``optistate train-vit``."""
