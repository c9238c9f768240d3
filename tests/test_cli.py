"""CLI commands that read the database: status, runs list/show, export, db (in process)."""

from __future__ import annotations

import csv
import io
import json

import pytest
from dbfixtures import claim_one, tiny_grid
from entrypoint import SMOKE_GRID, run_tasrp
from typer.testing import CliRunner

from tasrp.cli import app
from tasrp.contract import EvaluationRow
from tasrp.platform.progress import LiveProgress, format_duration, format_steps, read_status
from tasrp.platform.queue import complete_run, enqueue_grid, report_progress
from tasrp.platform.results import write_artifact, write_curves, write_evaluations
from tasrp.store.database import open_database

SCENARIOS = ("random", "blocking", "gate")


def _row(scenario: str, index: int, success: float) -> EvaluationRow:
    return EvaluationRow(
        scenario=scenario, round=index, instances=8, success_rate=success,
        obstacle_crash_rate=0.25, boundary_crash_rate=0.0, inter_uav_collisions=index,
    )


@pytest.fixture
def results_db(tmp_path):
    """Run 1 done (6 rounds, 2 curve points, 1 artifact), run 2 running at 384/1152 and
    100 steps/s (one round stored), run 3 queued."""
    path = tmp_path / "results.db"
    db = open_database(path)
    enqueue_grid(db, tiny_grid(name="demo", seeds="[0, 1, 2]"))
    done = claim_one(db, "w-a")
    write_evaluations(db, done, [_row(s, r, 0.5 + 0.25 * r) for s in SCENARIOS for r in (0, 1)])
    write_curves(db, done, [(384, "success_rate", 0.1), (768, "success_rate", 0.2)])
    policy = tmp_path / "policy.bin"
    policy.write_bytes(b"weights")
    write_artifact(db, done, "policy", policy)
    complete_run(db, done, 12.0)
    running = claim_one(db, "w-b")
    report_progress(db, running, 384, 1152, 100.0)
    write_evaluations(db, running, [_row("gate", 0, 1.0)])
    db.close()
    return path


def _invoke(*args: str):
    result = CliRunner().invoke(app, list(args))
    return result


def test_status_json_counts_runs_and_estimates_time_left(results_db):
    result = _invoke("status", "--db", str(results_db), "--json")
    assert result.exit_code == 0, result.output
    status = json.loads(result.stdout)
    assert status["experiments"] == {"demo": {"queued": 1, "running": 1, "done": 1, "failed": 0}}
    runs = {r["id"]: r for r in status["runs"]}
    assert runs[2]["eta_s"] == pytest.approx((1152 - 384) / 100.0)
    assert runs[2]["lease_left_s"] == pytest.approx(60.0, abs=5.0)
    assert runs[1]["eta_s"] is None and runs[3]["eta_s"] is None
    assert status["throughput"] == 100.0
    # 768 left on run 2 and 1152 on run 3, at the running runs' 100 steps/s.
    assert status["eta_s"] == pytest.approx((768 + 1152) / 100.0)


def test_status_table_names_the_running_run(results_db):
    result = _invoke("status", "--db", str(results_db))
    assert result.exit_code == 0, result.output
    assert "demo" in result.stdout and "w-b" in result.stdout and "384/1.15k" in result.stdout


def test_status_of_an_unknown_experiment_is_bad_input(results_db):
    result = _invoke("status", "--db", str(results_db), "--experiment", "nope")
    assert result.exit_code == 2 and "no experiment named 'nope'" in result.stderr


def test_runs_list_filters(results_db):
    def ids(*filters: str) -> list[int]:
        result = _invoke("runs", "list", "--db", str(results_db), "--json", *filters)
        assert result.exit_code == 0, result.output
        return [row["id"] for row in json.loads(result.stdout)]

    assert ids() == [1, 2, 3]
    assert ids("--status", "done") == [1]
    assert ids("--seed", "2") == [3]
    assert ids("--algorithm", "tasrp") == []
    assert ids("--experiment", "demo", "--noise", "clean", "--scenario", "mixed") == [1, 2, 3]
    bad = _invoke("runs", "list", "--db", str(results_db), "--status", "finished")
    assert bad.exit_code == 2 and "queued" in bad.stderr


