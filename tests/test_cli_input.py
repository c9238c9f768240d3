"""Bad input through the real `tasrp` entry point: exit 2, the key named, the database untouched."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from entrypoint import SMOKE_GRID, TASRP, run_tasrp

SMOKE = SMOKE_GRID.read_text()
TRAIN_LINE = "update_epochs: 2\n    "  # a smoke-grid line of base.train, to add a field after

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not TASRP.exists(), reason="run `.venv/bin/pip install -e . --no-deps`"),
]


def _tasrp(*args: str, cwd: Path, path: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The real entry point on `args`; `path` goes first on PYTHONPATH."""
    if path is None:
        return run_tasrp(*args, cwd=cwd)
    search = os.pathsep.join([str(path), os.environ.get("PYTHONPATH", "")])
    return run_tasrp(*args, cwd=cwd, extra_env={"PYTHONPATH": search})


def _fingerprint(db: Path) -> dict[str, str]:
    """sha256 of the database file and of its WAL/SHM companions, where present."""
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(db.parent.glob(db.name + "*"))
    }


# (case id, spec text or None for a file problem, key that must be named)
BAD_SPECS = [
    ("unknown-key", SMOKE.replace("max_attempts: 2", "max_attempts: 2\nworkers: 4"), "workers"),
    ("unknown-algorithm", SMOKE.replace("[mappo, tasrp]", "[mappo, ppo]"), "grid.algorithm[1]"),
    ("unknown-scenario", SMOKE.replace("scenario: [mixed]", "scenario: [maze]"),
     "grid.scenario[0]"),
    ("unknown-noise", SMOKE.replace("noise: [clean]", "noise: [foggy]"), "grid.noise[0]"),
    ("wrong-type", SMOKE.replace("num_envs: 16", "num_envs: sixteen"), "base.train.num_envs"),
    ("negative-budget", SMOKE.replace("total_env_steps: 1152", "total_env_steps: -1152"),
     "budget.total_env_steps"),
    ("absurd-budget", SMOKE.replace("total_env_steps: 1152", "total_env_steps: 10000000000000"),
     "budget.total_env_steps"),
    ("duplicate-seeds", SMOKE.replace("seed: [0]", "seed: [0, 0]"), "grid.seed"),
    ("duplicate-algorithms", SMOKE.replace("[mappo, tasrp]", "[tasrp, tasrp]"),
     "grid.algorithm"),
    ("unknown-section-field", SMOKE.replace("episode_actions: 50", "episode_action: 50"),
     "base.env.episode_action"),
    ("log-std-bound-out-of-range", SMOKE.replace("update_epochs: 2", TRAIN_LINE + "max_log_std: 3"),
     "base.train.max_log_std"),
    ("log-std-bounds-crossed", SMOKE.replace("update_epochs: 2", TRAIN_LINE + "min_log_std: -0.05"),
     "base.train.max_log_std"),
    ("bad-yaml", "name: smoke\ngrid: [mappo\n", "(yaml)"),
    ("missing-file", None, "(file)"),
    ("directory", "DIRECTORY", "(file)"),
]


@pytest.fixture(scope="module")
def queued_database(tmp_path_factory) -> Path:
    """A database holding the smoke grid, written through the entry point."""
    folder = tmp_path_factory.mktemp("db")
    (folder / "smoke.yaml").write_text(SMOKE)
    done = _tasrp("run", "smoke.yaml", "--db", "results.db", "--queue-only", "--json", cwd=folder)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["added"] == 2
    return folder / "results.db"


def _write_case(folder: Path, case: str, text: str | None) -> Path:
    path = folder / f"{case}.yaml"
    if text == "DIRECTORY":
        path.mkdir()
    elif text is not None:
        path.write_text(text)
    return path


