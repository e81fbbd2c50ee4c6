"""``report.md`` from ``results.json``'s dict: every figure printed here is read from it, none typed in."""

from __future__ import annotations

from playful.experiment.arms import ABLATIONS, ARMS
from playful.formatting import fixed

__all__ = ["render"]

VERDICT_MARK = {"reproduced": "**reproduced**", "not reproduced": "**not reproduced**",
                "inconclusive": "inconclusive", "not run": "not run"}
DIGITS = 4  # decimals of every MSE in report.md


def _ci(entry: dict, digits: int = DIGITS) -> str:
    if "estimate" not in entry:
        return entry.get("unavailable") or _why_missing(entry)
    if entry.get("low") is None:
        return f"{fixed(entry['estimate'], digits)} (1 seed, no CI)"
    return f"{fixed(entry['estimate'], digits)} [{fixed(entry['low'], digits)}, {fixed(entry['high'], digits)}]"


def _why_missing(entry: dict) -> str:
    reasons = {r["reason"] or r["status"] for r in entry.get("not_scored", [])}
    return "; ".join(sorted(reasons)) or "—"


def _arms(results: dict, ablation: str | None) -> list[str]:
    seen = dict.fromkeys(c["arm"] for c in results["cells"])
    return [a for a in seen if ARMS[a].ablation == ablation]


def _table(results: dict, arms: list[str], table: str = "table") -> list[str]:
    """Arms as columns, tasks as rows; an n/a cell points to its reason, written once below the table."""
    lines = ["| task | " + " | ".join(arms) + " |", "| --- |" + " --- |" * len(arms)]
    notes: list[str] = []
    for task, row in results[table].items():
        cells = []
        for arm in arms:
            text = _ci(row.get(arm, {}))
            if text.startswith("n/a"):
                notes += [text] if text not in notes else []
                text = f"n/a ({notes.index(text) + 1})"
            cells.append(text)
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return lines + ([""] + [f"({k}) {note}" for k, note in enumerate(notes, 1)] if notes else [])


def _against_bc(results: dict) -> list[str]:
    lines = ["| task | arm | arm - BC, 95 % bootstrap CI over recordings and seeds | below zero: better than BC |",
             "| --- | --- | --- | --- |"]
    for task, row in results["against_bc"].items():
        for arm, iv in row.items():
            better = "yes" if iv.get("high") is not None and iv["high"] < 0 else \
                "no, worse" if iv.get("low") is not None and iv["low"] > 0 else "undecided"
            lines.append(f"| {task} | {arm} | {_ci(iv)} | {better if 'estimate' in iv else '—'} |")
    return lines


def _claims(results: dict) -> list[str]:
    lines = ["| claim (paper) | verdict | evidence |", "| --- | --- | --- |"]
    for c in results["claims"]:
        parts = "; ".join(f"{p['task']}: {p['reason']} ({p['verdict']})" for p in c["parts"]
                          if p["verdict"] != "not run")
        evidence = f"{c['detail']}. {parts}" if parts else c["detail"]
        lines.append(f"| {c['text']} | {VERDICT_MARK[c['verdict']]} | {evidence.replace('|', '/')} |")
    return lines


def _headroom(results: dict) -> list[str]:
    lines = ["| task | oracle (true scene state) test MSE | mean action test MSE | BC train MSE | BC test MSE | "
             "BC test - train (gap) |", "| --- | --- | --- | --- | --- | --- |"]
    for task, h in results["headroom"].items():
        oracle = h["oracle"].get("unavailable") or fixed(h["oracle"].get("test_mse"), DIGITS)
        mean = fixed(h["mean_action"]["test_mse"], DIGITS)
        lines.append(f"| {task} | {oracle} | {mean} | {_ci(h.get('bc_train', {}))} | "
                     f"{_ci(h.get('bc_test', {}))} | {_ci(h.get('bc_gap', {}))} |")
    lines.append("")
    for task, h in results["headroom"].items():
        if "bc_share_of_headroom" in h:
            gap = h["bc_gap"]
            where = "lies above zero" if gap.get("low") is not None and gap["low"] > 0 else \
                "lies below zero" if gap.get("high") is not None and gap["high"] < 0 else "includes zero"
            lines.append(f"- {task}: BC from scratch is {h['bc_above_oracle']:.4f} above the oracle floor; it has "
                         f"closed {100 * h['bc_share_of_headroom']:.0f} % of the distance from the mean action "
                         f"to the floor. The CI of its test - train gap {where}.")
    return lines


def _probes(results: dict) -> list[str]:
    probes = results["diagnostics"]["probes"]
    names = list(dict.fromkeys(n for row in probes.values() for n in row))
    lines = ["| encoder (frozen) | " + " | ".join(f"{t} test MSE" for t in probes) + " |",
             "| --- |" + " --- |" * len(probes)]
    for n in names:
        cells = [probes[t].get(n, {}) for t in probes]
        lines.append(f"| {n} | " + " | ".join(c.get("unavailable") or fixed(c.get("test_mse"), DIGITS) for c in cells)
                     + " |")
    return lines


