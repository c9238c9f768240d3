"""`tasrp evaluate` through the real entry point.

On the session's smoke-grid run (trained by real workers): its policy file re-evaluated on the
run's own protocol reproduces its recorded rounds exactly and leaves the database
byte-identical; another instance count is re-evaluated and said not comparable. On a database
written by hand (no training): every bad input is one line on stderr and exit 2.
"""

from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path

import pytest
from dbfixtures import claim_one, tiny_grid
from entrypoint import ROOT, TASRP, run_tasrp

from tasrp.contract import EvaluationRow, file_sha256
from tasrp.platform.queue import complete_run, enqueue_grid
from tasrp.platform.results import write_artifact, write_evaluations
from tasrp.store.database import open_database

SCENARIOS = ("random", "blocking", "gate")
METRICS = (
    "success_rate", "obstacle_crash_rate", "boundary_crash_rate", "inter_uav_collisions",
    "time_to_first_capture", "captured_share", "mean_return", "mean_cost", "extras",
)

needs_console_script = pytest.mark.skipif(
    not TASRP.exists(), reason="run `.venv/bin/pip install -e . --no-deps`"
)


def recorded_rows(db: Path, run_id: int) -> dict[tuple[str, int], dict]:
    with sqlite3.connect(db) as connection:
        connection.row_factory = sqlite3.Row
        rows = connection.execute(
            "SELECT * FROM evaluations WHERE run_id = ?", (run_id,)
        ).fetchall()
    return {
        (r["scenario"], r["round"]): {
            m: json.loads(r[m]) if m == "extras" else r[m] for m in ("instances", *METRICS)
        }
        for r in rows
    }


@pytest.fixture
def smoke_db(smoke_run) -> Path:
    assert smoke_run.completed.returncode == 0, smoke_run.completed.stderr[-3000:]
    return Path(smoke_run.db)


@pytest.mark.slow
@needs_console_script
def test_the_runs_own_protocol_reproduces_its_recorded_rounds_and_writes_nothing(
    smoke_db, tmp_path
):
    before = smoke_db.read_bytes()
    done = run_tasrp("evaluate", "1", "--db", str(smoke_db), "--json", cwd=tmp_path,
                     timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert smoke_db.read_bytes() == before
    result = json.loads(done.stdout)
    assert result["protocol"] == result["run_protocol"]
    assert Path(result["policy"]).name == "policy.msgpack"
    recorded = recorded_rows(smoke_db, 1)
    assert sorted((r["scenario"], r["round"]) for r in result["rows"]) == sorted(recorded)
    for row in result["rows"]:
        mine = {m: row[m] for m in ("instances", *METRICS)}
        assert mine == recorded[row["scenario"], row["round"]]  # exactly, on the CPU
        assert row["comparison"] == "equal"
        assert row["recorded"] == {m: mine[m] for m in METRICS}


# A committed paper-main policy trained at the paper's budget on a GPU: TASRP seed 0, a member
# of paper-ablation's batch of 14 (H100 and H200; evaluated on the H100 in that batch).
COMMITTED_DB, COMMITTED_RUN = ROOT / "registry" / "results.db", "5"
# A re-evaluation on another device runs the same episodes with other float rounding, which
# over up to 1,000 steps turns a few episodes' outcomes (5 of 512 measured: docs/evaluation.md
# "Re-evaluation"): each rate within 10 episodes of the round's 512, collisions within 3.
RATE_TOLERANCE, COLLISION_TOLERANCE = 10 / 512, 3


@pytest.mark.slow
@needs_console_script
def test_a_committed_gpu_trained_policy_re_evaluated_on_the_cpu_gives_its_recorded_round():
    before = COMMITTED_DB.read_bytes()
    done = run_tasrp("evaluate", COMMITTED_RUN, "--db", str(COMMITTED_DB), "--rounds", "1",
                     "--scenario", "random", "--json", cwd=ROOT, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert COMMITTED_DB.read_bytes() == before
    [row] = json.loads(done.stdout)["rows"]
    recorded = row["recorded"]
    assert (row["scenario"], row["round"], row["instances"]) == ("random", 0, 512)
    assert recorded is not None, row["comparison"]  # the same episodes as the recorded round
    for metric in ("success_rate", "obstacle_crash_rate", "boundary_crash_rate"):
        assert abs(row[metric] - recorded[metric]) <= RATE_TOLERANCE, (metric, row, recorded)
    collisions = row["inter_uav_collisions"] - recorded["inter_uav_collisions"]
    assert abs(collisions) <= COLLISION_TOLERANCE


@pytest.mark.slow
@needs_console_script
def test_other_instances_are_re_evaluated_and_said_not_comparable(smoke_db, tmp_path):
    # 1 round of 4: tests/test_progress_display.py's protocol, whose programs are in the
    # suite's compile cache by now (the same worker, the smoke grid's MAPPO cell).
    before = smoke_db.read_bytes()
    run_hash = json.loads(
        run_tasrp("runs", "show", "1", "--db", str(smoke_db), "--json", cwd=tmp_path).stdout
    )["config_hash"]
    out = tmp_path / "again.csv"
    done = run_tasrp(
        "evaluate", run_hash[:10], "--db", str(smoke_db), "--rounds", "1", "--instances", "4",
        "--out", str(out), cwd=tmp_path, timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert smoke_db.read_bytes() == before
    assert "4 instances a round" in done.stdout
    assert done.stdout.count("differ in instances (8 recorded, 4 here)") == len(SCENARIOS)
    with out.open() as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["scenario"], r["round"], r["instances"]) for r in rows] == [
        (s, "0", "4") for s in SCENARIOS
    ]
    assert all(r["recorded_success_rate"] == "" for r in rows)
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in rows)