def test_runs_show_by_id_and_hash_prefix(results_db):
    by_id = _invoke("runs", "show", "1", "--db", str(results_db), "--json")
    assert by_id.exit_code == 0, by_id.output
    details = json.loads(by_id.stdout)
    prefix = details["config_hash"][:10]
    by_hash = _invoke("runs", "show", prefix, "--db", str(results_db), "--json")
    assert json.loads(by_hash.stdout) == details
    assert details["experiments"] == ["demo"] and details["status"] == "done"
    # Rounds 0 and 1 of every scenario: success 0.5 and 0.75, collisions 0 and 1.
    assert details["evaluation_means"]["gate"] == {
        "rounds": 2, "success_rate": 0.625, "obstacle_crash_rate": 0.25,
        "boundary_crash_rate": 0.0, "inter_uav_collisions": 0.5,
    }
    assert details["curve_points"] == {"success_rate": 2}
    assert details["artifacts"][0]["size_bytes"] == 7
    assert details["config"]["seed"] == 0
    missing = _invoke("runs", "show", "99", "--db", str(results_db))
    assert missing.exit_code == 2


def test_export_evaluations_holds_finished_runs_only(results_db, tmp_path):
    out = tmp_path / "evaluations.csv"
    result = _invoke("export", "evaluations", "--db", str(results_db), "--out", str(out))
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 6 and {r["run_id"] for r in rows} == {"1"}
    assert list(rows[0])[:6] == ["run_id", "algorithm", "train_scenario", "noise", "seed",
                                 "config_hash"]
    assert {(r["scenario"], r["round"], r["success_rate"]) for r in rows if r["scenario"] == "gate"
            } == {("gate", "0", "0.5"), ("gate", "1", "0.75")}
    everything = _invoke("export", "evaluations", "--db", str(results_db), "--format", "json",
                         "--include-unfinished")
    assert sorted({r["run_id"] for r in json.loads(everything.stdout)}) == [1, 2]


def test_export_curves_and_runs(results_db):
    curves = _invoke("export", "curves", "--db", str(results_db), "--format", "json")
    points = json.loads(curves.stdout)
    assert [(p["env_step"], p["metric"], p["value"]) for p in points] == [
        (384, "success_rate", 0.1), (768, "success_rate", 0.2)
    ]
    runs = _invoke("export", "runs", "--db", str(results_db), "--include-unfinished")
    table = list(csv.DictReader(io.StringIO(runs.stdout)))
    assert [r["status"] for r in table] == ["done", "running", "queued"]
    assert table[0]["wall_time_s"] == "12.0"


def test_export_and_show_the_attempts_of_runs(results_db):
    done = json.loads(_invoke("export", "attempts", "--db", str(results_db), "--format",
                              "json").stdout)
    assert [(a["run_id"], a["number"], a["worker_id"], a["outcome"]) for a in done] == [
        (1, 1, "w-a", "done")
    ]
    assert (done[0]["wall_time_s"], done[0]["env_steps_start"]) == (12.0, 0)
    assert (done[0]["device_group"], done[0]["device_time_s"]) == (None, 12.0)  # w-a alone
    every = _invoke("export", "attempts", "--db", str(results_db), "--include-unfinished")
    table = list(csv.DictReader(io.StringIO(every.stdout)))
    assert [(r["run_id"], r["outcome"], r["ended_at"]) for r in table][1][:2] == ("2", "running")
    assert table[1]["ended_at"] == ""  # still open
    shown = json.loads(_invoke("runs", "show", "2", "--db", str(results_db), "--json").stdout)
    assert [(a["number"], a["worker_id"], a["outcome"]) for a in shown["attempts"]] == [
        (1, "w-b", "running")
    ]


def test_export_of_nothing_still_writes_the_header(tmp_path):
    open_database(tmp_path / "empty.db").close()
    result = _invoke("export", "evaluations", "--db", str(tmp_path / "empty.db"))
    assert result.exit_code == 0
    assert result.stdout.startswith("run_id,algorithm,train_scenario,noise,seed,config_hash,")
    assert result.stdout.count("\n") == 1


def test_reading_commands_do_not_create_a_database(tmp_path):
    for command in (["status"], ["runs", "list"], ["export"], ["db", "current"]):
        result = _invoke(*command, "--db", str(tmp_path / "none.db"))
        assert result.exit_code == 2, (command, result.output)
    assert not (tmp_path / "none.db").exists()


