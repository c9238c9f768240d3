"""Progress while `tasrp run` works (issue 34 item 1): each run's phase from what its
worker writes, plain lines at a steady cadence without a terminal (and in worker logs),
the live display on a terminal; through the real entry point for both modes."""

from __future__ import annotations

import json
import os
import pty
import select
import subprocess
import time

import pytest
from dbfixtures import claim_one, tiny_grid
from entrypoint import SMOKE_GRID, TASRP, cli_env

from tasrp.contract import EvaluationRow
from tasrp.platform.progress import ProgressCadence, ProgressLines, progress_line, read_status
from tasrp.platform.queue import complete_run, enqueue_grid, report_progress
from tasrp.platform.results import write_evaluations
from tasrp.store.database import open_database


def test_a_runs_phase_follows_what_its_worker_writes(tmp_path):
    db = open_database(tmp_path / "p.db")
    # 16 envs x 24 steps = 384 per iteration; a budget of 1000 trains 2 whole iterations.
    grid = tiny_grid(name="demo", seeds="[0]")
    enqueue_grid(db, grid)

    def phase() -> str:
        return read_status(db).runs[0].phase

    assert phase() == "queued"
    lease = claim_one(db, "w")
    assert phase() == "compiling"
    report_progress(db, lease, 384, 1152, 50.0)
    assert phase() == "training"
    report_progress(db, lease, 1152, 1152, 50.0)
    assert phase() == "evaluating"
    for scenario in ("random", "blocking", "gate"):  # the job writes one scenario at a time
        write_evaluations(db, lease, rounds(scenario))
        assert phase() == "evaluating"
    complete_run(db, lease, 3.0)
    assert phase() == "done"
    db.close()


def rounds(scenario: str) -> list[EvaluationRow]:
    """Both rounds of `tiny_grid`'s protocol on one scenario."""
    return [
        EvaluationRow(scenario=scenario, round=r, instances=8, success_rate=0.5,
                      obstacle_crash_rate=0.0, boundary_crash_rate=0.0, inter_uav_collisions=0)
        for r in (0, 1)
    ]


def test_the_scenario_being_evaluated_is_one_after_those_with_rows(tmp_path):
    db = open_database(tmp_path / "p.db")
    enqueue_grid(db, tiny_grid(name="demo", seeds="[0]"))  # evaluates 3 scenarios
    lease = claim_one(db, "w")
    report_progress(db, lease, 1152, 1152, 50.0)
    shown = []
    for scenario in ("random", "blocking", "gate"):
        run = read_status(db).runs[0]
        shown.append((run.evaluating_scenario, run.phase_text))
        write_evaluations(db, lease, rounds(scenario))
        write_evaluations(db, lease, rounds(scenario))  # written again (a resumed attempt)
    run = read_status(db).runs[0]
    shown.append((run.evaluating_scenario, run.phase_text))  # all written: the last
    assert shown == [
        (1, "evaluating scenario 1 of 3"), (2, "evaluating scenario 2 of 3"),
        (3, "evaluating scenario 3 of 3"), (3, "evaluating scenario 3 of 3"),
    ]
    complete_run(db, lease, 3.0)
    done = read_status(db).runs[0]
    assert (done.phase_text, done.evaluating_scenario) == ("done", None)
    db.close()


def test_tasrp_status_shows_the_scenario_being_evaluated(tmp_path):
    from typer.testing import CliRunner

    from tasrp.cli import app

    path = tmp_path / "p.db"
    db = open_database(path)
    enqueue_grid(db, tiny_grid(name="demo", seeds="[0]"))
    lease = claim_one(db, "w")
    report_progress(db, lease, 1152, 1152, 50.0)
    write_evaluations(db, lease, rounds("random"))  # 1 of 3 scenarios written
    printed: list[str] = []
    ProgressLines("demo", printed.append).update(read_status(db), now=0.0)
    db.close()
    assert "run 1 mappo mixed clean s0: evaluating scenario 2 of 3 1.15k/1.15k env steps " \
           "(100 %)" in printed
    table = CliRunner().invoke(app, ["status", "--db", str(path)])
    assert table.exit_code == 0, table.output
    assert "evaluating scenario 2 of 3" in table.stdout
    as_json = CliRunner().invoke(app, ["status", "--db", str(path), "--json"])
    [run] = json.loads(as_json.stdout)["runs"]
    assert (run["status"], run["phase"], run["phase_text"]) == (
        "running", "evaluating", "evaluating scenario 2 of 3"
    )
    assert (run["evaluating_scenario"], run["evaluation_scenarios"]) == (2, 3)
    assert run["scenarios_evaluated"] == 1


def test_training_ends_at_the_budgets_whole_iterations(tmp_path):
    from tasrp.platform.progress import trained_env_steps

    config = '{"train": {"num_envs": 16, "rollout_length": 24}}'
    assert trained_env_steps(config, 1000) == 768  # 2 x 384; the remaining 232 never train
    assert trained_env_steps(config, 100) == 384  # at least one iteration


def test_the_cadence_reports_each_tenth_each_phase_change_and_every_30_s():
    cadence = ProgressCadence(every_s=30.0, every_fraction=0.1)
    due = [
        cadence.due(1, 0.00, "compiling", now=0.0),  # first: yes
        cadence.due(1, 0.00, "compiling", now=10.0),  # nothing new
        cadence.due(1, 0.05, "training", now=11.0),  # phase change
        cadence.due(1, 0.09, "training", now=12.0),  # same tenth
        cadence.due(1, 0.10, "training", now=13.0),  # next tenth
        cadence.due(1, 0.15, "training", now=42.9),  # 29.9 s after the last line
        cadence.due(1, 0.16, "training", now=43.0),  # 30 s
        cadence.due(2, 0.16, "training", now=43.0),  # another key
    ]
    assert due == [True, False, True, False, True, False, True, True]


