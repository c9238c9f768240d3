"""scripts/registry_grids.py: which grid files a results database holds under their own spec,
under another one, or not at all, and which of the current ones have a done run."""

from __future__ import annotations

import sqlite3
import subprocess
import sys

from dbfixtures import tiny_grid
from entrypoint import ROOT

from tasrp.platform.queue import enqueue_grid
from tasrp.store.database import open_database

SCRIPT = ROOT / "scripts" / "registry_grids.py"


def _script(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=60)


def test_stale_current_absent_and_done_grids_are_told_apart(tmp_path):
    db_path = tmp_path / "results.db"
    db = open_database(db_path)
    files = {}
    for seed, name in enumerate(("old", "queued", "finished", "new")):  # runs 1, 2, 3
        grid = tiny_grid(name=name, seeds=f"[{seed}]")
        if name != "new":
            enqueue_grid(db, grid)
        text = grid.source + ("# edited since it was queued\n" if name == "old" else "")
        files[name] = tmp_path / f"{name}.yaml"
        files[name].write_text(text)
    db.close()
    with sqlite3.connect(db_path) as connection:  # the old grid's run is done: still stale
        connection.execute("UPDATE runs SET status = 'done' WHERE id IN (1, 3)")
    specs = [str(files[n]) for n in ("old", "queued", "finished", "new")]
    stale = _script("stale", str(db_path), *specs)
    assert (stale.returncode, stale.stdout.split()) == (0, [str(files["old"])])
    done = _script("done", str(db_path), *specs)
    assert (done.returncode, done.stdout.split()) == (0, ["finished"])


def test_a_missing_database_is_one_line_and_exit_2(tmp_path):
    result = _script("stale", str(tmp_path / "none.db"), str(ROOT / "experiments" / "smoke.yaml"))
    assert result.returncode == 2
    missing = tmp_path / "none.db"
    assert result.stderr.strip().splitlines() == [f"registry_grids.py: no database at {missing}"]
    assert not (tmp_path / "none.db").exists()