def _weights(results: dict) -> list[str]:
    lines = ["| run (seed 0) | " + " | ".join(f"conv{k}" for k in range(1, 6)) + " |", "| --- |" + " --- |" * 5]
    for key, moved in results["diagnostics"]["weight_change"].items():
        if "unavailable" in moved:
            continue
        lines.append(f"| {key} | " + " | ".join(fixed(moved.get(f"conv{k}"), 3) for k in range(1, 6)) + " |")
    return lines


def _levelled(results: dict) -> list[str]:
    """Per arm (pretraining objective or BC arm x task): the curves' relative change over the last fifth."""
    groups: dict[str, list[float]] = {}
    for key, c in results["diagnostics"].get("levelled", {}).items():
        if "change" in c:
            groups.setdefault(f"{key.rsplit('-', 2)[0]} ({c['metric']})", []).append(c["change"])
    lines = ["| runs (curve) | seeds | change of the last fifth of steps against the fifth before |",
             "| --- | --- | --- |"]
    for name, changes in groups.items():
        lines.append(f"| {name} | {len(changes)} | " + ", ".join(f"{100 * v:+.1f} %" for v in changes) + " |")
    return lines


def _not_scored(results: dict) -> list[str]:
    bad = [(k, r) for k, r in results["runs"].items() if r["status"] in ("failed", "blocked")]
    if not bad:
        return ["Every planned run finished."]
    return ["| run | status | error |", "| --- | --- | --- |"] + \
        [f"| {k} | {r['status']} | {str(r['error']).replace('|', '/')[:300]} |" for k, r in bad]


def _data(results: dict) -> list[str]:
    d = results["data"]
    lines = ["| shard set | split | frames | recordings | environments |", "| --- | --- | --- | --- | --- |"]
    for name, splits in d["sets"].items():
        for split, s in splits.items():
            lines.append(f"| {name} | {split} | {s['frames']} | {s['recordings']} | {', '.join(s['envs'])} |")
    ratio = ", ".join(f"{t}: {r:.1f}x" for t, r in d["play_to_demo_frames"].items())
    return lines + ["", f"Play train frames against each task set's train frames: {ratio}; "
                        f"play from {d['play_envs']} environments."]


def render(results: dict) -> str:
    e = results["experiment"]
    table_arms = _arms(results, None)
    out = ["# play experiment", "",
           f"Preset `{e['config']['preset']}`, {e['config']['seeds']} seed(s), on {e['device']}, "
           f"{e['train_hours']:.2f} h of training as the runs logged it ({e['hours']:.2f} h in this invocation). "
           "Test MSE of the BC policies on held-out demonstrations in environments seen in no play recording "
           "and no training demonstration, in the shards' normalised action space (lower is better); mean "
           "over seeds with its 95 % t-interval in brackets. A seed varies the training (initialisation, "
           "batch order, augmentation), never the data.", "",
           "## The paper's claims", "", *_claims(results), "",
           "## Table 1", "", *_table(results, table_arms), "",
           "The same policies on the validation split, held-out demonstrations in the training rooms (BC's "
           "validation MSE at its last step):", "", *_table(results, table_arms, "table_val"), "",
           "## Against BC", "", *_against_bc(results), "",
           "## Headroom", "",
           "The oracle regresses the action from the true scene state (objects and target in the camera frame, "
           "gripper), the floor no image model can beat; the mean action is what ignoring the image scores.", "",
           *_headroom(results), ""]
    for name in ABLATIONS:
        arms = _arms(results, name)
        if arms:
            out += [f"## Ablation: {name}", "", *_table(results, arms), ""]
            if f"ablation-{name}" in results["figures"]:
                out += [f"![{name}]({results['figures'][f'ablation-{name}']})", ""]
    out += ["## Diagnostics", "", "Linear probe: ridge regression from frozen pooled features to the action "
            "(penalty chosen on the validation split).", "", *_probes(results), "",
            "How far each run moved its conv weights, ||w_end - w_start|| / ||w_start||:", "", *_weights(results), "",
            "Whether the curves have levelled off: the pretraining loss and BC's validation MSE, mean over the last "
            "fifth of the steps against the fifth before (negative: still falling).", "", *_levelled(results), ""]
    out += [f"![{n}]({f})" for n, f in results["figures"].items() if not n.startswith("ablation")]
    out += ["", "## Runs not scored", "", *_not_scored(results), "", "## Data", "", *_data(results), "",
            "## Reproduce", "", f"    {e['command']}", "",
            f"git {e['git']}; {e['machine']}; Python {e['python']}, torch {e['torch']}.", ""]
    return "\n".join(out)