def test_plain_lines_follow_running_runs_and_the_grid(tmp_path):
    db = open_database(tmp_path / "p.db")
    enqueue_grid(db, tiny_grid(name="demo", seeds="[0, 1]"))
    printed: list[str] = []
    lines = ProgressLines("demo", printed.append, ProgressCadence(every_s=30.0))
    lines.update(read_status(db), now=0.0)
    lease = claim_one(db, "w")
    report_progress(db, lease, 384, 1152, 100.0)
    lines.update(read_status(db), now=1.0)
    lines.update(read_status(db), now=2.0)  # nothing new: no line
    complete_run(db, lease, 3.0)
    lines.update(read_status(db), now=3.0)
    db.close()
    assert printed == [
        "demo: 0/2 runs finished",
        "run 1 mappo mixed clean s0: training 384/1.15k env steps (33 %), 100 steps/s, ETA 8s",
        "run 1 mappo mixed clean s0: done 1.15k/1.15k env steps (100 %)",
        "demo: 1/2 runs finished",
    ]


def test_a_progress_line_names_phase_share_rate_and_eta():
    assert progress_line("run 3", "training", 884_736, 1_769_472, 6_730.0, 131.5) == (
        "run 3: training 885k/1.77M env steps (50 %), 6.73k steps/s, ETA 2m12s"
    )
    assert progress_line("run 3", "evaluating", 1_769_472, 1_769_472, 6_730.0) == (
        "run 3: evaluating 1.77M/1.77M env steps (100 %)"
    )


# --------------------------------------------------------------------------- real entry point


@pytest.fixture(scope="module")
def one_run_grid(tmp_path_factory):
    """The smoke grid with MAPPO only and 1 evaluation round of 4 instances, and a
    compilation cache both modes share: the suite's own when `make test` sets one (the smoke
    run already compiled this cell's training programs), else a fresh one (the second run
    loads the first one's programs). Its evaluation programs are not the smoke run's (2
    rounds of 8): the first run compiles them, so its evaluation lasts past a poll of the
    display. They are those of tests/test_reevaluate.py's re-evaluation of the smoke grid's
    MAPPO run at 1 round of 4 instances, which runs later on the same worker and loads them."""
    folder = tmp_path_factory.mktemp("progress")
    text = SMOKE_GRID.read_text().replace("algorithm: [mappo, tasrp]", "algorithm: [mappo]")
    text = text.replace("rounds: 2", "rounds: 1").replace("instances: 8", "instances: 4")
    assert "algorithm: [mappo]" in text and "rounds: 1" in text and "instances: 4" in text
    grid = folder / "one.yaml"
    grid.write_text(text.replace("name: smoke", "name: progress"))
    return grid, os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(folder / "jax-cache")


def _run_args(grid, folder) -> list[str]:
    return [str(TASRP), "run", str(grid), "--db", str(folder / "p.db"), "--checkpoints",
            str(folder / "ck"), "--log-dir", str(folder / "logs")]


@pytest.mark.slow
def test_tasrp_run_without_a_terminal_prints_progress_lines(one_run_grid, smoke_run, tmp_path):
    del smoke_run  # runs after the smoke grid, in its group, to load its compiled programs
    grid, cache = one_run_grid
    done = subprocess.run(
        _run_args(grid, tmp_path), cwd=tmp_path, capture_output=True, text=True, timeout=1500,
        env=cli_env({"JAX_COMPILATION_CACHE_DIR": str(cache)}), check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stderr.splitlines()
    label = "run 1 mappo mixed clean s0"
    assert any(line.startswith(f"{label}: compiling 0/1.15k") for line in lines)
    assert any(line.startswith(f"{label}: evaluating scenario ") for line in lines)
    assert f"{label}: done 1.15k/1.15k env steps (100 %)" in lines
    assert "progress: 1/1 runs finished" in lines
    # The worker's log has every phase change: it sees each write itself.
    log = next((tmp_path / "logs").glob("*.log")).read_text()
    assert f"{label}: compiling 0/1.15k env steps (0 %)" in log
    for k in (1, 2, 3):
        assert f"{label}: evaluating scenario {k} of 3 1.15k/1.15k env steps (100 %)" in log
    assert f"{label}: done 1.15k/1.15k env steps (100 %)" in log


@pytest.mark.slow
def test_tasrp_run_on_a_terminal_shows_the_live_display(one_run_grid, smoke_run, tmp_path):
    del smoke_run  # as above
    grid, cache = one_run_grid
    controller, terminal = pty.openpty()
    env = cli_env({"JAX_COMPILATION_CACHE_DIR": str(cache), "COLUMNS": "160", "TERM": "xterm"})
    process = subprocess.Popen(
        _run_args(grid, tmp_path), cwd=tmp_path, stdin=terminal, stdout=terminal,
        stderr=terminal, env=env, close_fds=True,
    )
    os.close(terminal)
    output = b""
    deadline = time.monotonic() + 1500
    while time.monotonic() < deadline:
        ready, _, _ = select.select([controller], [], [], 1.0)
        if ready:
            try:
                chunk = os.read(controller, 65536)
            except OSError:  # the terminal closed: the command exited
                break
            if not chunk:
                break
            output += chunk
        elif process.poll() is not None:
            break
    os.close(controller)
    assert process.wait(timeout=60) == 0, output.decode(errors="replace")[-3000:]
    text = output.decode(errors="replace")
    assert "runs finished" in text and "run 1 mappo clean seed 0" in text
    assert "\x1b[" in text and "━" in text  # a drawn, redrawn bar
    assert "compiling" in text or "training" in text or "evaluating" in text
