"""The catalog lock: one ingest writes at a time, the next waits or exits 2, readers wait for the writer."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest
from typer.testing import CliRunner

from playful.atomic import PARTIAL
from playful.cli import app
from playful.ingest import catalog as cat
from playful.ingest.lock import LOCK_FILE, CatalogBusy, catalog_lock
from playful.synth import SynthConfig, synth
from tests.ingest.test_runner import catalog_content

FPS = 10


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    root = tmp_path_factory.mktemp("videos")
    synth(SynthConfig(out=root, recordings=3, seconds=3.0, fps=FPS, env=("kitchen", "office"), seed=5, workers=1))
    return root


def ingest_command(videos, out, *extra) -> list[str]:
    return [sys.executable, "-m", "playful.cli", "ingest", str(videos), "--out", str(out), "--fps", str(FPS),
            "--size", "64", "--workers", "1", "--quiet", *extra]


def holder(out) -> str:
    try:
        return (out / LOCK_FILE).read_text().strip()
    except OSError:
        return ""


def test_a_second_writer_is_refused_naming_the_holder_and_the_lock_dies_with_it(tmp_path):
    with catalog_lock(tmp_path):
        assert (tmp_path / LOCK_FILE).read_text().strip() == str(os.getpid())
        with pytest.raises(CatalogBusy, match=f"pid {os.getpid()}"):
            with catalog_lock(tmp_path, wait=False):
                pass
        assert (tmp_path / LOCK_FILE).read_text().strip() == str(os.getpid()), "a refused try keeps the name"
    assert (tmp_path / LOCK_FILE).read_text() == ""
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from playful.ingest.lock import catalog_lock\n"
                               f"with catalog_lock({str(tmp_path)!r}):\n print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(CatalogBusy, match=f"pid {holder.pid}"):
        with catalog_lock(tmp_path, wait=False):
            pass
    holder.kill()
    holder.wait(timeout=60)
    with catalog_lock(tmp_path, wait=False):  # the OS released the killed holder's lock: nothing to clean
        pass


@pytest.mark.slow
def test_no_wait_exits_2_naming_the_pid(videos, tmp_path):
    out = tmp_path / "cat"
    out.mkdir()
    with catalog_lock(out):
        result = CliRunner().invoke(app, ["ingest", str(videos), "--out", str(out), "--fps", str(FPS), "--size", "64",
                                          "--workers", "1", "--no-wait", "-q"])
    assert result.exit_code == 2, result.output
    assert f"pid {os.getpid()}" in " ".join(result.output.split())
    assert not (out / cat.STATE_DIR).exists(), "nothing was written"


@pytest.mark.slow
def test_a_second_ingest_waits_with_a_message_then_finds_the_work_done(videos, tmp_path):
    out = tmp_path / "cat"
    out.mkdir()
    with catalog_lock(out):
        proc = subprocess.Popen(ingest_command(videos, out), stderr=subprocess.PIPE, text=True)
        line = proc.stderr.readline()
        assert "waiting" in line and f"pid {os.getpid()}" in line, line
        time.sleep(0.3)
        assert proc.poll() is None and not (out / cat.STATE_DIR).exists()
    assert proc.wait(timeout=120) == 0, proc.stderr.read()
    assert len(cat.read_recordings(out)) == 3


@pytest.mark.slow
def test_two_ingests_at_once_both_end_with_the_complete_catalog(videos, tmp_path):
    subprocess.run(ingest_command(videos, tmp_path / "reference"), check=True, timeout=600)
    out = tmp_path / "cat"
    first = subprocess.Popen(ingest_command(videos, out), stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and first.poll() is None and not holder(out):
        time.sleep(0.005)  # until the first holds the lock
    assert holder(out) == str(first.pid), "the first ingest ended before the second could start"
    second = subprocess.Popen(ingest_command(videos, out), stderr=subprocess.PIPE, text=True)
    assert first.wait(timeout=300) == 0, first.stderr.read()
    assert second.wait(timeout=300) == 0, second.stderr.read()
    assert catalog_content(out) == catalog_content(tmp_path / "reference")
    assert all(r.ok for r in cat.read_recordings(out))
    assert not list(out.rglob(f"*{PARTIAL}*"))


def test_shard_reads_the_catalog_only_when_no_ingest_writes_it(synth_catalog, tmp_path):
    from playful.shards.build import shard
    from playful.shards.config import ShardConfig

    config = ShardConfig(catalog=synth_catalog, out=tmp_path / "shards")
    with catalog_lock(synth_catalog):
        reader = threading.Thread(target=shard, args=(config,))
        reader.start()
        time.sleep(0.5)
        assert reader.is_alive() and not config.out.exists(), "shard must wait for the writer"
    reader.join(timeout=120)
    assert not reader.is_alive() and (config.out / "manifest.json").is_file()
    with catalog_lock(synth_catalog, shared=True):  # readers do not exclude each other
        assert shard(config).up_to_date
