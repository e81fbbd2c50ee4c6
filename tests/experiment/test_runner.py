"""``play experiment`` end to end on the smoke preset: every arm, the report, reuse, resume after SIGKILL."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from playful.experiment import ExperimentConfig, experiment
from playful.experiment.arms import ARMS, TABLE_ARMS
from playful.experiment.claims import CLAIMS, VERDICTS
from playful.experiment.plan import make_plan
from playful.experiment.runner import execute

pytestmark = pytest.mark.slow


def test_smoke_scores_every_arm_of_table_1_and_the_ablations(smoke):
    config, result = smoke
    cells = result.results["cells"]
    assert {c["arm"] for c in cells} == set(ARMS)
    assert [c for c in cells if c["status"] != "ok"] == []
    for task in ("push", "stack"):
        for arm in ARMS:
            entry = result.results["table"][task][arm]
            assert entry["seeds"] == 2 and entry["low"] <= entry["estimate"] <= entry["high"]
            assert entry["estimate"] == pytest.approx(
                sum(c["test_mse"] for c in cells if c["task"] == task and c["arm"] == arm) / 2)


def test_smoke_reports_every_claim_with_a_computed_verdict(smoke):
    _, result = smoke
    claims = result.results["claims"]
    assert [c["id"] for c in claims] == [c.id for c in CLAIMS]
    assert all(c["verdict"] in VERDICTS[:3] for c in claims)  # every arm ran, so no claim is "not run"
    report = result.report.read_text()
    for claim in claims:
        assert claim["text"] in report
    assert json.loads((result.out / "results.json").read_text())["claims"] == claims


def test_smoke_reports_headroom_probes_figures_and_provenance(smoke):
    config, result = smoke
    r = result.results
    for task in ("push", "stack"):
        head = r["headroom"][task]
        assert math.isfinite(head["oracle"]["test_mse"]) and head["mean_action"]["test_mse"] > 0
        assert head["bc_gap"]["estimate"] == pytest.approx(head["bc_test"]["estimate"] - head["bc_train"]["estimate"])
        probes = r["diagnostics"]["probes"][task]
        assert {"random (3 convs)", "imagenet (3 convs)"} <= set(probes)
        assert all(math.isfinite(p["test_mse"]) for p in probes.values())
    assert all((result.out / f).stat().st_size > 1000 for f in r["figures"].values())
    assert {"curves-push", "arrows-stack", "pretraining", "ablation-layers", "ablation-fraction"} <= set(r["figures"])
    moved = [m for k, m in r["diagnostics"]["weight_change"].items() if k.startswith("temporal-byol-l3-f100-s0")]
    assert moved and all(0 < v < 1 for v in moved[0].values())
    assert r["experiment"]["git"] and r["experiment"]["device"].startswith("CPU")
    assert r["data"]["sets"]["push"]["test"]["envs"] == ["library"]


def test_a_rerun_skips_every_finished_run_and_reports_the_same_numbers(smoke):
    config, result = smoke
    again = experiment(config)
    assert {r["status"] for r in again.results["runs"].values()} == {"finished before"}
    assert again.results["table"] == result.results["table"]


def _cli(out: Path, shards: Path) -> list[str]:
    return [sys.executable, "-m", "playful.cli", "experiment", "--preset", "smoke", "--out", str(out),
            "--shards", str(shards), "--arms", "BC,PLAY", "--ablations", "", "--tasks", "push", "-q"]


def test_sigkill_then_rerun_finishes_with_the_numbers_of_an_unbroken_run(smoke, tmp_path):
    config, _ = smoke
    shards = config.out / "data" / "shards"
    unbroken = experiment(ExperimentConfig(out=tmp_path / "unbroken", preset="smoke", shards=shards,
                                           arms=("BC", "PLAY"), ablations=(), tasks=("push",)))
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cli(out, shards), start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob("runs/*/checkpoint.pt")):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert list(out.glob("runs/*/checkpoint.pt")) and not (out / "report.md").exists()
    subprocess.run(_cli(out, shards), check=True, timeout=300)
    results = json.loads((out / "results.json").read_text())
    cells = {(c["arm"], c["seed"]): c["test_mse"] for c in results["cells"]}
    assert cells == {(c["arm"], c["seed"]): c["test_mse"] for c in unbroken.results["cells"]}


def test_without_imagenet_weights_the_i_arms_are_na_and_say_why(smoke):
    config, _ = smoke
    no_file = ExperimentConfig(out=config.out, preset="smoke", arms=TABLE_ARMS, ablations=())
    plan = make_plan(no_file, TABLE_ARMS, {n: config.out / "data" / "shards" / n for n in ("play", "push", "stack")})
    reasons = {c.arm: c.unavailable for c in plan.cells}
    assert reasons["BC-I"] == reasons["PLAY-I"] == \
        "n/a: no ImageNet weights given (--imagenet PATH, a torchvision AlexNet state dict)"
    assert reasons["PLAY"] is None and reasons["BC-OTHER"] is None


def test_a_failed_run_is_reported_and_its_dependents_blocked(smoke, tmp_path):
    config, _ = smoke
    shards = {n: config.out / "data" / "shards" / n for n in ("push", "stack")}
    shards["play"] = tmp_path / "no-such-play-set"  # pretraining on it fails; BC from scratch still runs
    cfg = ExperimentConfig(out=tmp_path / "broken", preset="smoke", arms=("BC", "PLAY"), ablations=(),
                           tasks=("push",), seeds=1)
    plan = make_plan(cfg, ("BC", "PLAY"), shards)
    outcomes = execute(plan, lambda e: None)
    status = {k.rsplit("-", 1)[0]: o.status for k, o in outcomes.items()}
    assert status == {"temporal-byol-l3-f100-s0": "failed", "bc-bc-push-s0": "trained", "bc-play-push-s0": "blocked"}
    failed = next(o for o in outcomes.values() if o.status == "failed")
    assert "no-such-play-set" in failed.error
    assert json.loads((plan.runs[failed.key].config.out / "error.json").read_text())["error"] == failed.error
