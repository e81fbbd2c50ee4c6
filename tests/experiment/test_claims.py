"""Claim verdicts on constructed arms whose answer is known: each outcome, combination, missing arms, pairing."""

from __future__ import annotations

import numpy as np
import pytest

from playful.experiment import claims
from playful.experiment.claims import (CLAIMS, VERDICTS, ArmResult, PartResult, combine_parts, compare,
                                       evaluate_claims)
from playful.experiment.stats import Interval

RECORDINGS = tuple(f"rec{i:02d}" for i in range(12))
SAMPLES = np.arange(10.0, 22.0)
BASE = np.random.default_rng(0).uniform(0.05, 0.2, size=(3, 12))  # (seeds, recordings) MSE of the reference
# differences symmetric about exactly 0, so their CI straddles it
SYMMETRIC = np.concatenate([n := np.random.default_rng(1).normal(0, 0.01, size=(3, 6)), -n], axis=1)


def arm(shift=0.0, *, seeds=(0, 1, 2), noise=0.0, recordings=RECORDINGS, samples=SAMPLES) -> ArmResult:
    """BASE's seeds (by index) plus a shift; ``noise`` is an array or a scale of small jitter."""
    extra = noise if isinstance(noise, np.ndarray) else np.random.default_rng(len(seeds)).normal(0, noise, (3, 12))
    mse = (BASE + shift + extra)[list(seeds)][:, : len(recordings)]
    return ArmResult(tuple(seeds), tuple(recordings), mse, np.asarray(samples)[: len(recordings)])


def by_id(results, claim_id):
    return next(r for r in results if r.id == claim_id)


def run(results, claim_id, **kw):
    return by_id(evaluate_claims(results, resamples=2000, **kw), claim_id)


# ---------------------------------------------------------------- parts


@pytest.mark.parametrize(("bc", "verdict"), [
    (arm(0.01, noise=0.001), "reproduced"),
    (arm(-0.01, noise=0.001), "not reproduced"),
    (arm(noise=SYMMETRIC), "inconclusive"),
])
def test_each_part_outcome(bc, verdict):
    results = {(t, "PLAY"): arm() for t in ("push", "stack")} | {(t, "BC"): bc for t in ("push", "stack")}
    claim = run(results, "play-vs-bc")
    assert claim.verdict == verdict
    assert [p.verdict for p in claim.parts] == [verdict, verdict]
    assert [(p.task, p.lower, p.higher) for p in claim.parts] == [("push", "PLAY", "BC"), ("stack", "PLAY", "BC")]


def test_part_interval_is_the_weighted_paired_difference():
    results = {("push", "PLAY"): arm(), ("push", "BC"): arm(0.01, noise=0.001)}
    part = run(results, "play-vs-bc").parts[0]
    d = results["push", "PLAY"].mse - results["push", "BC"].mse
    assert part.interval.estimate == pytest.approx(float((d * SAMPLES).sum() / (3 * SAMPLES.sum())), rel=1e-12)
    assert part.interval.n == 3
    assert "d = PLAY - BC" in part.reason


def test_missing_arm_is_not_run_naming_it():
    claim = run({("push", "PLAY"): arm(), ("stack", "PLAY"): arm()}, "play-vs-bc")
    assert claim.verdict == "not run"
    assert all(p.verdict == "not run" and p.interval is None for p in claim.parts)
    assert claim.parts[0].reason == "missing arm(s) BC on push"
    assert claim.parts[1].reason == "missing arm(s) BC on stack"
    assert "BC on push" in claim.detail and "BC on stack" in claim.detail


def test_nothing_ran_everything_not_run():
    out = evaluate_claims({}, resamples=100)
    assert [c.id for c in out] == [c.id for c in CLAIMS]
    assert all(c.verdict == "not run" for c in out)


def test_partially_run_claim_combines_the_parts_that_ran():
    results = {("push", "PLAY"): arm(), ("push", "BC"): arm(0.01, noise=0.001)}  # stack never ran
    claim = run(results, "play-vs-bc")
    assert claim.verdict == "reproduced"
    assert [p.verdict for p in claim.parts] == ["reproduced", "not run"]
    assert claim.detail.startswith("1 of 2 part(s) ran: 1 reproduced")
    assert "stack: PLAY < BC not run" in claim.detail


