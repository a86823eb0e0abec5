"""Neural networks (torch): RQ-VAE, condition encoders, RQ-Transformer, sampling, checkpoints."""
