"""Shard writing speed against plain ``tarfile`` writing the same members, in the same run.

    python benchmarks/shard_write.py                      # 4000 samples of 40 kB
    python benchmarks/shard_write.py --samples 2000 --jpeg-bytes 100000

The writer (``playful.shards.writer.write_shards``: JSON encoding, size planning
with context copies, tar headers, sha256 while writing) writes in-memory
samples into 64 MB shards; the baseline writes the very bytes it produced (names,
JPEGs, JSON, context copies included) with ``tarfile`` into as many files, once
plain and once sha256-hashing the stream as the writer does. All go to the same
temporary folder (page cache). Prints samples/s, MB/s and the speed ratios
writer / baseline (target >= 0.8x against plain tarfile). Best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import os
import tarfile
import tempfile
import time
from pathlib import Path

from playful.shards import format as fmt
from playful.shards.writer import write_shards


def make_samples(n: int, jpeg_bytes: int, offset: int = 3, per_recording: int = 500) -> list[dict]:
    """Samples shaped like the catalog's: pairs at ``offset``, recordings of ``per_recording`` frames."""
    jpg = os.urandom(jpeg_bytes)
    out = []
    for i in range(n):
        rec, t = f"{i // per_recording:016x}", i % per_recording
        partner = fmt.sample_key(rec, t + offset) if t + offset < per_recording and i + offset < n else None
        meta = {"key": fmt.sample_key(rec, t), "recording": rec, "recording_name": "GX010001", "env": "kitchen",
                "task": "play", "split": "train", "frame_index": t, "time": t / 10, "pose_valid": True,
                "pose_segment": None,
                "pose": [0.1 * t, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0], "action": [0.1, -0.2, 0.3],
                "raw_action": [0.01, -0.02, 0.03], "rot_delta": [0.001, 0.002, 0.003], "action_valid": True,
                "gripper": 0.5, "partner": partner, "offset": offset, "is_context": False}
        out.append({"__key__": meta["key"], "jpg": jpg, "meta": meta})
    return out


def _run_writer(samples: list[dict], folder: Path, shard_size: int) -> float:
    start = time.perf_counter()
    for _ in write_shards(samples, folder, shard_size=shard_size):
        pass
    return time.perf_counter() - start


def _members(folder: Path) -> list[list[tuple[str, bytes]]]:
    """What the writer wrote, per shard, read back into memory for the baseline."""
    shards = []
    for path in sorted(folder.glob("*.tar")):
        with tarfile.open(path) as tar:
            shards.append([(m.name, tar.extractfile(m).read()) for m in tar.getmembers()])
    return shards


class _Sha256File:
    """A file that sha256-hashes what is written: the checksum any published shard needs."""

    def __init__(self, f):
        self._f, self.sha = f, hashlib.sha256()

    def write(self, data) -> int:
        self.sha.update(data)
        return self._f.write(data)


def _run_tarfile(shards: list[list[tuple[str, bytes]]], folder: Path, sha256: bool = False) -> float:
    start = time.perf_counter()
    for k, members in enumerate(shards):
        with open(folder / f"plain-{k:06d}.tar", "wb") as f:
            with tarfile.open(fileobj=_Sha256File(f) if sha256 else f, mode="w|") as tar:
                for name, data in members:
                    info = tarfile.TarInfo(name)
                    info.size, info.mode = len(data), 0o444
                    tar.addfile(info, io.BytesIO(data))
    return time.perf_counter() - start


def write_benchmark(samples: int = 4000, jpeg_bytes: int = 40_000, shard_size: int = 64_000_000,
                    repeat: int = 3) -> dict:
    """Time both writers; print and return samples/s, MB/s and the ratio writer / tarfile."""
    data = make_samples(samples, jpeg_bytes)
    ours, plain, hashed = [], [], []
    with tempfile.TemporaryDirectory(prefix="playful-shard-bench-") as tmp:
        for r in range(repeat):
            folder = Path(tmp) / f"w{r}"
            folder.mkdir()
            ours.append(_run_writer(data, folder, shard_size))
            members = _members(folder)
            base = Path(tmp) / f"t{r}"
            base.mkdir()
            plain.append(_run_tarfile(members, base))
            hashed.append(_run_tarfile(members, base, sha256=True))
            nbytes = sum(p.stat().st_size for p in folder.glob("*.tar"))
            for p in [*folder.iterdir(), *base.iterdir()]:
                p.unlink()
    result = {"samples": samples, "MB": nbytes / 1e6, "writer_s": min(ours), "tarfile_s": min(plain),
              "writer_samples_per_s": samples / min(ours), "writer_MB_per_s": nbytes / 1e6 / min(ours),
              "tarfile_MB_per_s": nbytes / 1e6 / min(plain), "ratio": min(plain) / min(ours),
              "ratio_vs_tarfile_sha256": min(hashed) / min(ours)}
    print(f"{samples} samples, {result['MB']:.0f} MB in {len(members)} shards: "
          f"writer {result['writer_samples_per_s']:.0f} samples/s ({result['writer_MB_per_s']:.0f} MB/s), "
          f"tarfile {result['tarfile_MB_per_s']:.0f} MB/s; ratio {result['ratio']:.2f}x (target >= 0.8x); "
          f"against tarfile + sha256: {result['ratio_vs_tarfile_sha256']:.2f}x")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=4000, help="samples to write (default 4000)")
    parser.add_argument("--jpeg-bytes", type=int, default=40_000, help="bytes of each fake JPEG (default 40000)")
    parser.add_argument("--shard-size", type=int, default=64_000_000,
                        help="largest shard in bytes (default 64000000)")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each writer; the best counts (default 3)")
    args = parser.parse_args()
    write_benchmark(args.samples, args.jpeg_bytes, args.shard_size, args.repeat)


if __name__ == "__main__":
    main()
