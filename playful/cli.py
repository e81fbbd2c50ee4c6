"""The ``play`` command line: thin Typer commands over the Python API, same parameter names."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn

import typer
from rich.console import Console, ConsoleDimensions
from rich.markup import escape
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeElapsedColumn,
                           TimeRemainingColumn)
from rich.table import Table
from rich.text import Text
from typer.core import TyperGroup

from playful import __version__
from playful.demo_config import METHODS, PLAY_ENVS, TRAIN_ENVS, DemoConfig
from playful.experiment.arms import TABLE_ARMS
from playful.experiment.config import PRESETS, ExperimentConfig
from playful.formatting import byte_size, comma_list, fixed
from playful.ingest.config import IngestConfig
from playful.shards.config import ShardConfig
from playful.synth.config import SynthConfig, parse_size
from playful.train.config import EvalConfig, TrainConfig

# The dataclasses' fields are the flags' defaults: every option with a default is made by _option or
# _argument, which read it from the config (tests/test_cli.py checks each one against its field).


def _default(config: type, name: str) -> Any:
    """A config field's default: the dataclass is the one source of every default."""
    return config.__dataclass_fields__[name].default


def _from_field(make: Callable[..., Any], config: type, name: str, *flags: str,
                show: Callable[[Any], Any] | None = None, **kwargs: Any) -> Any:
    default = _default(config, name)
    info = make(default if show is None else show(default), *flags, **kwargs)
    info.config_field = (config, name)  # where the default came from, for the test that walks every command
    return info


def _option(config: type, name: str, *flags: str, show: Callable[[Any], Any] | None = None, **kwargs: Any) -> Any:
    """``typer.Option`` with ``config``'s field ``name`` as its default, spelt by ``show`` where the flag takes
    another form than the field (a tuple as 'a,b'); ``flags`` and ``kwargs`` go to Typer."""
    return _from_field(typer.Option, config, name, *flags, show=show, **kwargs)


def _argument(config: type, name: str, **kwargs: Any) -> Any:
    """``typer.Argument`` with ``config``'s field ``name`` as its default."""
    return _from_field(typer.Argument, config, name, **kwargs)


def _names(text: str | None) -> tuple[str, ...] | None:
    """A comma-separated flag as a tuple ('a, b,' -> ('a', 'b')), the inverse of ``formatting.comma_list``."""
    return None if text is None else tuple(v.strip() for v in text.split(",") if v.strip())


def _wxh(size: tuple[int, int]) -> str:
    """(320, 240) -> '320x240', as ``--size`` takes it (``parse_size`` reads it back)."""
    return "x".join(str(v) for v in size)


UNWRAPPED = 100_000  # columns of a console that is not a terminal: long enough that nothing wraps


class _Console(Console):
    """rich's console, but one that wraps lines only on a terminal.

    rich wraps at the terminal's width, and at 80 columns when stderr is a file or a pipe, which
    breaks errors and summary rows in logs mid-sentence. Tables are only as wide as their cells, so
    an unbounded width changes nothing else.
    """

    @property
    def size(self) -> ConsoleDimensions:
        size = super().size
        isatty = getattr(self.file, "isatty", None)
        return size if isatty is not None and isatty() else ConsoleDimensions(UNWRAPPED, size.height)


class _Group(TyperGroup):
    """Typer's group, printing click's one-line ``Error: ...`` when stderr is not a terminal.

    Typer draws usage errors in a panel as wide as the terminal, or 80 columns for a file or a pipe,
    and wraps the message inside it; click's plain text never wraps. Help looks the same either way.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.help_markup = self.rich_markup_mode

    @contextlib.contextmanager
    def _markup(self, mode: Any) -> Iterator[None]:
        saved, self.rich_markup_mode = self.rich_markup_mode, mode
        try:
            yield
        finally:
            self.rich_markup_mode = saved

    def main(self, *args: Any, **kwargs: Any) -> Any:
        # main hands its markup mode to the error handler once, at the start
        with self._markup(self.help_markup if sys.stderr.isatty() else None):
            return super().main(*args, **kwargs)

    def format_help(self, ctx: Any, formatter: Any) -> None:
        with self._markup(self.help_markup):
            super().format_help(ctx, formatter)


app = typer.Typer(
    cls=_Group,
    help="playful: turn play videos into pose-labelled training data, train representations and policies on it, "
         "and make a synthetic GoPro world to test it all on.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = _Console(stderr=True)


def _print_summary(table: Table) -> None:
    """``table`` with its title on a line of its own, which never wraps: a title names a path, and inside the
    table rich would wrap it at the table's width."""
    title, table.title = table.title, None
    console.print(title, style="table.title", soft_wrap=True)
    console.print(table)