def test_ae_and_vae_claim_has_four_parts():
    results = {(t, a): arm(0.0 if a == "PLAY" else 0.01, noise=0.001)
               for t in ("push", "stack") for a in ("PLAY", "AE", "VAE")}
    results["stack", "VAE"] = arm(-0.01, noise=0.001)
    claim = run(results, "play-vs-ae-vae")
    assert [p.verdict for p in claim.parts] == ["reproduced"] * 3 + ["not reproduced"]
    assert claim.verdict == "not reproduced"


def test_layers_chain_and_2x_demos():
    results = {("push", "PLAY"): arm(), ("push", "PLAY-L4"): arm(0.01, noise=0.001),
               ("push", "PLAY-L5"): arm(0.02, noise=0.002), ("push", "BC-I-2x"): arm(noise=SYMMETRIC)}
    layers = run(results, "layers")
    assert [(p.task, p.lower, p.higher, p.verdict) for p in layers.parts] == [
        ("push", "PLAY", "PLAY-L4", "reproduced"), ("stack", "PLAY", "PLAY-L4", "not run"),
        ("push", "PLAY-L4", "PLAY-L5", "reproduced"), ("stack", "PLAY-L4", "PLAY-L5", "not run")]
    assert layers.verdict == "reproduced"
    demos = run(results, "play-vs-2x-demos")
    assert [(p.task, p.higher) for p in demos.parts] == [("push", "BC-I-2x")]
    assert demos.verdict == "inconclusive"


# ---------------------------------------------------------------- combination


def part(verdict: str) -> PartResult:
    return PartResult("push", "A", "B", verdict, None if verdict == "not run" else Interval(0, -1, 1, 3), "why")


@pytest.mark.parametrize(("verdicts", "expected"), [
    (("reproduced", "reproduced"), "reproduced"),
    (("reproduced", "inconclusive"), "inconclusive"),
    (("reproduced", "not reproduced", "inconclusive"), "not reproduced"),
    (("inconclusive", "not run"), "inconclusive"),
    (("reproduced", "not run"), "reproduced"),
    (("not run", "not run"), "not run"),
])
def test_combination_rules(verdicts, expected):
    verdict, detail = combine_parts([part(v) for v in verdicts])
    assert verdict == expected
    assert ("not run (why)" in detail) == ("not run" in verdicts)


def test_part_verdict_follows_the_interval():
    assert claims.part_verdict(Interval(-1, -2, -0.1, 3)) == "reproduced"
    assert claims.part_verdict(Interval(1, 0.1, 2, 3)) == "not reproduced"
    assert claims.part_verdict(Interval(0, -1, 1, 3)) == "inconclusive"
    assert claims.part_verdict(Interval(0, -1, 0.0, 3)) == "inconclusive"  # touching zero is not excluding it
    assert claims.part_verdict(Interval(0, None, None, 1)) == "inconclusive"
    assert claims.part_verdict(None) == "not run"


# ---------------------------------------------------------------- play fraction trend


FRACTION_ARMS = (("PLAY-F1", 1), ("PLAY-F10", 10), ("PLAY-F25", 25), ("PLAY-F50", 50), ("PLAY", 100))


def fraction_results(slope: float, present=tuple(a for a, _ in FRACTION_ARMS)):
    return {("push", a): arm(slope * np.log10(p), noise=0.001) for a, p in FRACTION_ARMS if a in present}


@pytest.mark.parametrize(("slope", "verdict"), [(-0.02, "reproduced"), (0.02, "not reproduced")])
def test_fraction_trend(slope, verdict):
    claim = run(fraction_results(slope), "play-fraction")
    push, stack = claim.parts
    assert push.verdict == verdict and stack.verdict == "not run"
    assert push.interval.estimate == pytest.approx(slope, abs=0.002)
    assert (push.lower, push.higher) == ("PLAY", "PLAY-F1")
    assert claim.verdict == verdict


def test_flat_fraction_trend_is_inconclusive():
    flip = np.where(np.arange(5) % 2, 1.0, -1.0)  # levels alternate +-noise: no trend, some scatter
    results = {("push", a): arm(noise=flip[i] * SYMMETRIC) for i, (a, _) in enumerate(FRACTION_ARMS)}
    part = run(results, "play-fraction").parts[0]
    assert part.verdict == "inconclusive" and part.interval.low < 0 < part.interval.high
    same = run({("push", a): arm(noise=SYMMETRIC) for a, _ in FRACTION_ARMS}, "play-fraction").parts[0]
    assert same.interval.estimate == 0.0 and same.verdict == "inconclusive"  # no rounding-noise trend


