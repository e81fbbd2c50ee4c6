"""Training on shards: temporal/instance BYOL, AE, VAE pretraining, behaviour cloning, evaluation.

``train(TrainConfig(...))`` runs one objective (``loop.py``; objectives in
``objectives.py``); ``evaluate(EvalConfig(...))`` scores a BC run; ``demo`` runs the
whole path on synthetic data.
"""

from playful.train.config import EvalConfig, TrainConfig

__all__ = ["EvalConfig", "TrainConfig", "evaluate", "train"]


def __getattr__(name: str):
    # Lazy, so that building a config (and `play --help`) does not import torch.
    if name == "train":
        from playful.train.loop import train

        return train
    if name == "evaluate":
        from playful.train.evaluation import evaluate

        return evaluate
    raise AttributeError(f"module 'playful.train' has no attribute {name!r}")
