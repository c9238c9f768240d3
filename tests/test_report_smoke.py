"""End to end: the smoke grid trained and evaluated by the real `tasrp run`, then every table
and figure built from that database, and the gate's baseline made and passed on it.

The smoke runs are tiny (1,152 transitions, 2 rounds x 8 episodes): the numbers only show
that the pipeline carries real job output through; they are not meaningful results.
"""

from __future__ import annotations

import json
import subprocess

import matplotlib.image
import pandas as pd
import pytest
import typer
from entrypoint import ROOT, TASRP
from reportdb import parse_markdown_table
from typer.testing import CliRunner

from tasrp.report import build
from tasrp.report.cli import check_command
from tasrp.report.data import load_report_data

SCENARIOS = ("random", "blocking", "gate")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def smoke_db(smoke_run) -> str:
    """The session's smoke grid, run through `tasrp run experiments/smoke.yaml` (conftest)."""
    assert smoke_run.completed.returncode == 0, smoke_run.completed.stderr[-3000:]
    return smoke_run.db


@pytest.fixture(scope="module")
def smoke_report(smoke_db, tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke-reports")
    return out, build.build_report(smoke_db, out, all=True, bootstrap_reps=200, dpi=60)


def test_the_smoke_database_holds_two_done_runs_with_every_round(smoke_db):
    data = load_report_data(smoke_db)
    assert sorted(data.runs["algorithm"]) == ["mappo", "tasrp"]
    assert set(data.runs["status"]) == {"done"}
    assert data.runs["git_commit"].notna().all() and data.runs["device_name"].notna().all()
    per_run = data.evaluations.groupby("run_id")[["eval_scenario", "round"]].apply(
        lambda g: sorted(zip(g["eval_scenario"], g["round"], strict=True)))
    expected = sorted((s, r) for s in SCENARIOS for r in range(2))
    assert all(cells == expected for cells in per_run)
    assert (data.evaluations["instances"] == 8).all()
    assert {"success_rate", "obstacle_crash_rate", "boundary_crash_rate",
            "collision_rate"} <= set(data.curves["metric"])
    assert sorted((t.algorithm, t.eval_scenario) for t in data.trajectories) == sorted(
        (a, s) for a in ("mappo", "tasrp") for s in SCENARIOS)
    assert data.trajectory_problems == ()


def test_every_table_builds_from_the_smoke_database(smoke_report, smoke_db):
    out, written = smoke_report
    assert {p.name for p in written} >= {f"{name}.md" for name in build.TABLE_NAMES.values()}
    data = load_report_data(smoke_db)
    rows = parse_markdown_table((out / "table6.md").read_text())
    assert len(rows) == 60
    for row in rows:
        present = row["algorithm"] in ("mappo", "tasrp")
        assert (row["ours"] != "MISSING") == present, row
        if present:
            assert (row["n_runs"], row["n_rounds"]) == ("1", "2")
    frame = pd.read_csv(out / "table6.csv")
    tasrp = data.evaluations[(data.evaluations["algorithm"] == "tasrp")
                             & (data.evaluations["eval_scenario"] == "gate")]
    cell = frame[(frame["algorithm"] == "tasrp") & (frame["scenario"] == "gate")
                 & (frame["metric"] == "success_rate")]
    assert cell["ours_mean"].item() == pytest.approx(tasrp["success_rate"].mean(), abs=1e-12)
    time_rows = {r["algorithm"]: r for r in parse_markdown_table((out / "table8.md").read_text())}
    assert time_rows["tasrp"]["ours_env_steps"] == "1152"
    assert time_rows["tasrp"]["ours_num_envs"] == "16"  # experiments/smoke.yaml
    for name in ("table2", "table7", "table9", "table10"):
        assert parse_markdown_table((out / f"{name}.md").read_text())
        assert r"\begin{tabular}" in (out / f"{name}.tex").read_text()


def test_every_figure_builds_from_the_smoke_database(smoke_report):
    out, _ = smoke_report
    for name in build.FIGURE_NAMES.values():
        if name == "diagnostics":  # built only from validation-protocol curves
            continue
        image = matplotlib.image.imread(out / f"{name}.png")
        assert image.shape[0] >= 200 and image.shape[1] >= 300, name
        assert image[..., :3].std() > 0.05, name
    index = json.loads((out / "index.json").read_text())
    assert index["items"]["figure8"]["missing"] == []  # one tasrp episode per scenario
    assert index["last_build"]["unfinished"] == []


def test_a_baseline_made_from_the_smoke_database_passes_on_it(smoke_db, tmp_path):
    app = typer.Typer()
    app.command("check")(check_command)
    app.command("other")(lambda: None)
    path = tmp_path / "ci.json"
    made = CliRunner().invoke(app, ["check", str(path), "--db", smoke_db, "--update"])
    assert made.exit_code == 0, made.output
    assert len(json.loads(path.read_text())["entries"]) == 2 * 3
    checked = CliRunner().invoke(app, ["check", str(path), "--db", smoke_db])
    assert checked.exit_code == 0, checked.output
    assert "24 compared: 24 pass, 0 fail, 0 missing" in checked.output


def test_the_versioned_ci_baseline_passes_on_this_commits_smoke_run(smoke_db):
    """The CI metric gate: `tasrp check registry/baselines/ci.json` (the real entry point) on
    the smoke grid this session trained afresh; a regression past a tolerance fails here."""
    checked = subprocess.run(
        [str(TASRP), "check", str(ROOT / "registry/baselines/ci.json"),
         "--db", smoke_db],
        capture_output=True, text=True, timeout=600, check=False,
    )
    assert checked.returncode == 0, checked.stdout[-3000:] + checked.stderr[-3000:]
    assert "0 fail, 0 missing" in checked.stdout
