"""``play experiment``: the paper's Table 1 and ablations as one resumable command.

    from playful.experiment import ExperimentConfig, experiment
    result = experiment(ExperimentConfig(out="experiment", preset="cpu"))

The data (``benchmark.py``: a synthetic world in the paper's regime, or the user's
videos or shards) is built once; every arm (``arms.py``) expands into pretraining and
BC runs whose folders are named by a hash of their configuration (``plan.py``), so
a re-run skips finished runs and resumes killed ones (``runner.py``). The statistics
(``stats.py``), the paper's claims and their verdicts (``claims.py``), the floor of
an oracle that sees the true scene state (``oracle.py``), linear probes
(``probe.py``) and the report (``report.py``) follow.
"""

from playful.experiment.config import PRESETS, ExperimentConfig

__all__ = ["PRESETS", "ExperimentConfig", "experiment"]


def __getattr__(name: str):
    # Lazy, so that building a config (and `play --help`) does not import torch.
    if name == "experiment":
        from playful.experiment.runner import experiment

        return experiment
    raise AttributeError(f"module 'playful.experiment' has no attribute {name!r}")
