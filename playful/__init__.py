"""playful: play videos to pose-labelled WebDataset shards to time-based BYOL.

Stages (no stage imports a later one): ``ingest`` -> ``shards`` -> ``train``;
``synth`` makes a synthetic GoPro world with exact ground truth.
"""

__version__ = "0.1.0"
