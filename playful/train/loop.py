"""``play train``: one training loop for every objective, read top to bottom.

    from playful.train import TrainConfig, train
    train(TrainConfig(shards="shards", objective="temporal-byol", image_size=112, steps=500))
    train(TrainConfig(shards="shards", objective="temporal-byol", init="imagenet:alexnet.pth"))  # PLAY-I
    train(TrainConfig(shards="push-shards", objective="bc", init="runs/temporal-byol", val_every=50))

Under ``torchrun --nproc-per-node N -m playful.cli train ...`` it runs DDP (NCCL on
CUDA, gloo on the CPU): every rank reads its own shards, runs the same number of
steps, and rank 0 writes the run directory.

Exactness: all randomness is drawn from (seed, step, rank) (``step_generator``) or is
fixed by (seed, epoch) in the data stream, and the checkpoint holds model, optimizer,
step and data position, so on the CPU a resumed run ends with the same weights as
one that was never stopped. BC's validation (``val_every``) draws no random numbers
and leaves the model as it found it, so it changes none of this.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from functools import partial
from typing import Callable

import torch
from torch import nn

from playful.train import checkpoint as ckpt
from playful.train.augment import AugmentConfig, augment
from playful.train.config import TrainConfig
from playful.train.data import DataState, batches, open_shards
from playful.train.device import Runtime, setup_runtime
from playful.train.evaluation import split_tally
from playful.train.objectives import BYOL, ema_rate, get_objective
from playful.train.run_dir import check_run, prepare_run, write_metrics

log = logging.getLogger(__name__)

__all__ = ["StepInfo", "TrainSummary", "lr_at", "train"]


@dataclass(frozen=True)
class StepInfo:
    """Handed to ``on_step`` after every optimizer step."""

    step: int
    steps: int
    loss: float  # at the last logged step (``log_every``)
    lr: float
    images_per_s: float  # over the last logging interval, all ranks
    batch: dict = field(repr=False)  # this step's batch on the device
    model: nn.Module = field(repr=False)  # the unwrapped model (not DDP), after the optimizer step


@dataclass(frozen=True)
class TrainSummary:
    out: str
    objective: str
    steps: int
    resumed_from: int
    final_loss: float
    seconds: float
    images_per_s: float
    weights: str
    init: str


def lr_at(step: int, config: TrainConfig) -> float:
    """Linear warm-up over ``config.warmup`` steps, then a cosine decay to 0 at ``config.steps``."""
    if step < config.warmup:
        return config.lr * (step + 1) / config.warmup
    progress = (step - config.warmup) / max(1, config.steps - config.warmup)
    return config.lr * 0.5 * (1 + math.cos(math.pi * progress))


def step_generator(rt: Runtime, seed: int, step: int) -> torch.Generator:
    """The augmentation RNG of one step on one rank: a function of (seed, step, rank) only, so resume is exact."""
    g = torch.Generator(device=rt.device)
    g.manual_seed((seed * 1_000_003 + step) * 997 + rt.rank)
    return g


def build_model(config: TrainConfig, shards) -> tuple[nn.Module, str]:
    """The objective's module with its convs initialised from ``config.init``, and what ``init`` loaded."""
    objective = get_objective(config.objective)
    if objective.pretraining:
        model = objective.build(config)
        init = ckpt.init_convs(model.encoder.features, config.init, config.layers)
        if isinstance(model, BYOL):
            model.reset_target()  # the momentum target starts as the initialised online network
        return model, init
    space = {"mean": shards.action_mean, "std": shards.action_std} if config.action_space == "manifest" else {}
    if config.action_space == "manifest" and (shards.action_mean is None or shards.action_std is None):
        raise ValueError(f"{shards.folder}: the manifest has no train action statistics for --action-space manifest")
    model = objective.build(config, **space)
    return model, ckpt.init_convs(model.policy.features, config.init, config.layers)


def validator(config: TrainConfig, shards, rt: Runtime) -> Callable[[nn.Module], dict] | None:
    """BC's validation for the metrics rows every ``val_every`` steps; None when off or the shards have no val split."""
    if not config.val_every:
        return None
    try:
        shards.urls("val")
    except ValueError as exn:
        if rt.is_main:
            log.warning("--val-every %d: no validation, %s (build the shards with play shard --val > 0)",
                        config.val_every, exn)
        return None
    return partial(validate, config=config, rt=rt)


def validate(model: nn.Module, *, config: TrainConfig, rt: Runtime) -> dict:
    """{"val_mse": ...} of the BC model over the whole val split (each rank scores its shards); {} when it has
    no valid action. Draws no random numbers, so the training goes on exactly as without it."""
    rt.sync_buffers(model)  # rank 0's BatchNorm statistics, those its checkpoint holds
    tally = split_tally(model, config.shards, "val", config.image_size, rt.device, config.batch_size)
    squared_error, samples = rt.sum_all([tally.squared_error, tally.samples])
    tally.squared_error, tally.samples = squared_error, int(samples)
    if not tally.samples:
        if rt.is_main:
            log.warning("%s: the val split has no sample with a valid action; val_mse not logged", config.shards)
        return {}
    return {"val_mse": tally.summary()["mse"]}