def test_db_upgrade_creates_and_current_reports(tmp_path):
    target = str(tmp_path / "new.db")
    created = _invoke("db", "upgrade", "--db", target, "--json")
    assert created.exit_code == 0, created.output
    assert json.loads(created.stdout)["revision"] == "0004"
    current = _invoke("db", "current", "--db", target, "--json")
    assert json.loads(current.stdout) == {
        "database": f"sqlite:///{target}", "revision": "0004", "head": "0004"
    }


@pytest.mark.parametrize("value", ["", "  ", "x" * 201])
def test_a_bad_device_group_is_one_line_of_bad_input_before_the_database_opens(
    tmp_path, value
):
    result = _invoke("worker", "--db", str(tmp_path / "none.db"), "--device-group", value)
    assert result.exit_code == 2, result.output
    [line] = result.stderr.splitlines()
    assert line.startswith("tasrp: --device-group: a device group is 1 to 200 printable ")
    assert not (tmp_path / "none.db").exists()


def test_worker_for_an_unknown_experiment_is_bad_input(results_db):
    result = _invoke("worker", "--db", str(results_db), "--experiment", "nope")
    assert result.exit_code == 2
    assert "no experiment named 'nope'" in result.stderr


@pytest.mark.parametrize("value", ["0", "-1", "x", "2.5"])
def test_a_bad_batch_is_one_line_of_bad_input_and_leaves_the_database_alone(
    results_db, tmp_path, value
):
    fresh = tmp_path / "fresh.db"
    before = results_db.read_bytes()
    commands = (["worker", "--db", str(results_db)], ["run", str(SMOKE_GRID), "--db", str(fresh)])
    for command in commands:
        done = run_tasrp(*command, "--batch", value, cwd=tmp_path)
        assert done.returncode == 2, done.stderr
        assert done.stderr.splitlines() == [
            f"tasrp: --batch must be a whole number >= 1 or 'auto', got {value!r}"
        ]
    assert results_db.read_bytes() == before and not fresh.exists()


def test_a_batch_the_memory_cannot_hold_is_one_line_of_bad_input_and_claims_nothing(tmp_path):
    queued = tmp_path / "queued.db"
    assert run_tasrp("run", str(SMOKE_GRID), "--db", str(queued), "--queue-only",
                     cwd=tmp_path).returncode == 0
    before = queued.read_bytes()
    fresh = tmp_path / "fresh.db"
    too_many = "1000000"  # a million smoke runs: terabytes, more than any host's memory
    commands = (["worker", "--db", str(queued)], ["run", str(SMOKE_GRID), "--db", str(fresh)])
    for command in commands:
        done = run_tasrp(*command, "--batch", too_many, cwd=tmp_path)
        assert done.returncode == 2, done.stderr
        [line] = [x for x in done.stderr.splitlines() if x.startswith("tasrp:")]
        assert line.startswith(f"tasrp: --batch {too_many}: {too_many} ")
        assert "the host's available memory is" in line and "--batch auto" in line
    assert queued.read_bytes() == before and not fresh.exists()


@pytest.mark.parametrize(
    "command",
    [[], ["run"], ["worker"], ["status"], ["export"], ["evaluate"], ["runs"], ["runs", "list"],
     ["runs", "show"], ["db"], ["db", "upgrade"], ["db", "current"]],
)
def test_help_of_every_command_carries_an_example(command):
    result = _invoke(*command, "--help")
    assert result.exit_code == 0, result.output
    assert "Example: tasrp" in result.stdout


def test_durations_and_step_counts_are_short():
    assert [format_duration(s) for s in (None, 42, 185, 3720)] == ["-", "42s", "3m05s", "1h02m"]
    assert [format_steps(n) for n in (512, 384_000, 1_769_472, 4.096e8)] == [
        "512", "384k", "1.77M", "410M"
    ]


def test_live_progress_draws_a_bar_per_running_run(results_db):
    from rich.console import Console

    db = open_database(results_db)
    snapshot = read_status(db, "demo")
    db.close()
    console = Console(file=io.StringIO(), force_terminal=True, width=160)
    with LiveProgress(console) as live:
        live.update(snapshot)
    text = console.file.getvalue()
    assert "runs finished" in text and "1/3" in text
    assert "run 2 mappo clean seed 1" in text and "384/1152" in text
    assert "run 3" not in text  # queued runs get a bar once they start
