"""Training: encoders, temporal/instance BYOL, AE, VAE, behaviour cloning, evaluation. Not built yet."""