@pytest.fixture
def stored(tmp_path) -> Path:
    """Run 1 done with a policy artifact (a file that is no policy, sha recorded), run 2
    done without one (as runs finished before policies were kept), run 3 queued."""
    path = tmp_path / "results.db"
    db = open_database(path)
    enqueue_grid(db, tiny_grid(seeds="[0, 1, 2]"))
    policy = tmp_path / "checkpoints" / "policy.msgpack"
    policy.parent.mkdir()
    policy.write_bytes(b"\x00not a policy")
    for with_policy in (True, False):
        lease = claim_one(db, "w")
        write_evaluations(db, lease, [
            EvaluationRow(scenario=s, round=0, instances=8, success_rate=0.5,
                          obstacle_crash_rate=0.0, boundary_crash_rate=0.0,
                          inter_uav_collisions=0)
            for s in SCENARIOS
        ])
        if with_policy:
            write_artifact(db, lease, "policy", policy)
        complete_run(db, lease, 1.0)
    db.close()
    return path


def _set_policy_path(db: Path, path: Path, sha256: str | None = None) -> None:
    with sqlite3.connect(db) as connection:
        connection.execute("UPDATE artifacts SET path = ? WHERE kind = 'policy'", (str(path),))
        if sha256 is not None:
            connection.execute("UPDATE artifacts SET sha256 = ? WHERE kind = 'policy'", (sha256,))


@needs_console_script
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["99"], "no run '99' (give an id or a unique config-hash prefix)"),
        (["abc"], "no run 'abc'"),
        (["2"], "has no policy artifact: runs finished before policies were kept have none"),
        (["3"], "has no policy artifact: it is queued"),
        (["1", "--rounds", "0"], "--rounds must be at least 1, got 0"),
        (["1", "--instances", "-3"], "--instances must be at least 1, got -3"),
        (["1", "--scenario", "gate", "--scenario", "maze"], "unknown scenario 'maze'"),
        (["1", "--protocol", "train"], "unknown protocol 'train'"),
        (["1", "--out", "rows.txt"], "--out rows.txt: give a file ending in .csv or .json"),
        (["1"], "not a msgpack checkpoint"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(stored, tmp_path, args, message):
    before = stored.read_bytes()
    done = run_tasrp("evaluate", *args, "--db", str(stored), cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-3000:]
    [line] = done.stderr.splitlines()
    assert line.startswith("tasrp: ") and message in line, line
    assert stored.read_bytes() == before


@needs_console_script
def test_a_missing_or_changed_policy_file_is_named(stored, tmp_path):
    gone = tmp_path / "elsewhere" / "policy.msgpack"
    _set_policy_path(stored, gone)
    done = run_tasrp("evaluate", "1", "--db", str(stored), cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        f"tasrp: run 1 ({_hash(stored)[:12]}): its policy file {gone} is missing"
    ]
    changed = tmp_path / "changed.msgpack"
    changed.write_bytes(b"other bytes")
    _set_policy_path(stored, changed)
    done = run_tasrp("evaluate", "1", "--db", str(stored), cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        f"tasrp: run 1 ({_hash(stored)[:12]}): its policy file {changed} differs from its "
        "recorded sha256"
    ]


@needs_console_script
def test_another_configs_policy_is_refused_by_its_structure(stored, tmp_path):
    import jax.numpy as jnp
    from jax import tree

    from tasrp.config import make_run_config
    from tasrp.training.train import policy_template, save_policy

    other = make_run_config("mappo", train={"hidden_sizes": [16]})
    template = policy_template(other)
    path = save_policy(
        tmp_path / "other.msgpack", tree.map(lambda s: jnp.zeros(s.shape, s.dtype), template)
    )
    _set_policy_path(stored, path, file_sha256(path))
    done = run_tasrp("evaluate", "1", "--db", str(stored), cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-3000:]
    [line] = done.stderr.splitlines()
    assert f"policy file {path}: checkpoint does not match the policy of this mappo run" in line


def _hash(db: Path) -> str:
    with sqlite3.connect(db) as connection:
        return connection.execute("SELECT config_hash FROM runs WHERE id = 1").fetchone()[0]
