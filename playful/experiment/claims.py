"""The paper's claims as data, and their verdicts from the arms' per-recording test MSE.

A part "A < B" (A has the lower MSE) is tested on d = A - B with ``stats.paired_bootstrap``:
the CI's high < 0 reproduces it, low > 0 contradicts it ("not reproduced"), anything else is
"inconclusive"; a part whose arms did not run is "not run". A claim combines the parts that
ran: all reproduced -> reproduced, any not reproduced -> not reproduced, else inconclusive.

    from playful.experiment.claims import evaluate_claims
    verdicts = evaluate_claims({("push", "PLAY"): ArmResult(...), ...})
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from playful.experiment.stats import Interval, paired_bootstrap, trend_bootstrap

__all__ = ["CLAIMS", "VERDICTS", "ArmResult", "Claim", "ClaimResult", "Falls", "Lower", "PartResult",
           "combine_parts", "compare", "evaluate_claim", "evaluate_claims", "part_verdict"]

VERDICTS = ("reproduced", "not reproduced", "inconclusive", "not run")
REPRODUCED, NOT_REPRODUCED, INCONCLUSIVE, NOT_RUN = VERDICTS
TASKS = ("push", "stack")


@dataclass(frozen=True, eq=False)  # eq=False: numpy arrays have no single truth value
class ArmResult:
    """One (task, arm): per-recording test MSE of each seed, and the samples per recording."""

    seeds: tuple[int, ...]
    recordings: tuple[str, ...]
    mse: np.ndarray  # (len(seeds), len(recordings))
    samples: np.ndarray  # (len(recordings),)

    def __post_init__(self) -> None:
        mse, samples = np.asarray(self.mse, dtype=float), np.asarray(self.samples, dtype=float)
        shape = (len(self.seeds), len(self.recordings))
        if mse.shape != shape or samples.shape != shape[1:]:
            raise ValueError(f"mse has shape {mse.shape} and samples {samples.shape}; expected {shape} "
                             f"and {shape[1:]} for {shape[0]} seeds and {shape[1]} recordings")
        if len(set(self.seeds)) != len(self.seeds) or len(set(self.recordings)) != len(self.recordings):
            raise ValueError(f"seeds {self.seeds} and recordings {self.recordings} must not repeat")
        if not np.all(np.isfinite(mse)):
            bad = sorted({self.seeds[i] for i in np.argwhere(~np.isfinite(mse))[:, 0]})
            raise ValueError(f"seeds {bad} have non-finite MSE; leave crashed runs out of the ArmResult")
        object.__setattr__(self, "mse", mse)
        object.__setattr__(self, "samples", samples)

    def to_json_dict(self) -> dict:
        return {"seeds": list(self.seeds), "recordings": list(self.recordings),
                "mse": self.mse.tolist(), "samples": self.samples.tolist()}


@dataclass(frozen=True)
class Lower:
    """Part "lower < higher": arm ``lower`` has the lower test MSE on ``task``."""

    task: str
    lower: str
    higher: str


@dataclass(frozen=True)
class Falls:
    """Part "MSE falls as the play fraction grows": (arm, play percent) levels on ``task``."""

    task: str
    levels: tuple[tuple[str, float], ...]
    min_levels: int = 3


@dataclass(frozen=True)
class Claim:
    id: str
    text: str
    parts: tuple[Lower | Falls, ...]


@dataclass(frozen=True)
class PartResult:
    """One part's verdict. For a ``Falls`` part, ``lower``/``higher`` are the most and least play
    arms and ``interval`` is the slope of MSE per decade of play percent."""

    task: str
    lower: str
    higher: str
    verdict: str
    interval: Interval | None
    reason: str

    def to_json_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ClaimResult:
    id: str
    text: str
    verdict: str
    detail: str
    parts: tuple[PartResult, ...]

    def to_json_dict(self) -> dict:
        return asdict(self)


def _both(lower: str, higher: str) -> tuple[Lower, ...]:
    return tuple(Lower(task, lower, higher) for task in TASKS)


_FRACTION_LEVELS = (("PLAY-F1", 1), ("PLAY-F10", 10), ("PLAY-F25", 25), ("PLAY-F50", 50), ("PLAY", 100))

CLAIMS: tuple[Claim, ...] = (
    Claim("play-vs-bc", "PLAY < BC on both tasks", _both("PLAY", "BC")),
    Claim("play-vs-instance-byol", "PLAY < instance BYOL", _both("PLAY", "instance-BYOL")),
    Claim("play-vs-ae-vae", "PLAY < AE and VAE", _both("PLAY", "AE") + _both("PLAY", "VAE")),
    Claim("play-i-vs-bc-i", "PLAY-I < BC-I", _both("PLAY-I", "BC-I")),
    Claim("layers", "3 layers < 4 < 5", _both("PLAY", "PLAY-L4") + _both("PLAY-L4", "PLAY-L5")),
    Claim("play-fraction", "MSE falls as the play fraction grows",
          tuple(Falls(task, _FRACTION_LEVELS) for task in TASKS)),
    Claim("play-vs-2x-demos", "PLAY with 1x demos < BC-I with 2x on push", (Lower("push", "PLAY", "BC-I-2x"),)),
)


def _align(arms: Sequence[ArmResult], labels: Sequence[str]):
    """The seeds all arms share (in the first arm's order), and their MSE on the same recordings.

    Returns (seeds, mse (arms, seeds, recordings), samples (recordings,)), recordings in the
    first arm's order.
    """
    first = arms[0]
    for arm, label in zip(arms[1:], labels[1:]):
        if set(arm.recordings) != set(first.recordings):
            raise ValueError(f"{labels[0]} and {label} were evaluated on different test recordings: only in "
                             f"{labels[0]}: {sorted(set(first.recordings) - set(arm.recordings))}, only in "
                             f"{label}: {sorted(set(arm.recordings) - set(first.recordings))}")
        order = [arm.recordings.index(r) for r in first.recordings]
        if not np.array_equal(arm.samples[order], first.samples):
            raise ValueError(f"{labels[0]} and {label} count different samples on the same recordings: "
                             f"{first.samples.tolist()} and {arm.samples[order].tolist()}")
    seeds = tuple(s for s in first.seeds if all(s in arm.seeds for arm in arms[1:]))
    mse = np.stack([arm.mse[np.ix_([arm.seeds.index(s) for s in seeds],
                                   [arm.recordings.index(r) for r in first.recordings])] for arm in arms])
    return seeds, mse, first.samples


def compare(a: ArmResult, b: ArmResult, *, labels: tuple[str, str] = ("a", "b"), resamples: int = 10_000,
            level: float = 0.95, seed: int = 0) -> Interval:
    """The paired difference a - b in test MSE over the seeds both have, with a bootstrap CI."""
    seeds, mse, samples = _align((a, b), labels)
    if not seeds:
        raise ValueError(f"{labels[0]} (seeds {a.seeds}) and {labels[1]} (seeds {b.seeds}) share no seed")
    return paired_bootstrap(mse[0], mse[1], weights=samples, resamples=resamples, level=level, seed=seed)


def part_verdict(interval: Interval | None) -> str:
    """The paper's direction is "below zero" (d = A - B for "A < B", or the slope)."""
    if interval is None:
        return NOT_RUN
    if interval.below_zero:
        return REPRODUCED
    if interval.above_zero:
        return NOT_REPRODUCED
    return INCONCLUSIVE


def _describe(interval: Interval, what: str, recordings: int) -> str:
    return (f"{what} = {interval.estimate:.4g}, CI [{interval.low:.4g}, {interval.high:.4g}] "
            f"over {interval.n} seed(s) x {recordings} recording(s)")


def _lower(part: Lower, results: Mapping, options: dict) -> PartResult:
    missing = [arm for arm in (part.lower, part.higher) if (part.task, arm) not in results]
    if missing:
        return PartResult(part.task, part.lower, part.higher, NOT_RUN, None,
                          f"missing arm(s) {', '.join(missing)} on {part.task}")
    a, b = results[part.task, part.lower], results[part.task, part.higher]
    if not set(a.seeds) & set(b.seeds):
        return PartResult(part.task, part.lower, part.higher, NOT_RUN, None,
                          f"{part.lower} (seeds {a.seeds}) and {part.higher} (seeds {b.seeds}) "
                          f"share no seed on {part.task}")
    labels = (f"{part.task}/{part.lower}", f"{part.task}/{part.higher}")
    interval = compare(a, b, labels=labels, **options)
    reason = _describe(interval, f"d = {part.lower} - {part.higher}", len(a.recordings))
    return PartResult(part.task, part.lower, part.higher, part_verdict(interval), interval, reason)


def _falls(part: Falls, results: Mapping, options: dict) -> PartResult:
    ran = [(arm, percent) for arm, percent in part.levels if (part.task, arm) in results]
    most, least = part.levels[-1][0], part.levels[0][0]
    missing = [arm for arm, _ in part.levels if (part.task, arm) not in results]
    if len(ran) < part.min_levels:
        return PartResult(part.task, most, least, NOT_RUN, None,
                          f"{len(ran)} of {len(part.levels)} play-fraction levels ran on {part.task}, "
                          f"{part.min_levels} needed; missing arm(s) {', '.join(missing)}")
    labels = [f"{part.task}/{arm}" for arm, _ in ran]
    seeds, mse, samples = _align([results[part.task, arm] for arm, _ in ran], labels)
    if not seeds:
        return PartResult(part.task, most, least, NOT_RUN, None,
                          f"the play-fraction arms share no seed on {part.task}")
    x = np.log10([percent for _, percent in ran])
    interval = trend_bootstrap(x, mse, weights=samples, **options)
    reason = _describe(interval, "slope of MSE per decade of play", mse.shape[2])
    reason += f" on {', '.join(arm for arm, _ in ran)}" + (f"; not run: {', '.join(missing)}" if missing else "")
    return PartResult(part.task, most, least, part_verdict(interval), interval, reason)


def _name(part: PartResult) -> str:
    return f"{part.task}: {part.lower} < {part.higher}"


def combine_parts(parts: Sequence[PartResult]) -> tuple[str, str]:
    """A claim's verdict and detail from its parts; parts that did not run are named, not counted."""
    ran = [p for p in parts if p.verdict != NOT_RUN]
    skipped = "; ".join(f"{_name(p)} not run ({p.reason})" for p in parts if p.verdict == NOT_RUN)
    if not ran:
        return NOT_RUN, skipped
    verdicts = [p.verdict for p in ran]
    if all(v == REPRODUCED for v in verdicts):
        verdict = REPRODUCED
    elif NOT_REPRODUCED in verdicts:
        verdict = NOT_REPRODUCED
    else:
        verdict = INCONCLUSIVE
    counts = ", ".join(f"{verdicts.count(v)} {v}" for v in VERDICTS[:3] if v in verdicts)
    detail = f"{len(ran)} of {len(parts)} part(s) ran: {counts}"
    return verdict, detail + (f"; {skipped}" if skipped else "")


def evaluate_claim(claim: Claim, results: Mapping[tuple[str, str], ArmResult], *, resamples: int = 10_000,
                   level: float = 0.95, seed: int = 0) -> ClaimResult:
    options = {"resamples": resamples, "level": level, "seed": seed}
    parts = tuple((_falls if isinstance(p, Falls) else _lower)(p, results, options) for p in claim.parts)
    verdict, detail = combine_parts(parts)
    return ClaimResult(claim.id, claim.text, verdict, detail, parts)


def evaluate_claims(results: Mapping[tuple[str, str], ArmResult], *, resamples: int = 10_000,
                    level: float = 0.95, seed: int = 0) -> list[ClaimResult]:
    """Every claim of ``CLAIMS`` judged on ``results``, keyed by (task, arm)."""
    return [evaluate_claim(c, results, resamples=resamples, level=level, seed=seed) for c in CLAIMS]
