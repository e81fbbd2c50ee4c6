"""The arms of Table 1 and of the ablations: what each pretrains, where BC starts, on which data.

An arm is a recipe, not a run: ``plan.py`` turns (arm, task, seed) into the runs it
needs. Every arm ends in BC on the task's demonstrations, evaluated on the same
held-out test recordings, and every weight is fine-tuned (as in the paper).

* Table 1: BC (scratch), PLAY (temporal BYOL on play), instance-BYOL, AE, VAE; with
  ``-I`` they start from ImageNet weights (PLAY-I: ImageNet, then play pretraining,
  then BC); BC-OTHER starts BC from the BC policy of the other task (push from stack,
  stack from push), trained from scratch with the same seed.
* ablation ``layers``: PLAY pretraining 4 or 5 convs instead of 3.
* ablation ``fraction``: PLAY on 1, 10, 25 or 50 % of the play train frames (the nested
  sets ``play shard --fraction`` makes); PLAY itself uses 100 %.
* ablation ``demos``: BC and BC-I on twice the demonstrations, against PLAY on 1x.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ABLATIONS", "ARMS", "FRACTIONS", "MAIN_ARMS", "Arm", "arms_for"]

FRACTIONS = (1, 10, 25, 50, 100)  # percent of the play train frames


@dataclass(frozen=True)
class Arm:
    name: str
    pretrain: str | None = None  # pretraining objective, None: BC only
    imagenet: bool = False  # the convs start from the user's ImageNet AlexNet
    layers: int = 3  # convs pretrained (and copied into BC)
    play_percent: int = 100  # share of the play train frames
    demos: int = 1  # times the task's demonstrations
    other_task: bool = False  # BC starts from the other task's BC policy
    ablation: str | None = None  # None: a Table 1 column

    @property
    def play_set(self) -> str:
        """Name of the play shard set in the data folder."""
        return "play" if self.play_percent == 100 else f"play-f{self.play_percent}"

    def task_set(self, task: str) -> str:
        return task if self.demos == 1 else f"{task}-{self.demos}x"


_TABLE = (
    Arm("BC"), Arm("PLAY", "temporal-byol"), Arm("instance-BYOL", "instance-byol"), Arm("AE", "ae"),
    Arm("VAE", "vae"), Arm("BC-I", imagenet=True), Arm("PLAY-I", "temporal-byol", imagenet=True),
    Arm("AE-I", "ae", imagenet=True), Arm("VAE-I", "vae", imagenet=True), Arm("BC-OTHER", other_task=True),
)
_ABLATION = (
    *(Arm(f"PLAY-L{k}", "temporal-byol", layers=k, ablation="layers") for k in (4, 5)),
    *(Arm(f"PLAY-F{p}", "temporal-byol", play_percent=p, ablation="fraction") for p in FRACTIONS[:-1]),
    Arm("BC-2x", demos=2, ablation="demos"), Arm("BC-I-2x", imagenet=True, demos=2, ablation="demos"),
)
ARMS: dict[str, Arm] = {a.name: a for a in (*_TABLE, *_ABLATION)}
TABLE_ARMS = tuple(a.name for a in _TABLE)
MAIN_ARMS = ("BC", "PLAY", "instance-BYOL", "AE", "VAE")
ABLATIONS = {"layers": ("PLAY-L4", "PLAY-L5"), "fraction": tuple(f"PLAY-F{p}" for p in FRACTIONS[:-1]),
             "demos": ("BC-2x", "BC-I-2x")}
# An ablation compares against these arms, which it therefore runs too.
ABLATION_NEEDS = {"layers": ("PLAY",), "fraction": ("PLAY",), "demos": ("PLAY", "BC-I")}


def arms_for(arms: tuple[str, ...], ablations: tuple[str, ...]) -> tuple[str, ...]:
    """Every arm the selection runs, in registry order: the chosen columns, the ablations' arms and what they need."""
    chosen = set(arms)
    for name in ablations:
        chosen |= set(ABLATIONS[name]) | set(ABLATION_NEEDS[name])
    if "BC" not in chosen:
        chosen.add("BC")  # every comparison is against it
    return tuple(n for n in ARMS if n in chosen)
