"""The plan: which runs each arm needs, what they share, and folder names that follow the configuration."""

from __future__ import annotations

from pathlib import Path

import pytest

from playful.experiment import ExperimentConfig
from playful.experiment.arms import ABLATIONS, ARMS, MAIN_ARMS, arms_for
from playful.experiment.plan import make_plan

SETS = ("play", "play-f1", "play-f10", "play-f25", "play-f50", "push", "stack", "push-2x", "stack-2x")


def _plan(tmp_path: Path, arms=("BC", "PLAY", "BC-OTHER"), **options):
    config = ExperimentConfig(out=tmp_path / "exp", preset="smoke", arms=arms, ablations=(), **options)
    shards = {n: tmp_path / "exp" / "data" / "shards" / n for n in SETS}
    return config, make_plan(config, arms_for(config.arms, config.ablations), shards)


def test_one_pretraining_run_serves_both_tasks_and_bc_other_starts_from_the_other_task(tmp_path):
    _, plan = _plan(tmp_path, seeds=2)
    cells = {(c.arm, c.task, c.seed): c for c in plan.cells}
    assert cells["PLAY", "push", 0].pretrain == cells["PLAY", "stack", 0].pretrain
    assert cells["PLAY", "push", 0].pretrain != cells["PLAY", "push", 1].pretrain  # a seed is a new pretraining
    other = plan.runs[cells["BC-OTHER", "push", 1].bc]
    assert other.needs == (cells["BC", "stack", 1].bc,)
    assert other.config.init == str(plan.runs[cells["BC", "stack", 1].bc].config.out)
    keys = list(plan.runs)
    assert all(keys.index(n) < keys.index(k) for k, spec in plan.runs.items() for n in spec.needs)
    assert len(plan.runs) == 2 * (1 + 3 * 2)  # per seed: one pretraining, BC / PLAY / BC-OTHER on 2 tasks


def test_run_folders_are_named_by_their_configuration(tmp_path):
    config, plan = _plan(tmp_path)
    _, same = _plan(tmp_path)
    _, longer_bc = _plan(tmp_path, bc_steps=7)
    assert list(plan.runs) == list(same.runs)
    pre = [k for k in plan.runs if k.startswith("temporal-byol")]
    assert pre == [k for k in longer_bc.runs if k.startswith("temporal-byol")]  # BC's steps leave pretraining alone
    assert not set(k for k in plan.runs if k.startswith("bc-")) & set(longer_bc.runs)
    spec = plan.runs[pre[0]]
    assert spec.config.out == config.out / "runs" / pre[0]
    assert (spec.config.steps, spec.config.image_size, spec.config.batch_size) == (6, 64, 8)


def test_every_arm_gets_the_same_budget(tmp_path):
    _, plan = _plan(tmp_path, arms=tuple(a for a in ARMS if not ARMS[a].imagenet), imagenet=None)
    bc = {(s.config.steps, s.config.batch_size, s.config.lr, s.config.image_size)
          for s in plan.runs.values() if s.config.objective == "bc"}
    pre = {(s.config.steps, s.config.batch_size, s.config.lr, s.config.image_size)
           for s in plan.runs.values() if s.config.objective != "bc"}
    assert bc == {(6, 8, 3e-4, 64)} and pre == {(6, 8, 3e-4, 64)}


def test_arm_definitions_follow_the_paper():
    assert ARMS["PLAY-I"].pretrain == "temporal-byol" and ARMS["PLAY-I"].imagenet
    assert ARMS["PLAY-L5"].layers == 5 and ARMS["PLAY-F10"].play_set == "play-f10"
    assert ARMS["BC-I-2x"].task_set("push") == "push-2x"
    assert arms_for(("PLAY",), ("demos",)) == ("BC", "PLAY", "BC-I", "BC-2x", "BC-I-2x")
    assert set(ABLATIONS) == {"layers", "fraction", "demos"} and "BC" in MAIN_ARMS


def test_missing_data_makes_an_arm_na_with_its_reason(tmp_path):
    config = ExperimentConfig(out=tmp_path, preset="smoke", arms=("BC", "PLAY", "BC-OTHER"), ablations=("demos",),
                              tasks=("push",))
    plan = make_plan(config, arms_for(config.arms, config.ablations), {"push": tmp_path / "push"})
    reasons = {c.arm: c.unavailable for c in plan.cells}
    assert reasons["BC"] is None
    assert reasons["PLAY"] == "n/a: no play shard set (no play data)"
    assert reasons["BC-OTHER"] == "n/a: BC-OTHER needs the demonstrations of both tasks"
    assert reasons["BC-2x"] == "n/a: no push-2x shard set (no push demonstrations twice over)"


@pytest.mark.parametrize("options, message", [
    ({"preset": "huge"}, "--preset 'huge' is not valid; choose one of smoke, cpu, paper"),
    ({"arms": ("BC", "PLAYY")}, "--arms 'PLAYY': choose from BC, PLAY"),
    ({"ablations": ("depth",)}, "--ablations 'depth': choose from layers, fraction, demos"),
    ({"tasks": ("pour",)}, "--tasks 'pour': choose from push, stack"),
    ({"seeds": 0}, "--seeds must be at least 1, got 0"),
    ({"videos": "v"}, "--videos needs --test-envs"),
    ({"videos": "v", "shards": "s", "test_envs": ("x",)}, "give --videos or --shards, not both"),
])
def test_bad_options_are_refused_with_the_flag_and_the_fix(options, message):
    with pytest.raises(ValueError) as err:
        ExperimentConfig(**options)
    assert message in str(err.value)


def test_presets_hold_the_paper_regime():
    from playful.experiment.config import PRESETS

    paper, cpu = PRESETS["paper"], PRESETS["cpu"]
    assert (paper.budget.image_size, paper.budget.pretrain_steps, paper.budget.bc_steps,
            paper.budget.batch_size) == (224, 4500, 1000, 64)
    for preset in (paper, cpu):
        b = preset.benchmark
        assert len(b.play_envs) >= 15 and not set(b.test_envs) & set(b.play_envs)
        assert not set(b.test_envs) & set(b.train_envs) and set(b.train_envs) < set(b.play_envs)
    assert cpu.seeds == 3 and set(MAIN_ARMS) <= set(cpu.arms)
