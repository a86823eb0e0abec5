"""Training: the preprocessed corpus, training triplets, the RQ-VAE / prior / FGD training loops and data-parallel helpers."""