def train(config: TrainConfig, *, on_step: Callable[[StepInfo], None] | None = None) -> TrainSummary:
    """Train ``config.objective`` on ``config.shards``; writes the run directory ``config.out`` (rank 0)."""
    rt = setup_runtime(config)
    objective = get_objective(config.objective)
    shards = open_shards(config.shards)
    torch.manual_seed(config.seed)  # the same initial weights on every rank
    model, init = build_model(config, shards)
    model.to(rt.device, memory_format=rt.memory_format)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=config.lr,
                                  weight_decay=config.weight_decay)
    state, step, init = resume(config, model, optimizer, init)
    resumed_from = step
    check_run(config, resuming=resumed_from > 0)  # on every rank: all refuse together, none waits
    rt.barrier()  # before rank 0 writes the folder the others have just checked
    if rt.is_main:
        prepare_run(config, shards, init=init, resumed_from=resumed_from)
    rt.barrier()

    forward = rt.wrap(model)
    views = partial(augment, size=config.image_size, config=AugmentConfig())
    stream = batches(config, objective.view, shards, state, workers=rt.workers, pin_memory=rt.device.type == "cuda")
    validation = validator(config, shards, rt)
    start = logged_at = time.perf_counter()
    loss_value, speed, logged_step = math.nan, 0.0, step
    while step < config.steps:
        batch = rt.to_device(next(stream))
        lr = lr_at(step, config)
        for group in optimizer.param_groups:
            group["lr"] = lr
        generator = step_generator(rt, config.seed, step)
        with rt.autocast():
            loss, metrics = forward(batch, partial(views, generator=generator))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if isinstance(model, BYOL):
            model.update_target(ema_rate(step, config.steps, config.ema_base))
        step += 1
        if step == config.steps:
            rt.sync_buffers(model)  # BN statistics are per rank; end with rank 0's everywhere

        row = {}
        if step % config.log_every == 0 or step == config.steps:
            # Only here is the loss copied to the host: a sync every step would stall a GPU's queue.
            loss_value, now = float(loss.detach()), time.perf_counter()
            if not math.isfinite(loss_value):
                raise FloatingPointError(f"{config.out}: loss became {loss_value} at step {step}; lower --lr")
            speed = (step - logged_step) * config.batch_size * rt.world / max(now - logged_at, 1e-9)
            logged_at, logged_step = now, step
            row = {"step": step, "loss": loss_value, "lr": lr, "images_per_s": round(speed, 1),
                   "seconds": round(now - start, 3), **{k: float(v) for k, v in metrics.items()}}
        if validation is not None and (step % config.val_every == 0 or step == config.steps):
            row = {"step": step, **row, **validation(model)}
        if rt.is_main and len(row) > 1:  # more than the step alone
            write_metrics(config.out, [row])
        if rt.is_main and (step % config.checkpoint_every == 0 or step == config.steps):
            save_checkpoint(config, model, optimizer, step, state, init)
        if on_step is not None:
            on_step(StepInfo(step, config.steps, loss_value, lr, speed, batch, model))

    seconds = time.perf_counter() - start
    weights = save_weights(config, model, pretraining=objective.pretraining) if rt.is_main else ""
    rt.barrier()
    rt.close()
    done = step - resumed_from
    return TrainSummary(str(config.out), config.objective, step, resumed_from, loss_value, seconds,
                        done * config.batch_size * rt.world / max(seconds, 1e-9), weights, init)


def resume(config: TrainConfig, model: nn.Module, optimizer, init: str) -> tuple[DataState, int, str]:
    """(data position, step, init) of ``config.out``'s checkpoint, loaded into model and optimizer; a fresh
    start when not resuming or there is none."""
    if not (config.resume and (config.out / ckpt.CHECKPOINT).exists()):
        return DataState(), 0, init
    saved = ckpt.load_checkpoint(config.out, config)
    ckpt.load_model_state(model, saved["model"], config.out / ckpt.CHECKPOINT)
    optimizer.load_state_dict(saved["optimizer"])
    log.info("resuming %s at step %d", config.out, int(saved["step"]))
    return DataState(**saved["data"]), int(saved["step"]), saved.get("init", init)


def save_checkpoint(config: TrainConfig, model: nn.Module, optimizer, step: int, state: DataState,
                    init: str) -> None:
    ckpt.save(config.out / ckpt.CHECKPOINT, {
        "config": config.to_json_dict(), "step": step, "init": init,
        "data": {"epoch": state.epoch, "batch": state.batch},
        "model": model.state_dict(), "optimizer": optimizer.state_dict()})


def save_weights(config: TrainConfig, model: nn.Module, *, pretraining: bool) -> str:
    """encoder.pt (pretraining: the conv stack BC copies) or policy.pt (BC: the whole policy)."""
    if pretraining:
        path = config.out / ckpt.ENCODER
        ckpt.save(path, {"objective": config.objective, "layers": config.layers,
                         "state_dict": model.encoder.state_dict()})
    else:
        path = config.out / ckpt.POLICY
        ckpt.save(path, {"objective": config.objective, "image_size": config.image_size,
                         "action_space": config.action_space, "state_dict": model.state_dict(),
                         "config": config.to_json_dict()})
    return str(path)
