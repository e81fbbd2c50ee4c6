"""Device, precision and CPU thread choices."""

from __future__ import annotations

import sys

import pytest
import torch

from playful.train import device
from playful.train.config import TrainConfig


def test_cpu_threads_leave_the_decoding_workers_their_cores(monkeypatch):
    monkeypatch.setattr(device, "available_cores", lambda: 8)
    assert device.cpu_threads(1, 0) == 8 and device.cpu_threads(1, 1) == 7
    assert device.cpu_threads(2, 1) == 3  # two ranks share the cores
    assert device.cpu_threads(4, 4) == 1  # never below one


def test_precision_and_device_choices():
    cpu = torch.device("cpu")
    assert device.pick_dtype("auto", cpu) is None and device.pick_dtype("fp32", cpu) is None
    assert device.pick_dtype("bf16", cpu) is torch.bfloat16
    assert device.pick_device("cpu") == cpu
    if not torch.cuda.is_available():
        assert device.pick_device("auto") == cpu
        with pytest.raises(ValueError, match="--device cuda: no CUDA GPU"):
            device.pick_device("cuda")


def test_single_process_runtime_on_the_cpu():
    rt = device.setup_runtime(TrainConfig(device="cpu", workers=0))
    assert (rt.rank, rt.world, rt.workers, rt.is_main) == (0, 1, 0, True)
    assert rt.memory_format == torch.preserve_format and rt.dtype is None
    batch = rt.to_device({"image": torch.zeros(2, 3, 4, 4, dtype=torch.uint8), "key": ["a", "b"]})
    assert batch["key"] == ["a", "b"] and batch["image"].device.type == "cpu"


@pytest.mark.skipif(sys.platform != "linux", reason="glibc mallopt")
def test_freed_memory_is_kept_on_linux():
    assert device.keep_freed_memory() is True