def test_fraction_trend_needs_three_levels():
    three = run(fraction_results(-0.02, ("PLAY-F1", "PLAY-F25", "PLAY")), "play-fraction").parts[0]
    assert three.verdict == "reproduced"
    assert "not run: PLAY-F10, PLAY-F50" in three.reason
    two = run(fraction_results(-0.02, ("PLAY-F1", "PLAY")), "play-fraction").parts[0]
    assert two.verdict == "not run" and two.interval is None
    assert "2 of 5" in two.reason and "PLAY-F10, PLAY-F25, PLAY-F50" in two.reason


# ---------------------------------------------------------------- pairing


def test_pairs_on_the_seed_intersection_in_order():
    a = arm(seeds=(2, 0, 1))
    b = ArmResult((1, 2, 5), RECORDINGS, np.stack([BASE[1] + 0.01, BASE[2] + 0.03, BASE[0] + 9]), SAMPLES)
    ci = compare(a, b, resamples=500)
    assert ci.n == 2  # seeds 2 and 1; seed 5 and seed 0 have no partner
    assert ci.estimate == pytest.approx(-0.02, rel=1e-9)


def test_recordings_are_matched_by_name():
    a = arm(0.0)
    order = list(reversed(range(12)))
    b = ArmResult(a.seeds, tuple(RECORDINGS[i] for i in order), (BASE + 0.01)[:, order], SAMPLES[order])
    ci = compare(a, b, resamples=500)
    assert ci.estimate == pytest.approx(-0.01, rel=1e-9) and ci.below_zero


def test_mismatched_recordings_raise_naming_the_arms():
    results = {("push", "PLAY"): arm(), ("push", "BC"): arm(recordings=RECORDINGS[:11])}
    with pytest.raises(ValueError, match=r"push/PLAY and push/BC .*rec11"):
        evaluate_claims(results, resamples=100)
    with pytest.raises(ValueError, match="different samples"):
        compare(arm(), arm(samples=SAMPLES + 1), labels=("PLAY", "BC"))


def test_no_common_seed():
    results = {("push", "PLAY"): arm(seeds=(0,)), ("push", "BC"): arm(seeds=(1, 2))}
    part = run(results, "play-vs-bc").parts[0]
    assert part.verdict == "not run" and "share no seed" in part.reason
    with pytest.raises(ValueError, match="share no seed"):
        compare(results["push", "PLAY"], results["push", "BC"])


def test_arm_result_checks_itself():
    with pytest.raises(ValueError, match="shape"):
        ArmResult((0, 1), RECORDINGS, BASE, SAMPLES)
    with pytest.raises(ValueError, match=r"seeds \[1\] have non-finite"):
        ArmResult((0, 1, 2), RECORDINGS, np.where(np.arange(3)[:, None] == 1, np.nan, BASE), SAMPLES)
    with pytest.raises(ValueError, match="repeat"):
        ArmResult((0, 0, 2), RECORDINGS, BASE, SAMPLES)


# ---------------------------------------------------------------- the claims as data


def test_claims_table():
    assert VERDICTS == ("reproduced", "not reproduced", "inconclusive", "not run")
    assert [len(c.parts) for c in CLAIMS] == [2, 2, 4, 2, 4, 2, 1]
    assert len({c.id for c in CLAIMS}) == len(CLAIMS)


def test_claims_name_only_known_arms():
    arms = pytest.importorskip("playful.experiment.arms")
    named = {a for c in CLAIMS for p in c.parts
             for a in ((p.lower, p.higher) if isinstance(p, claims.Lower) else (n for n, _ in p.levels))}
    assert named <= set(arms.ARMS)


def test_results_serialise():
    import json
    results = {("push", "PLAY"): arm(), ("push", "BC"): arm(0.01, noise=0.001)}
    out = evaluate_claims(results, resamples=200)
    text = json.dumps([c.to_json_dict() for c in out])
    first = json.loads(text)[0]
    assert first["verdict"] == "reproduced" and first["parts"][0]["interval"]["n"] == 3
    assert first["parts"][1]["interval"] is None
    assert json.loads(json.dumps(results["push", "PLAY"].to_json_dict()))["recordings"] == list(RECORDINGS)
