"""One slice of a grid on the device (scripts/device_run.sh), run here on a grid whose runs
the carried state already finished, so `tasrp run` finds nothing to train: the work folder
is filled from the grid's own state, unless it already holds that state (an earlier grid
of the same state in the same command)."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import tarfile
from pathlib import Path

from devicestate import device_cache, device_state
from entrypoint import ROOT, SMOKE_GRID

OTHER = "b" * 64  # a run of another grid, left in the work folder by an earlier slice


def _finished_smoke_state(smoke_run, folder: Path) -> set[str]:
    """The session's smoke database as a carried state at `folder`; returns its done runs."""
    folder.mkdir(parents=True)
    with sqlite3.connect(smoke_run.db) as source, sqlite3.connect(folder / "tasrp.db") as copy:
        source.backup(copy)
        done = {h for (h,) in copy.execute("SELECT config_hash FROM runs WHERE status = 'done'")}
    assert len(done) == 2
    return done


def _leave_another_run(work: Path, marker: str | None) -> None:
    """An unfinished run's checkpoint in the work folder, as an earlier grid leaves it."""
    (work / "checkpoints" / OTHER).mkdir(parents=True)
    (work / "checkpoints" / OTHER / "latest.msgpack").write_bytes(b"earlier grid")
    if marker is not None:
        (work / "state-name").write_text(f"{marker}\n")


def _slice(
    tmp_path: Path, work: Path, batch: str, *state_name: str,
    grid: str = str(SMOKE_GRID.relative_to(ROOT)), **device_env: str,
) -> tuple[list[str], dict[str, str], str]:
    """Run device_run.sh on `grid` (default the smoke grid) with `batch` (its BATCH
    argument) and `device_env` set; (packed member names, runs in the packed database by
    hash -> status, the log)."""
    out = tmp_path / "out"
    out.mkdir()
    env = {
        **os.environ, "JAX_PLATFORMS": "cpu", "OUT": str(out),
        "TASRP_DEVICE_WORK": str(work), "TASRP_DEVICE_STATE": str(tmp_path / "state"),
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        **device_env,
    }
    for unset in {"TASRP_DB", "TASRP_CARD"} - set(device_env):
        env.pop(unset, None)
    completed = subprocess.run(
        ["bash", str(ROOT / "scripts" / "device_run.sh"), grid, "120", "1", batch, *state_name],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )
    assert completed.returncode == 0, completed.stderr
    [archive] = out.glob("state-*.tar.gz")
    with tarfile.open(archive) as tar:
        names = tar.getnames()
        tar.extract("tasrp.db", tmp_path / "returned", filter="data")
    with sqlite3.connect(tmp_path / "returned" / "tasrp.db") as returned:
        rows = dict(returned.execute("SELECT config_hash, status FROM runs"))
    return [archive.name, *names], rows, (out / "log-smoke.txt").read_text()


def test_a_slice_packs_its_own_state_and_nothing_an_earlier_grid_left(smoke_run, tmp_path):
    state = tmp_path / "state" / "smoke"
    done = _finished_smoke_state(smoke_run, tmp_path / "carried")
    device_state.pack(tmp_path / "carried", state / "state.tar.gz")
    work = tmp_path / "work"
    _leave_another_run(work, marker="calibration-mappo")
    names, rows, log = _slice(tmp_path, work, "auto")
    assert names[0] == "state-smoke.tar.gz"
    assert not any(OTHER in name for name in names)
    assert rows == {h: "done" for h in done}
    assert "tasrp run: exit 0" in log


def test_a_grid_of_the_state_already_in_the_work_folder_continues_it(smoke_run, tmp_path):
    work = tmp_path / "work"
    done = _finished_smoke_state(smoke_run, work)  # an earlier grid of state "paper" left it
    _leave_another_run(work, marker="paper")
    earlier_log = work / "logs" / "smoke" / "host-1-w0.log"  # a warm machine's last command
    earlier_log.parent.mkdir(parents=True)
    earlier_log.write_text("run 1 mappo: training 50 % (the earlier command)\n")
    os.utime(earlier_log, (1.0e9, 1.0e9))
    names, rows, log = _slice(tmp_path, work, "3", "paper")
    assert names[0] == "state-paper.tar.gz"
    assert f"checkpoints/{OTHER}/latest.msgpack" in names  # kept, though none was carried
    assert rows == {h: "done" for h in done}
    assert "tasrp run: exit 0" in log
    assert "the earlier command" not in log  # it came back with that command's log


def test_several_grids_of_one_state_run_in_one_slice(smoke_run, tmp_path):
    """`smoke.yaml,more.yaml`: more holds smoke's two cells under another name, so its runs
    are smoke's finished ones (one config hash, one run): nothing trains, both grids' run
    lists are in the one log, named after the first grid."""
    state = tmp_path / "state" / "smoke"
    done = _finished_smoke_state(smoke_run, tmp_path / "carried")
    device_state.pack(tmp_path / "carried", state / "state.tar.gz")
    more = tmp_path / "more.yaml"
    more.write_text(SMOKE_GRID.read_text().replace("name: smoke", "name: more"))
    names, rows, log = _slice(tmp_path, tmp_path / "work", "2",
                              grid=f"{SMOKE_GRID.relative_to(ROOT)},{more}")
    assert names[0] == "state-smoke.tar.gz"
    assert rows == {h: "done" for h in done}
    assert "tasrp run: exit 0" in log
    assert '"experiment": "smoke"' in log and '"experiment": "more"' in log


def test_a_slice_on_a_named_card_carries_its_compile_cache_both_ways(smoke_run, tmp_path):
    """gpu.sh names the card and JAX's cache: the carried archive of that card is unpacked
    before the workers start and the cache comes back beside the state."""
    state = tmp_path / "state" / "smoke"
    _finished_smoke_state(smoke_run, tmp_path / "carried")
    device_state.pack(tmp_path / "carried", state / "state.tar.gz")
    entry = "jit_run-" + "c" * 64 + "-cache"
    (tmp_path / "compiled").mkdir()
    (tmp_path / "compiled" / entry).write_bytes(b"a chunk compiled in an earlier command")
    card = "NVIDIA H100 80GB HBM3"
    device_cache.pack(tmp_path / "compiled", tmp_path / "device_cache", card)
    jax_cache = tmp_path / "jax-cache"
    _, _, log = _slice(tmp_path, tmp_path / "work", "auto",
                       JAX_COMPILATION_CACHE_DIR=str(jax_cache), TASRP_CARD=card,
                       TASRP_DEVICE_CACHE=str(tmp_path / "device_cache"))
    assert (jax_cache / entry).read_bytes() == b"a chunk compiled in an earlier command"
    with tarfile.open(tmp_path / "out" / "jax-cache-nvidia-h100-80gb-hbm3.tar") as tar:
        assert entry in tar.getnames()
    assert "compile cache: packed" in log
