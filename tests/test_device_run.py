"""One slice of a grid on the device (scripts/device_run.sh), run here on a grid whose runs
the carried state already finished, so `tasrp run` finds nothing to train."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import tarfile
from pathlib import Path

from devicestate import device_state

ROOT = Path(__file__).resolve().parent.parent
OTHER = "b" * 64  # a run of another grid, left in the work folder by an earlier slice


def test_a_slice_packs_its_own_state_and_nothing_an_earlier_grid_left(smoke_run, tmp_path):
    carried = tmp_path / "carried"
    carried.mkdir()
    with sqlite3.connect(smoke_run.db) as source, sqlite3.connect(carried / "tasrp.db") as copy:
        source.backup(copy)
        done = {h for (h,) in copy.execute("SELECT config_hash FROM runs WHERE status = 'done'")}
    assert len(done) == 2
    device_state.pack(carried, tmp_path / "state" / "smoke" / "state.tar.gz")

    work = tmp_path / "work"
    (work / "checkpoints" / OTHER).mkdir(parents=True)
    (work / "checkpoints" / OTHER / "latest.msgpack").write_bytes(b"older grid")
    with sqlite3.connect(work / "tasrp.db") as stale:
        stale.execute("CREATE TABLE runs (config_hash TEXT, status TEXT)")
        stale.execute("INSERT INTO runs VALUES (?, 'queued')", (OTHER,))

    out = tmp_path / "out"
    out.mkdir()
    env = {
        **os.environ, "JAX_PLATFORMS": "cpu", "OUT": str(out),
        "TASRP_DEVICE_WORK": str(work), "TASRP_DEVICE_STATE": str(tmp_path / "state"),
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
    }
    env.pop("TASRP_DB", None)
    completed = subprocess.run(
        ["bash", str(ROOT / "scripts" / "device_run.sh"), "experiments/smoke.yaml", "120"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )
    assert completed.returncode == 0, completed.stderr

    with tarfile.open(out / "state-smoke.tar.gz") as tar:
        names = tar.getnames()
        tar.extract("tasrp.db", tmp_path / "returned", filter="data")
    assert not any(OTHER in name for name in names)
    with sqlite3.connect(tmp_path / "returned" / "tasrp.db") as returned:
        rows = dict(returned.execute("SELECT config_hash, status FROM runs"))
    assert rows == {h: "done" for h in done}
    log = (out / "log-smoke.txt").read_text()
    assert "tasrp run: exit 0" in log
