"""The edges of the command line (issue 34 item 5, issue 33 item 7): argument errors
answered before the training or report stack loads, third-party noise silenced and real
warnings kept, ISO times in `runs show`, `status` saying plainly what runs (and what is
stale), `env show` writing under a git-ignored folder."""

from __future__ import annotations

import inspect
import io
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from dbfixtures import claim_one, tiny_grid
from entrypoint import ROOT, cli_env
from typer.testing import CliRunner

from tasrp import _LineFilter
from tasrp.cli import app
from tasrp.platform.queue import complete_run, enqueue_grid, report_progress
from tasrp.store.database import open_database

HEAVY_MODULES = ("jax", "pandas", "matplotlib", "scipy", "mujoco", "brax")


def _python(code: str, *options: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, *options, "-c", code], cwd=ROOT, env=cli_env(), capture_output=True,
        text=True, timeout=300, check=False,
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["report", "--table", "bogus"], "unknown table 'bogus'"),
        (["report", "--figure", "nope", "--db", "absent.db"], "unknown figure 'nope'"),
        (["report"], "nothing to build"),
        (["report", "--table", "main", "--training-scenario", "maze"],
         "training scenario 'maze'"),
        (["report", "--all", "--format", "csv"], "--format prints tables to stdout"),
    ],
)
def test_report_argument_errors_exit_2_without_importing_the_heavy_stack(argv, message):
    code = (
        "import atexit, sys\n"
        "atexit.register(lambda: print('LOADED', sorted(m for m in "
        f"{HEAVY_MODULES!r} if m in sys.modules), file=sys.stderr))\n"
        "from tasrp.cli import app\n"
        f"sys.argv = ['tasrp', *{argv!r}]\n"
        "app()\n"
    )
    done = _python(code)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr
    assert "LOADED []" in done.stderr, done.stderr


def test_the_brax_maintenance_warning_is_silenced_and_other_warnings_are_kept():
    done = _python(
        "import warnings, tasrp\n"
        "warnings.warn('Brax System, piplines and environments are not actively being "
        "maintained. Please see MJX', UserWarning)\n"
        "warnings.warn('a real warning', UserWarning)\n",
        "-W", "always",  # every warning shown, as under a user's PYTHONWARNINGS
    )
    assert done.returncode == 0, done.stderr
    assert "a real warning" in done.stderr
    assert "not actively being" not in done.stderr


def test_importing_mujoco_mjx_through_tasrp_prints_no_warp_lines():
    import importlib.util

    if importlib.util.find_spec("warp") is not None:
        pytest.skip("NVIDIA warp is installed here: mujoco prints nothing to silence")
    done = _python("import tasrp, mujoco.mjx, sys; print('after'); print('err', file=sys.stderr)")
    assert done.returncode == 0, done.stderr
    assert "Failed to import" not in done.stdout + done.stderr
    assert done.stdout == "after\n" and "err" in done.stderr


def test_the_line_filter_drops_only_the_named_lines_even_when_printed_in_pieces():
    target = io.StringIO()
    quiet = _LineFilter(target, ("Failed to import warp:",))
    print("Failed to import warp:", "No module named 'warp'", file=quiet)
    print("Failed to import something else", file=quiet)
    quiet.write("tail without newline")
    quiet.flush()
    assert target.getvalue() == "Failed to import something else\ntail without newline"


# --------------------------------------------------------------------------- database views


@pytest.fixture
def two_runs(tmp_path):
    """Run 1 done (12 s), run 2 queued."""
    path = tmp_path / "two.db"
    db = open_database(path)
    enqueue_grid(db, tiny_grid(name="demo", seeds="[0, 1]"))
    complete_run(db, claim_one(db, "w-a"), 12.0)
    db.close()
    return path


def test_runs_show_prints_iso_dates_not_epoch_seconds(two_runs):
    db = open_database(two_runs)
    with db.session(write=False) as session:
        from tasrp.store.schema import Run

        created = session.get(Run, 1).created_at
    db.close()
    result = CliRunner().invoke(app, ["runs", "show", "1", "--db", str(two_runs)])
    assert result.exit_code == 0, result.output
    expected = time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime(int(created)))
    lines = {line.split(": ", 1)[0]: line for line in result.stdout.splitlines()}
    assert lines["created_at"] == f"created_at: {expected}"
    assert str(created) not in result.stdout
    assert "'started_at': '20" in lines["attempt 1"]


def test_status_with_nothing_running_says_so_and_how_to_start_the_queue(two_runs):
    result = CliRunner().invoke(app, ["status", "--db", str(two_runs)])
    assert result.exit_code == 0, result.output
    assert f"nothing running; 1 run(s) waiting: start a worker with `tasrp worker --db " \
           f"{two_runs}`" in result.stdout
    assert "throughput" not in result.stdout and "ETA" not in result.stdout


def test_status_with_everything_done_says_nothing_is_left(tmp_path):
    path = tmp_path / "done.db"
    db = open_database(path)
    enqueue_grid(db, tiny_grid(name="demo", seeds="[0]"))
    complete_run(db, claim_one(db, "w-a"), 1.0)
    db.close()
    result = CliRunner().invoke(app, ["status", "--db", str(path)])
    assert "nothing running and nothing queued" in result.stdout


def test_status_shows_a_run_whose_lease_expired_as_stale(two_runs):
    db = open_database(two_runs)
    lease = claim_one(db, "w-dead", lease_seconds=0.05)
    report_progress(db, lease, 384, 1152, 100.0, lease_seconds=0.05)
    db.close()
    time.sleep(0.3)  # the lease runs out: its worker is gone
    table = CliRunner().invoke(app, ["status", "--db", str(two_runs), "--experiment", "demo"])
    assert table.exit_code == 0, table.output
    assert "stale (lease expired)" in table.stdout
    assert "stale: run(s) 2 (lease expired, worker gone" in table.stdout
    # A dead worker's last throughput is not counted: nothing is live.
    assert "nothing running; 1 run(s) waiting" in table.stdout
    status = json.loads(
        CliRunner().invoke(app, ["status", "--db", str(two_runs), "--json"]).stdout
    )
    runs = {r["id"]: r for r in status["runs"]}
    assert runs[2]["stale"] is True and runs[2]["eta_s"] is None
    assert runs[1]["stale"] is False
    assert status["throughput"] == 0.0


def test_env_show_writes_under_a_git_ignored_folder_by_default():
    from tasrp.cli.env import show_command

    default = inspect.signature(show_command).parameters["out"].default
    ignored = subprocess.run(
        ["git", "check-ignore", "-q", str(Path(default) / "layout.png")], cwd=ROOT, check=False
    )
    assert ignored.returncode == 0, f"{default} is not git-ignored"