def fail(message: str, code: int = 2) -> NoReturn:
    console.print(f"[bold red]error:[/] {message}", soft_wrap=True)
    raise typer.Exit(code)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"playful {__version__}")
        raise typer.Exit()


@app.callback()
def main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                      help="Print the version and exit.")) -> None:
    """playful: play videos -> frame catalog -> WebDataset shards -> representations."""


@app.command()
def synth(
    out: Path = typer.Argument(..., help="Output folder; recordings go to OUT/<env>/GX01NNNN.MP4."),
    kind: str = _option(SynthConfig, "kind",
                        help="What is recorded: play (undirected), push or stack (expert demonstrations)."),
    recordings: int = _option(SynthConfig, "recordings", min=1, help="Number of recordings to make."),
    seconds: float = _option(SynthConfig, "seconds", help="Length of a play recording in seconds; for push/stack "
                             "the upper bound of a demonstration."),
    fps: float = _option(SynthConfig, "fps", help="Video frame rate in frames/s (e.g. 29.97)."),
    size: str = _option(SynthConfig, "size", show=_wxh, help="Frame size WIDTHxHEIGHT in pixels; both even."),
    codec: str = _option(SynthConfig, "codec", help="Video codec: h264 or hevc."),
    env: str = _option(SynthConfig, "env", show=comma_list,
                       help="Environment name(s), comma-separated; recordings cycle through them."),
    seed: int = _option(SynthConfig, "seed",
                        help="Random seed; the same seed gives identical trajectories and pixels."),
    chapter_seconds: float = _option(SynthConfig, "chapter_seconds", help="Split recordings into GoPro chapters "
                                     "(GX01, GX02, ...) of this many seconds. Default: no split."),
    fisheye: bool = _option(SynthConfig, "fisheye",
                            help="Render with a fisheye lens (cv2.fisheye model) instead of a pinhole."),
    hfov: float = _option(SynthConfig, "hfov", help="Horizontal field of view in degrees."),
    imu_rate: float = _option(SynthConfig, "imu_rate", help="ACCL and GYRO sample rate in Hz."),
    workers: int = _option(SynthConfig, "workers", help="Worker processes; 0 means one per CPU core."),
    overwrite: bool = _option(SynthConfig, "overwrite",
                              help="Replace a synth run with other options already in OUT."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
) -> None:
    """Make synthetic GoPro recordings with exact ground truth (poses, IMU, gripper)."""
    from playful.synth import synth as run_synth
    from playful.synth.generate import prepare_output

    try:
        config = SynthConfig(out=out, kind=kind, recordings=recordings, seconds=seconds, fps=fps,
                             size=parse_size(size), codec=codec, env=_names(env), seed=seed,
                             chapter_seconds=chapter_seconds, fisheye=fisheye, hfov=hfov,
                             imu_rate=imu_rate, workers=workers, overwrite=overwrite)
        prepare_output(config)  # before the progress bar: a bad OUT is reported alone
        with _progress(quiet) as progress:
            task = progress.add_task("synth", total=recordings)
            summary = run_synth(config, on_recording=lambda r: progress.advance(task))
    except ValueError as err:
        fail(str(err))
    if not quiet:
        table = Table(title=f"play synth -> {summary.out}")
        for col in ("recordings", "frames", "video s", "wall s", "frames/s"):
            table.add_column(col, justify="right")
        video_s = sum(r.seconds for r in summary.recordings)
        table.add_row(str(len(summary.recordings)), str(summary.frames), f"{video_s:.1f}",
                      f"{summary.seconds:.1f}", f"{summary.frames_per_second:.1f}")
        _print_summary(table)


@app.command()
def ingest(
    videos: Path = typer.Argument(..., help="Folder of recordings (searched recursively) or one video file."),
    out: Path = _option(IngestConfig, "out", help="Catalog folder to write (see FORMAT.md)."),
    fps: float = _option(IngestConfig, "fps",
                         help="Kept frames per second of video: the first frame at or after each 1/fps step."),
    size: int = _option(IngestConfig, "size",
                        help="Short side of the stored JPEGs in pixels; aspect kept, never upscaled."),
    poses: str = _option(IngestConfig, "poses", help="Pose source: auto (sidecar if present, else vo), sidecar, "
                         "vo (visual odometry from the video, IMU-aided when the gpmd track has CORI/GYRO), none."),
    calib: Path = _option(IngestConfig, "calib", help="Camera calibration JSON for vo: OpenCV pinhole/fisheye or a "
                          "gyroflow lens profile. Default: <stem>.intrinsics.json next to the video, else an "
                          "approximate GoPro Wide lens for a GoPro video (one with a gpmd track) or a 26 "
                          "mm-equivalent pinhole for any other (with a warning)."),
    mask: str = _option(IngestConfig, "mask", show=comma_list, help="Region vo ignores (the reacher-grabber), as "
                        "fractions x0,y0,x1,y1 of the frame; 'none' to track everywhere."),
    vo_fps: float = _option(IngestConfig, "vo_fps", help="Highest rate vo tracks at (capped by the video's rate). "
                            "Default: 15 with IMU rotations, 10 without. Kept frames are always tracked; frames in "
                            "between only where following points from one kept frame to the next is hard (always "
                            "without IMU)."),
    vo_size: int = _option(IngestConfig, "vo_size", help="Short side of vo's grayscale tracking image, pixels."),
    vo_imu: bool = _option(IngestConfig, "vo_imu", "--vo-imu/--no-vo-imu", help="vo takes rotations from the gpmd "
                           "track (CORI, else GYRO) when the video has one; --no-vo-imu solves rotation from the "
                           "images alone."),
    action_norm: str = _option(IngestConfig, "action_norm", help="Action normalisation: run-max (divide each "
                               "recording by a robust maximum step: the 98th percentile), unit (directions), none."),
    task: str = _option(IngestConfig, "task", help="Task tag of these recordings, e.g. play, push, stack."),
    env: str = _option(IngestConfig, "env",
                       help="Environment tag. Default: each recording's parent folder name."),
    workers: int = _option(IngestConfig, "workers", help="Worker processes; 0 means one per CPU core."),
    decode_threads: int = _option(IngestConfig, "decode_threads",
                                  help="Decoder threads per worker; 0 shares the cores among the workers."),
    overwrite: bool = _option(IngestConfig, "overwrite", help="Re-ingest recordings already in the catalog, or "
                              "rebuild a catalog made with other settings."),
    wait: bool = _option(IngestConfig, "wait", "--wait/--no-wait", help="When another play ingest is writing OUT, "
                         "wait for it to finish; --no-wait exits 2 instead, naming its pid."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
) -> None:
    """Decode videos into a pose-labelled Parquet frame catalog (resumable; bad files are reported, not fatal)."""
    from contextlib import ExitStack

    from playful.ingest.lock import describe_holder
    from playful.ingest.runner import find_recordings, no_videos_message, plan_ingest, run_plan, writing

    def waiting(holder: int | None) -> None:
        console.print(f"catalog {escape(str(out))} is being written by {describe_holder(holder)}; waiting for it "
                      "to finish (Ctrl-C to stop, --no-wait to exit instead)", soft_wrap=True)

    try:
        config = IngestConfig(videos=videos, out=out, fps=fps, size=size, poses=poses, action_norm=action_norm,
                              task=task, env=env, workers=workers, decode_threads=decode_threads,
                              overwrite=overwrite, calib=calib, mask=mask, vo_fps=vo_fps, vo_size=vo_size,
                              vo_imu=vo_imu, wait=wait)
        recordings = find_recordings(config)
    except ValueError as err:
        fail(str(err))
    if not recordings:
        console.print(f"[yellow]warning:[/] {escape(no_videos_message(config.videos))}", soft_wrap=True)
        raise typer.Exit(1)
    with ExitStack() as held:  # the catalog's lock, from planning to the last row
        try:
            held.enter_context(writing(config, on_wait=waiting))
            plan = plan_ingest(config, recordings)
        except ValueError as err:
            fail(str(err))
        with _progress(quiet, frames=True) as progress:
            n = len(plan.todo)
            bar = progress.add_task(f"ingest {n} recording{'s' if n != 1 else ''}", total=max(1, plan.estimated_frames))
            summary = run_plan(plan, on_frames=lambda n: progress.advance(bar, n))
    if not quiet:
        _ingest_summary(summary)
    if summary.failed:
        raise typer.Exit(1)


def _ingest_summary(summary) -> None:
    table = Table(title=f"play ingest -> {summary.out}")
    for col in ("ok", "failed", "skipped (done before)", "frames", "wall s", "frames/s"):
        table.add_column(col, justify="right")
    rate = summary.frames / summary.seconds if summary.seconds > 0 else 0.0
    table.add_row(str(summary.ok), str(len(summary.failed)), str(summary.skipped), str(summary.frames),
                  f"{summary.seconds:.1f}", f"{rate:.1f}")
    _print_summary(table)
    for line in _pose_lines(summary.rows):
        console.print(line, soft_wrap=True)
    for row in summary.failed:
        console.print(f"[red]failed[/] {escape(row.name)}: {escape(str(row.error))}", soft_wrap=True)


FEW_POSES = 0.8  # a recording with fewer of its frames posed than this is named in the summary


def _pose_lines(rows) -> list[str]:
    """Pose coverage per source ('vo+imu: 3 recordings, 610 of 612 frames posed (99.7 %)'), then
    each recording with few posed frames: its actions have gaps that pairs cannot span."""
    ok = [r for r in rows if r.ok]
    lines = []
    for source in sorted({r.pose_source for r in ok}):
        group = [r for r in ok if r.pose_source == source]
        kept, posed = sum(r.frames_kept for r in group), sum(r.poses_valid for r in group)
        n = f"{len(group)} recording{'s' if len(group) != 1 else ''}"
        if source == "none":
            lines.append(f"poses none: {n}, {kept} frames without poses")
            continue
        lines.append(f"poses {source}: {n}, {posed} of {kept} frames posed"
                     f" ({100 * posed / max(kept, 1):.1f} %)")
    for r in ok:
        if r.pose_source != "none" and r.poses_valid < FEW_POSES * r.frames_kept:
            lines.append(f"[yellow]few poses[/] {escape(r.name)}: {r.poses_valid} of {r.frames_kept} frames"
                         f" posed ({r.pose_source})")
    for r in ok:
        for warning in r.warnings:
            lines.append(f"[yellow]warning[/] {escape(str(warning))}")
    return lines


@app.command()
def shard(
    catalog: Path = _argument(ShardConfig, "catalog", help="Catalog folder written by play ingest."),
    out: Path = _option(ShardConfig, "out",
                        help="Shard folder to write: tars, index.parquet, manifest.json, README.md."),
    fraction: float = _option(ShardConfig, "fraction", help="Share of the train split's frames to pack, 0 < f <= 1, "
                              "by segments; nested across fractions."),
    offset: int = _option(ShardConfig, "offset",
                          help="Pair offset in kept frames: frame t is paired with t + offset."),
    val: float = _option(ShardConfig, "val", help="Share of recordings held out for validation."),
    test: float = _option(ShardConfig, "test", help="Share of recordings held out for test (or use --test-envs)."),
    test_envs: str = _option(ShardConfig, "test_envs", show=comma_list, help="Comma-separated environments that "
                             "form the test split (unseen environments)."),
    task: str = _option(ShardConfig, "task", help="Which task's recordings to pack, e.g. play or push."),
    seed: int = _option(ShardConfig, "seed", help="Seed of the split and fraction choice."),
    segment_frames: int = _option(ShardConfig, "segment_frames",
                                  help="Frames per contiguous segment that --fraction picks."),
    shard_size: str = _option(ShardConfig, "shard_size", show=byte_size, help="Largest tar size, e.g. 256MB or 1GB."),
    license: str = _option(ShardConfig, "license", help="License written into the dataset card."),
    overwrite: bool = _option(ShardConfig, "overwrite", help="Replace a shard set made with other options."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress or summary."),
) -> None:
    """Pack a catalog into WebDataset shards with (t, t+offset) pairs, splits, an index, a manifest and a card."""
    from playful.shards.build import shard as run_shard

    try:
        config = ShardConfig(catalog=catalog, out=out, fraction=fraction, offset=offset, val=val, test=test,
                             test_envs=_names(test_envs), task=task, seed=seed, segment_frames=segment_frames,
                             shard_size=shard_size, license=license, overwrite=overwrite)
        with _progress(quiet) as progress:
            bar = progress.add_task("shards written", total=None)
            summary = run_shard(config, on_shard=lambda info: progress.advance(bar))
    except (ValueError, OSError) as err:
        fail(str(err))
    if quiet:
        return
    table = Table(title=f"play shard -> {summary.out}" + (" (up to date)" if summary.up_to_date else ""))
    for col in ("split", "shards", "samples", "context", "pairs", "recordings", "MB"):
        table.add_column(col, justify="right")
    for split, s in summary.splits.items():
        table.add_row(split, str(s.shards), str(s.samples), str(s.context_samples), str(s.pairs),
                      str(s.recordings), f"{s.bytes / 1e6:.1f}")
    _print_summary(table)


VERIFY_HELP = ("Check a shard set against all its manifest promises: checksums of the tars, index and wids indexes, "
               "tar structure, keys, whole JPEGs, JSON schema, finite numbers, counts, per-recording samples, action "
               "statistics, pairs, stray files. Exit 1 on any problem.")


@app.command(help=VERIFY_HELP)
def verify(
    shards: Path = _argument(ShardConfig, "out", help="Shard folder written by play shard."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON on stdout: ok, counts, and each "
                                 "problem's file, key, message and fix."),
) -> None:
    import json

    from playful.shards.verify import verify as run_verify

    report = run_verify(shards)
    if as_json:
        typer.echo(json.dumps(report.as_dict(), indent=2))
    else:
        for problem in report.problems:
            console.print(f"[red]problem[/] {escape(str(problem))}", soft_wrap=True)
        for fix in dict.fromkeys(p.fix for p in report.problems if p.fix):  # each distinct fix once
            console.print(f"[yellow]fix[/] {escape(fix)}", soft_wrap=True)
        console.print(f"{report.shards} shards, {report.samples} samples, {report.pairs} pairs: "
                      + ("[green]ok[/]" if report.ok else f"[red]{len(report.problems)} problems[/]"))
    if not report.ok:
        raise typer.Exit(1)


@app.command()
def inspect(
    path: Path = typer.Argument(..., help="A catalog folder (play ingest) or a shard folder (play shard)."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Summarise a catalog or a shard set: recordings, envs, frames, splits, sizes, action statistics."""
    import json

    from playful.shards.inspect import inspect_path, summary_lines

    try:
        summary = inspect_path(path)
    except (ValueError, OSError) as err:
        fail(str(err))
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
    else:
        for line in summary_lines(summary):
            typer.echo(line)


@app.command()
def train(
    shards: Path = _argument(TrainConfig, "shards", help="Shard folder written by play shard."),
    objective: str = _option(TrainConfig, "objective", help="temporal-byol (PLAY), instance-byol, ae, vae "
                             "(pretraining) or bc (behaviour cloning)."),
    out: Path = _option(TrainConfig, "out", help="Run folder. Default: runs/<objective>."),
    steps: int = _option(TrainConfig, "steps",
                         help="Optimizer steps. Default: 4500 for pretraining, 1000 for bc (the paper's)."),
    batch_size: int = _option(TrainConfig, "batch_size",
                              help="Samples per step and rank (pairs for temporal-byol)."),
    lr: float = _option(TrainConfig, "lr",
                        help="Peak AdamW learning rate (linear warm-up, then cosine decay to 0)."),
    weight_decay: float = _option(TrainConfig, "weight_decay", help="AdamW weight decay."),
    warmup_steps: int = _option(TrainConfig, "warmup_steps",
                                help="Warm-up steps. Default: 5% of --steps, at most 200."),
    image_size: int = _option(TrainConfig, "image_size", help="Side of the square training crops in pixels "
                              "(112 or 64 make CPU runs practical)."),
    layers: int = _option(TrainConfig, "layers", help="AlexNet convs to pretrain (3 as in the paper; 4, 5 for its "
                          "ablation). For bc: convs copied from an encoder.pt --init."),
    init: str = _option(TrainConfig, "init", help="Where the convs start: scratch, imagenet:PATH (torchvision "
                        "AlexNet state dict), a pretraining run folder or its encoder.pt, or a bc run folder or its "
                        "policy.pt (convs only, not the head)."),
    action_space: str = _option(TrainConfig, "action_space", help="bc only: stored (the shards' normalised "
                                "actions) or manifest (standardised with the manifest's train mean/std)."),
    direction_weight: float = _option(TrainConfig, "direction_weight",
                                      help="bc only: weight of the direction term (1 - cos) beside the MSE."),
    ema_base: float = _option(TrainConfig, "ema_base",
                              help="BYOL target decay at step 0; rises along a cosine to 1."),
    split: str = _option(TrainConfig, "split", help="Shard split to train on."),
    shuffle: int = _option(TrainConfig, "shuffle", help="Sample shuffle buffer size (0: shard order)."),
    workers: int = _option(TrainConfig, "workers", help="DataLoader worker processes decoding shards; -1: "
                           "min(4, cores - 1) on CUDA, on the CPU 0 up to 2 cores, else 1."),
    device: str = _option(TrainConfig, "device", help="auto (CUDA if available), cpu or cuda."),
    precision: str = _option(TrainConfig, "precision",
                             help="auto (bf16 autocast on CUDA, fp32 on CPU), fp32 or bf16."),
    compile: bool = _option(TrainConfig, "compile", help="torch.compile the model (CUDA; slow to start)."),
    seed: int = _option(TrainConfig, "seed", help="Seed of weights, data order and augmentations."),
    checkpoint_every: int = _option(TrainConfig, "checkpoint_every",
                                    help="Write checkpoint.pt every N steps (and at the end)."),
    log_every: int = _option(TrainConfig, "log_every", help="Append a metrics.jsonl row every N steps."),
    val_every: int = _option(TrainConfig, "val_every", help="bc only: log val_mse (the action MSE on the val "
                             "split) every N steps and at the last; 0: off."),
    resume: bool = _option(TrainConfig, "resume", help="Continue from OUT/checkpoint.pt."),
    overwrite: bool = _option(TrainConfig, "overwrite", help="Replace a run already in OUT."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress or summary."),
) -> None:
    """Pretrain an encoder (temporal BYOL by default) or train a BC policy on shards; writes a run folder."""
    import os

    from playful.train.loop import train as run_train

    quiet = quiet or int(os.environ.get("RANK", "0")) > 0  # under torchrun, rank 0 alone reports
    try:
        config = TrainConfig(shards=shards, objective=objective, out=out, steps=steps, batch_size=batch_size, lr=lr,
                             weight_decay=weight_decay, warmup_steps=warmup_steps, image_size=image_size,
                             layers=layers, init=init, action_space=action_space, direction_weight=direction_weight,
                             ema_base=ema_base, split=split, shuffle=shuffle, workers=workers, device=device,
                             precision=precision, compile=compile, seed=seed, checkpoint_every=checkpoint_every,
                             log_every=log_every, val_every=val_every, resume=resume, overwrite=overwrite)
        with _train_progress(quiet) as progress:
            bar = progress.add_task(f"{config.objective}", total=config.steps, loss=float("nan"), speed=0.0)
            summary = run_train(config, on_step=lambda i: progress.update(bar, completed=i.step, loss=i.loss,
                                                                          speed=i.images_per_s))
    except (ValueError, OSError, FloatingPointError) as err:
        fail(str(err))
    if not quiet:
        console.print(f"{summary.objective}: {summary.steps} steps"
                      + (f" (resumed at {summary.resumed_from})" if summary.resumed_from else "")
                      + f", final loss {summary.final_loss:.4f}, {summary.images_per_s:.0f} images/s, "
                      f"{summary.seconds:.0f} s -> {escape(summary.weights)}", soft_wrap=True)


@app.command(name="eval")
def eval_(
    run: Path = typer.Argument(..., help="A bc run folder (or its policy.pt)."),
    shards: Path = _argument(EvalConfig, "shards", help="Shard folder with the split to score."),
    split: str = _option(EvalConfig, "split", help="Split to score: test, val or train."),
    batch_size: int = _option(EvalConfig, "batch_size", help="Frames per forward pass."),
    device: str = _option(EvalConfig, "device", help="auto, cpu or cuda."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Score a BC policy: MSE of predicted actions (the paper's metric), cosine, angle, per recording."""
    import json

    from playful.train import evaluate

    try:
        result = evaluate(EvalConfig(run=run, shards=shards, split=split, batch_size=batch_size, device=device))
    except (ValueError, OSError) as err:
        fail(str(err))
    if as_json:
        typer.echo(json.dumps(result.to_json_dict(), indent=2))
        return
    table = Table(title=f"play eval {escape(str(run))} on {escape(str(shards))} [{split}] "
                        f"({result.action_space} actions)")
    for col in ("recording", "env", "samples", "MSE", "cosine", "angle (deg)"):
        table.add_column(col, justify="right")
    for r in result.recordings:
        table.add_row(r.recording, r.env, str(r.samples), f"{r.mse:.4f}", fixed(r.cosine), fixed(r.angle_deg, 1))
    table.add_row("all", "", str(result.samples), f"{result.mse:.4f}", fixed(result.cosine), fixed(result.angle_deg, 1),
                  style="bold")
    _print_summary(table)


@app.command()
def demo(
    out: Path = _option(DemoConfig, "out", help="Folder for everything the demo makes (videos, catalogs, shards, "
                        "runs, report)."),
    methods: str = _option(DemoConfig, "methods", show=comma_list,
                           help=f"Table columns, comma-separated: {', '.join(METHODS)}."),
    play_recordings: int = _option(DemoConfig, "play_recordings",
                                   help=f"Synthetic play recordings ({len(PLAY_ENVS)} rooms)."),
    play_seconds: float = _option(DemoConfig, "play_seconds",
                                  help=f"Length of each play recording in seconds ({SynthConfig.fps:g} fps)."),
    push_demos: int = _option(DemoConfig, "push_demos",
                              help=f"Push demonstrations in the {len(TRAIN_ENVS)} training rooms."),
    test_demos: int = _option(DemoConfig, "test_demos", help="Push demonstrations in the unseen test room."),
    image_size: int = _option(DemoConfig, "image_size", help="Training crop size in pixels."),
    batch_size: int = _option(DemoConfig, "batch_size", help="Batch size of pretraining and BC."),
    pretrain_steps: int = _option(DemoConfig, "pretrain_steps", help="Pretraining steps per pretrained method."),
    bc_steps: int = _option(DemoConfig, "bc_steps", help="BC steps per method."),
    workers: int = _option(DemoConfig, "workers",
                           help="DataLoader workers; -1: by device (see play train --help)."),
    seed: int = _option(DemoConfig, "seed", help="Seed of the world, the splits and training."),
    overwrite: bool = _option(DemoConfig, "overwrite", help="Empty OUT first if it holds anything."),
) -> None:
    """Run the whole path on synthetic data: synth, ingest, shard, pretrain, BC, eval; prints the Table-1 comparison."""
    from playful.demo import demo as run_demo

    try:
        config = DemoConfig(out=out, methods=_names(methods),
                            play_recordings=play_recordings, play_seconds=play_seconds, push_demos=push_demos,
                            test_demos=test_demos, image_size=image_size, batch_size=batch_size,
                            pretrain_steps=pretrain_steps, bc_steps=bc_steps, workers=workers, seed=seed,
                            overwrite=overwrite)
        with _train_progress(False) as progress:
            bar = [progress.add_task("demo", total=None, loss=float("nan"), speed=0.0)]

            def stage(name: str) -> None:
                # a new task per stage: rich's reset keeps the last stage's total (a stale "0/400")
                progress.remove_task(bar[0])
                bar[0] = progress.add_task(name, total=None, loss=float("nan"), speed=0.0)

            def step(info) -> None:
                progress.update(bar[0], completed=info.step, total=info.steps, loss=info.loss,
                                speed=info.images_per_s)

            result = run_demo(config, on_stage=stage, on_step=step)
            progress.remove_task(bar[0])  # the summary below replaces the last stage's bar
    except (ValueError, OSError, RuntimeError) as err:
        fail(str(err))
    table = Table(title="held-out push MSE, unseen room (lower is better)")
    table.add_column("task")
    for m in config.methods:
        table.add_column(m, justify="right")
    for task, row in result.table.items():
        table.add_row(task, *(f"{row[m]:.4f}" for m in config.methods))
    console.print(table)
    console.print(f"{sum(result.stage_seconds.values()):.0f} s; report: {escape(result.report)}", soft_wrap=True)


_PAPER = PRESETS["paper"].budget
PRESET_HELP = (f"Budget and benchmark size: smoke (minutes, for tests), cpu (Table 1's main arms, both tasks, "
               f"{PRESETS['cpu'].seeds} seeds, about 2 h on 2 cores) or paper ({_PAPER.image_size} px, "
               f"{_PAPER.pretrain_steps:,} + {_PAPER.bc_steps:,} steps, batch {_PAPER.batch_size}; for a GPU).")


@app.command()
def experiment(
    out: Path = _option(ExperimentConfig, "out", help="Folder for the data, every run and the report. A re-run "
                        "with the same options skips finished runs and resumes killed ones."),
    preset: str = _option(ExperimentConfig, "preset", help=PRESET_HELP),
    arms: str = _option(ExperimentConfig, "arms",
                        help=f"Table 1 columns, comma-separated: {', '.join(TABLE_ARMS)}. Default: the preset's."),
    ablations: str = _option(ExperimentConfig, "ablations", help="Ablations, comma-separated: layers (pretraining "
                             "3/4/5 convs), fraction (1-100 % of play), demos (BC and BC-I on 2x demos). Default: "
                             "the preset's; '' for none."),
    tasks: str = _option(ExperimentConfig, "tasks", show=comma_list, help="Downstream tasks, comma-separated."),
    seeds: int = _option(ExperimentConfig, "seeds", help="Training seeds per arm (initialisation, batch order, "
                         "augmentation; never the data). Default: the preset's."),
    imagenet: Path = _option(ExperimentConfig, "imagenet", help="A torchvision AlexNet state dict (.pth) for the -I "
                             "arms; without it they are n/a. Nothing is downloaded."),
    videos: Path = _option(ExperimentConfig, "videos", help="Your videos instead of the synthetic benchmark: "
                           "VIDEOS/play, VIDEOS/push, VIDEOS/stack (and optionally VIDEOS/push-2x, VIDEOS/stack-2x), "
                           "each with <env>/ folders. Needs --test-envs."),
    shards: Path = _option(ExperimentConfig, "shards", help="Your shard sets instead: SHARDS/play, play-f1 ... "
                           "play-f50, push, stack, push-2x, stack-2x (those the arms need)."),
    test_envs: str = _option(ExperimentConfig, "test_envs", show=comma_list,
                             help="With --videos: the environments held out for the test, comma-separated."),
    image_size: int = _option(ExperimentConfig, "image_size",
                              help="Training crop size in pixels. Default: the preset's."),
    batch_size: int = _option(ExperimentConfig, "batch_size", help="Batch size of every run. Default: the preset's."),
    pretrain_steps: int = _option(ExperimentConfig, "pretrain_steps",
                                  help="Steps of every pretraining run. Default: the preset's."),
    bc_steps: int = _option(ExperimentConfig, "bc_steps", help="Steps of every BC run. Default: the preset's."),
    device: str = _option(ExperimentConfig, "device", help="auto, cpu or cuda."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """The paper's protocol as one resumable command: every arm x task x seed, statistics, verdicts, report.md."""
    from playful.experiment import experiment as run_experiment

    try:
        config = ExperimentConfig(
            out=out, preset=preset, arms=_names(arms), ablations=_names(ablations), tasks=_names(tasks),
            seeds=seeds, imagenet=imagenet, videos=videos, shards=shards, test_envs=_names(test_envs),
            image_size=image_size, batch_size=batch_size, pretrain_steps=pretrain_steps, bc_steps=bc_steps,
            device=device, command=" ".join(["play", *sys.argv[1:]]))
        with _train_progress(quiet) as progress:
            bar = progress.add_task("data", total=None, loss=float("nan"), speed=0.0)
            runs = progress.add_task("runs", total=None, loss=float("nan"), speed=0.0)

            def tell(event) -> None:
                if event.kind == "stage":
                    progress.update(bar, description=event.text, completed=0, total=None)
                elif event.kind in ("run", "done"):
                    progress.update(runs, completed=event.index, total=event.total)
                    if event.kind == "run":
                        progress.update(bar, description=event.text, completed=0, total=None)
                elif event.kind == "step":
                    info = event.step
                    progress.update(bar, completed=info.step, total=info.steps, loss=info.loss,
                                    speed=info.images_per_s)

            result = run_experiment(config, on_event=tell)
    except (ValueError, OSError, RuntimeError) as err:
        fail(str(err))
    for claim in result.results["claims"]:
        console.print(f"{claim['verdict']:>15}  {escape(claim['text'])}")
    console.print(f"report: {escape(str(result.report))}", soft_wrap=True)


def _train_progress(quiet: bool) -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("loss {task.fields[loss]:.4f}"), TextColumn("{task.fields[speed]:,.0f} img/s"),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=console, disable=quiet)


class RateColumn(ProgressColumn):
    """Items per second of a task, e.g. '412 frames/s'."""

    def __init__(self, unit: str) -> None:
        super().__init__()
        self.unit = unit

    def render(self, task) -> Text:
        return Text(f"{task.speed:,.0f} {self.unit}/s" if task.speed else f"- {self.unit}/s")


def _progress(quiet: bool, frames: bool = False) -> Progress:
    """A bar on stderr: frames with their rate for ingest, items for the rest; ETA for both."""
    if frames:
        return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        RateColumn("frames"), TimeElapsedColumn(), TimeRemainingColumn(), console=console,
                        disable=quiet)
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=console, disable=quiet)


if __name__ == "__main__":
    app()