def test_every_bad_spec_exits_2_names_the_key_and_leaves_the_database_alone(
    queued_database, tmp_path
):
    before = _fingerprint(queued_database)
    fresh = tmp_path / "never-created.db"
    runs = [
        (case, _write_case(tmp_path, case, text), key, queued_database)
        for case, text, key in BAD_SPECS
    ]
    # A database that does not exist yet is not created either.
    runs += [(case, tmp_path / f"{case}.yaml", key, fresh) for case, _, key in BAD_SPECS[:2]]

    def attempt(case_run: tuple[str, Path, str, Path]) -> subprocess.CompletedProcess[str]:
        _, path, _, target = case_run
        return _tasrp("run", str(path), "--db", str(target), cwd=tmp_path)

    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(attempt, runs))
    for (case, path, key, _), done in zip(runs, results, strict=True):
        assert done.returncode == 2, (case, done.stderr)
        message = done.stderr.strip().splitlines()[-1]
        assert message.startswith(f"tasrp: {path}: key `{key}`"), (case, message)
        assert "allowed:" in message, (case, message)
        assert done.stdout == "", (case, done.stdout)
    assert _fingerprint(queued_database) == before
    assert not fresh.exists()


def test_bad_options_exit_2_before_anything_is_queued(tmp_path):
    (tmp_path / "smoke.yaml").write_text(SMOKE)
    cases = [
        (["run", "smoke.yaml", "--db", "a.db", "--workers", "0"], "--workers"),
        (["run", "smoke.yaml", "--db", "a.db", "--executor", "slurm"], "--executor"),
        (["run", "smoke.yaml", "--db", "a.db", "--lease-seconds", "-5"], "--lease-seconds"),
        (["run", "smoke.yaml", "--db", "a.db", "--bogus"], "--bogus"),
    ]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda c: _tasrp(*c[0], cwd=tmp_path), cases))
    for (args, option), done in zip(cases, results, strict=True):
        assert done.returncode == 2, (args, done.stderr)
        assert option in done.stderr, (args, done.stderr)
    assert not (tmp_path / "a.db").exists()


def test_ray_executor_without_ray_exits_2_and_queues_nothing(tmp_path):
    # `make test` installs ray (tests/test_ray_executor.py): a module that fails to import
    # stands in for it here, as on a machine without it.
    hidden = tmp_path / "hidden" / "ray"
    hidden.mkdir(parents=True)
    (hidden / "__init__.py").write_text("raise ImportError(\"No module named 'ray'\")\n")
    (tmp_path / "smoke.yaml").write_text(SMOKE)
    done = _tasrp(
        "run", "smoke.yaml", "--db", "a.db", "--executor", "ray", cwd=tmp_path,
        path=tmp_path / "hidden",
    )
    assert done.returncode == 2
    assert "pip install 'tasrp[ray]'" in done.stderr
    assert not (tmp_path / "a.db").exists()


def test_queuing_the_same_grid_twice_through_the_cli_adds_nothing(queued_database):
    folder = queued_database.parent
    before = _tasrp("runs", "list", "--db", "results.db", "--json", cwd=folder)
    again = _tasrp("run", "smoke.yaml", "--db", "results.db", "--queue-only", "--json", cwd=folder)
    assert again.returncode == 0, again.stderr
    report = json.loads(again.stdout)
    assert (report["added"], report["existing"], report["counts"]["queued"]) == (0, 2, 2)
    after = _tasrp("runs", "list", "--db", "results.db", "--json", cwd=folder)
    assert json.loads(after.stdout) == json.loads(before.stdout)


def test_several_grids_are_queued_in_order_and_a_shared_run_counts_once(tmp_path):
    """`tasrp run a.yaml b.yaml --queue-only`: grid b holds smoke's two cells and two more
    seeds; the summary has one report a grid and the union's counts (4 runs, not 6); the same
    grid twice is one line and exit 2, nothing written."""
    (tmp_path / "smoke.yaml").write_text(SMOKE)
    (tmp_path / "more.yaml").write_text(
        SMOKE.replace("name: smoke", "name: more").replace("seed: [0]", "seed: [0, 1]")
    )
    done = _tasrp("run", "smoke.yaml", "more.yaml", "--db", "r.db", "--queue-only", "--json",
                  cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    reports = {r["experiment"]: (r["cells"], r["added"], r["existing"])
               for r in summary["experiments"]}
    assert reports == {"smoke": (2, 2, 0), "more": (4, 2, 2)}
    assert summary["counts"]["queued"] == 4
    before = _fingerprint(tmp_path / "r.db")
    twice = _tasrp("run", "more.yaml", "more.yaml", "--db", "r.db", "--queue-only",
                   cwd=tmp_path)
    assert twice.returncode == 2
    assert twice.stderr.strip().splitlines() == [
        "tasrp: two grids named 'more': give each grid once"
    ]
    assert _fingerprint(tmp_path / "r.db") == before
