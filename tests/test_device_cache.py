"""JAX's compiled programs carried between device commands (scripts/device_cache.py): a
program compiled in one process and packed loads in another process from the carried
archive without a compile; the archive keeps the entries used last within its limit, one
card's archive is never unpacked for another, and a bad archive writes nothing."""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest
from devicestate import device_cache

H100 = "NVIDIA H100 80GB HBM3"
H200 = "NVIDIA H200"

# One jitted program; prints the compilation cache's events for it as JSON.
COMPILE = """
import json, sys
import jax, jax.numpy as jnp
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
events = []
jax.monitoring.register_event_listener(lambda name, **_: events.append(name.rsplit("/", 1)[-1]))
x = jnp.arange(12.0).reshape(3, 4)
jax.block_until_ready(x)
events.clear()
print(json.dumps({"value": float(jax.jit(lambda a: jnp.tanh(a) @ a.T)(x).sum()), "events": events}))
"""


def _compile_in_a_process(cache: Path) -> dict:
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", COMPILE, str(cache)], env=env,
                          capture_output=True, text=True, timeout=120, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _entry(name: str) -> str:
    return f"jit_{name}-{hashlib.sha256(name.encode()).hexdigest()}-cache"


def _plant(cache: Path, name: str, size: int, used_at: float) -> Path:
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / _entry(name)
    path.write_bytes(name[0].encode() * size)
    os.utime(path, (used_at, used_at))
    return path


def test_a_program_compiled_on_one_machine_loads_on_the_next_without_a_compile(tmp_path):
    """The next machine's cache has the same path (JAX's key holds it: gpu.sh's folder)."""
    cache = tmp_path / "jax-cache"
    first = _compile_in_a_process(cache)
    assert "cache_misses" in first["events"] and "cache_hits" not in first["events"]

    count, size, left_out = device_cache.pack(cache, tmp_path / "out", H100)
    assert count == len(list(cache.iterdir())) and size > 0 and left_out == 0
    assert device_cache.keep(tmp_path / "out", tmp_path / "carried") == [
        "jax-cache-nvidia-h100-80gb-hbm3.tar"]
    shutil.rmtree(cache)  # a fresh machine
    assert device_cache.unpack(tmp_path / "carried", cache, H200) == (0, 0)
    assert not cache.exists()  # another card's programs stay packed
    assert device_cache.unpack(tmp_path / "carried", cache, H100) == (count, 0)

    second = _compile_in_a_process(cache)
    assert second["value"] == first["value"]
    assert "cache_hits" in second["events"] and "cache_misses" not in second["events"]


def test_the_archive_keeps_the_entries_used_last_that_fit_its_limit(tmp_path):
    cache = tmp_path / "cache"
    _plant(cache, "chunk", 400, used_at=3_000.0)  # the batch's training chunk, loaded last
    _plant(cache, "eval", 300, used_at=2_000.0)
    _plant(cache, "huge", 900, used_at=2_500.0)  # never fits beside the chunk
    _plant(cache, "old", 250, used_at=1_000.0)
    _plant(cache, "older", 200, used_at=500.0)  # no room left
    (cache / "not-an-entry.txt").write_text("left alone")

    assert device_cache.pack(cache, tmp_path / "out", H200, limit=1_000) == (3, 950, 2)
    with tarfile.open(tmp_path / "out" / "jax-cache-nvidia-h200.tar") as tar:
        assert tar.getnames() == [_entry("chunk"), _entry("eval"), _entry("old")]
        member = tar.getmember(_entry("chunk"))
        assert member.mtime == 3_000 and tar.extractfile(member).read() == b"c" * 400


def test_an_empty_cache_returns_no_archive(tmp_path):
    assert device_cache.pack(tmp_path / "none", tmp_path / "out", H100) == (0, 0, 0)
    assert not (tmp_path / "out").exists()


def test_a_warm_machine_keeps_its_own_entries(tmp_path):
    _plant(tmp_path / "old", "chunk", 10, used_at=1_000.0)
    _plant(tmp_path / "old", "eval", 10, used_at=1_000.0)
    device_cache.pack(tmp_path / "old", tmp_path / "carried", H100)
    warm = tmp_path / "warm"
    mine = _plant(warm, "chunk", 3, used_at=5_000.0)
    assert device_cache.unpack(tmp_path / "carried", warm, H100) == (1, 1)
    assert mine.read_bytes() == b"ccc"
    assert (warm / _entry("eval")).read_bytes() == b"e" * 10


@pytest.mark.parametrize("name, kind", [
    ("../" + _entry("escape"), tarfile.REGTYPE),
    ("sub/" + _entry("nested"), tarfile.REGTYPE),
    (_entry("link"), tarfile.SYMTYPE),
    ("jit_run-short-cache", tarfile.REGTYPE),
])
def test_an_archive_with_anything_but_cache_entries_unpacks_nothing(tmp_path, name, kind):
    carried = tmp_path / "carried"
    carried.mkdir()
    with tarfile.open(carried / "jax-cache-nvidia-h100-80gb-hbm3.tar", "w") as tar:
        good = tarfile.TarInfo(_entry("good"))
        good.size = 4
        tar.addfile(good, io.BytesIO(b"good"))
        bad = tarfile.TarInfo(name)
        bad.type = kind
        if kind == tarfile.SYMTYPE:
            bad.linkname = "/etc/passwd"
        else:
            bad.size = 3
        tar.addfile(bad, io.BytesIO(b"bad") if kind == tarfile.REGTYPE else None)
    with pytest.raises(SystemExit, match="not a compilation cache entry; nothing unpacked"):
        device_cache.unpack(carried, tmp_path / "cache", H100)
    assert not (tmp_path / "cache").exists()
    assert not (tmp_path / "escape-cache").exists()


def test_card_names_become_archive_names():
    assert device_cache.archive_name(H100) == "jax-cache-nvidia-h100-80gb-hbm3.tar"
    assert device_cache.archive_name(" NVIDIA H200 ") == "jax-cache-nvidia-h200.tar"
    with pytest.raises(SystemExit, match="has no letters or digits"):
        device_cache.card_slug("  ")
