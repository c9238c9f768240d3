"""The calibration table and diagnostics figure (issue 30) on the report fixture database
plus two validation-protocol runs with planted rounds and curves; a validation run never
enters the paper's tables."""

from __future__ import annotations

import json
import math

import matplotlib.image
import pandas as pd
import pytest
from dbfixtures import claim_one
from entrypoint import run_tasrp
from reportdb import ALL_SCENARIOS, build_fixture_database, parse_markdown_table
from sqlalchemy import select

from tasrp.contract import EvaluationRow
from tasrp.platform.grid import parse_grid
from tasrp.platform.queue import complete_run, enqueue_grid
from tasrp.platform.results import write_curves, write_evaluations
from tasrp.report import build
from tasrp.report import calibration as cal
from tasrp.report import figures as fg
from tasrp.report import table_types as tt
from tasrp.report.data import load_report_data
from tasrp.report.gate import default_tolerances, make_baseline
from tasrp.store.database import open_database
from tasrp.store.schema import Run

INSTANCES = 8
CALIBRATION_GRID = """
name: fixture-calibration
base: {train: {num_envs: 16, hidden_sizes: [32, 32]}}
grid: {algorithm: [tasrp, mappo], scenario: [mixed], noise: [clean], seed: [0]}
eval: {rounds: 2, instances: 8, protocol: validation}
budget: {total_env_steps: 1152}
"""
# algorithm -> per round (successes, obstacle crashes, boundary crashes, collisions) of 8
PLANTED = {
    "tasrp": ((7, 1, 0, 0), (6, 1, 0, 0)),
    "mappo": ((5, 2, 1, 1), (4, 3, 0, 0)),
}
MAPPO_SCENARIOS = ("random", "blocking")  # never evaluated on gate
# algorithm -> (metric, values at env steps 384, 768, 1152, 1536)
CURVES = {
    "tasrp": {
        "lambda_c": (0.0, 2.0, 5.0, 3.0),  # 3 of 4 points inside (0, 10)
        "policy_std": (0.5, 0.55, 0.6, 0.62),
        "entropy": (1.0, 1.1, 1.2, 1.25),
        "episode_cost": (0.9, 0.6, 0.4, 0.3),
    },
    # No entropy curve recorded; lambda_c at 0 throughout, as every learner without a
    # multiplier records it.
    "mappo": {"policy_std": (0.5, 0.8, 1.1, 1.3), "lambda_c": (0.0, 0.0, 0.0, 0.0)},
}
STEPS = (384, 768, 1152, 1536)


def _rows(algorithm: str) -> list[EvaluationRow]:
    scenarios = MAPPO_SCENARIOS if algorithm == "mappo" else ALL_SCENARIOS
    return [
        EvaluationRow(
            scenario=scenario, round=index, instances=INSTANCES,
            success_rate=success / INSTANCES, obstacle_crash_rate=obstacle / INSTANCES,
            boundary_crash_rate=boundary / INSTANCES, inter_uav_collisions=collisions,
        )
        for scenario in scenarios
        for index, (success, obstacle, boundary, collisions) in enumerate(PLANTED[algorithm])
    ]


@pytest.fixture(scope="module")
def database(tmp_path_factory):
    """The report fixture plus the done validation runs of `CALIBRATION_GRID`:
    (fixture, {algorithm: validation run id})."""
    folder = tmp_path_factory.mktemp("calibration")
    fixture = build_fixture_database(folder / "results.db", folder / "artifacts")
    db = open_database(fixture.path)
    validation = {}
    try:
        enqueue_grid(db, parse_grid(CALIBRATION_GRID, "fixture-calibration.yaml"))
        with db.session(write=False) as session:
            queued = session.execute(
                select(Run.id, Run.algorithm, Run.config_json).where(Run.status == "queued")
            ).all()
        for run_id, algorithm, config_json in queued:
            if json.loads(config_json)["eval"]["protocol"] != "validation":
                continue
            lease = claim_one(db, "fixture-worker", run_id=run_id)
            write_curves(db, lease, [
                (step, metric, value)
                for metric, values in CURVES[algorithm].items()
                for step, value in zip(STEPS, values, strict=True)
            ])
            write_evaluations(db, lease, _rows(algorithm))
            complete_run(db, lease, wall_time_s=10.0)
            validation[algorithm] = run_id
    finally:
        db.close()
    assert set(validation) == {"tasrp", "mappo"}
    return fixture, validation


@pytest.fixture(scope="module")
def report(database, tmp_path_factory):
    fixture, _ = database
    out = tmp_path_factory.mktemp("report")
    build.build_report(fixture.url, out, tables=["calibration", "main", "ci"],
                       figures=["diagnostics"], bootstrap_reps=50, dpi=40)
    return out


def test_calibration_rows_hold_the_planted_rates_shares_and_curves(database, report):
    _, validation = database
    rows = {r["algorithm"]: r for r in parse_markdown_table((report / "calibration.md")
                                                            .read_text())}
    assert list(rows) == ["tasrp", "mappo", "happo", "hatrpo", "macpo"]
    tasrp, mappo = rows["tasrp"], rows["mappo"]
    assert tasrp["run_id"] == str(validation["tasrp"])
    # tasrp: success (7 + 6) / 16, obstacle 2 / 16, boundary 0, no collision.
    for scenario in ALL_SCENARIOS:
        assert tasrp[scenario] == "0.812 / 0.125 / 0.000 / 0.00 %"
    # mappo: success 9 / 16, obstacle 5 / 16, boundary 1 / 16, collisions 1 of 16 episodes.
    assert mappo["random"] == "0.562 / 0.312 / 0.062 / 6.25 %"
    assert mappo["gate"] == tt.MISSING
    assert "mappo noise=clean scenario=gate" in mappo["missing"]
    assert tasrp["policy_std"] == "0.620" and tasrp["entropy"] == "1.250"
    assert tasrp["lambda_c"] == "3.000 (inside (0, 10): 75 % of points)"
    assert mappo["policy_std"] == "1.300" and mappo["entropy"] == cal.NOT_RECORDED
    assert mappo["lambda_c"] == "none (no multiplier)"
    numbers = pd.read_csv(report / "calibration.csv").set_index("algorithm")
    assert numbers.loc["tasrp", "final_lambda_c"] == 3.0
    assert pd.isna(numbers.loc["mappo", ["final_lambda_c", "lambda_c_inside_share"]]).all()
    assert "FAIL" not in tasrp["check"] and "success >= 0.75: ok" in tasrp["check"]
    assert "lambda_c in (0, cap) mostly: ok" in tasrp["check"]
    assert "collisions <= 0.5 %: FAIL" in mappo["check"] and "std < 1: FAIL" in mappo["check"]
    for algorithm in ("happo", "hatrpo", "macpo"):
        assert rows[algorithm]["check"] == tt.MISSING
        assert rows[algorithm]["missing"].endswith("experiments/calibration/defaults.yaml")
    frame = pd.read_csv(report / "calibration.csv")
    row = frame[frame["algorithm"] == "mappo"].iloc[0]
    assert row["collision_share"] == pytest.approx(2 / 32)  # both scenarios pooled
    assert row["blocking_collisions"] == pytest.approx(1 / 16)
    assert math.isnan(row["gate_success"])


def test_a_lambda_c_mostly_at_a_bound_fails_its_check():
    evaluations = pd.DataFrame(
        [{"run_id": 1, "algorithm": "macpo", "noise": "clean", "scenario": s, "round": 0,
          "instances": 8, "success_rate": 0.5, "obstacle_crash_rate": 0.0,
          "boundary_crash_rate": 0.0, "inter_uav_collisions": 0} for s in ALL_SCENARIOS]
    )
    runs = pd.DataFrame([{"run_id": 1, "algorithm": "macpo", "scenario": "mixed",
                          "noise": "clean", "seed": 0, "git_commit": "c", "device_name": "d",
                          "wall_time_s": 1.0, "throughput": 1.0,
                          "cell_config": json.dumps({"tasrp": {"lagrange_max": 4.0}})}])
    curves = pd.DataFrame({"run_id": 1, "env_step": [1, 2, 3, 4], "metric": "lambda_c",
                           "value": [0.0, 4.0, 4.0, 1.0]})  # cap 4: one point inside
    table = cal.build_calibration_table(evaluations, runs, curves)
    row = table.frame[table.frame["algorithm"] == "macpo"].iloc[0]
    assert row["lambda_c_inside_share"] == pytest.approx(0.25)
    assert "lambda_c in (0, cap) mostly: FAIL" in row["check"]
    assert "std < 1: not recorded" in row["check"]


def test_a_validation_run_never_enters_the_paper_tables(database, report):
    fixture, validation = database
    paper_tasrp = {fixture.run_id("tasrp", seed=s) for s in (0, 1)}
    for name in ("table6", "table7"):
        meta = json.loads((report / f"{name}.json").read_text())
        runs = set(meta["provenance"]["run_ids"])
        assert not runs & {str(r) for r in validation.values()}, name
        assert {str(r) for r in paper_tasrp} <= runs
    rows = parse_markdown_table((report / "table6.md").read_text())
    tasrp = next(r for r in rows if (r["scenario"], r["metric"], r["algorithm"])
                 == ("random", "success_rate", "tasrp"))
    assert tasrp["n_runs"] == "2"  # the two fixture-main seeds, not the validation run
    calibration = json.loads((report / "calibration.json").read_text())
    assert set(calibration["provenance"]["run_ids"]) == {str(r) for r in validation.values()}


def test_a_baseline_gates_test_protocol_runs_only(database, tmp_path):
    fixture, _ = database
    baseline = tmp_path / "baseline.json"
    result = run_tasrp("check", str(baseline), "--db", fixture.url, "--update", cwd=tmp_path,
                       timeout=300.0)
    assert result.returncode == 0, result.stdout + result.stderr
    data = load_report_data(fixture.url)
    expected = make_baseline(data.for_protocol("test").evaluations, default_tolerances(),
                             grid=None, created="", commit="")
    pooled = make_baseline(data.evaluations, default_tolerances(), grid=None, created="",
                           commit="")
    assert expected.entries != pooled.entries  # the validation runs would move the entries
    written = json.loads(baseline.read_text())["entries"]
    assert written == expected.to_dict()["entries"]


def test_diagnostics_figure_draws_one_line_per_run_and_names_the_absent_curves(database,
                                                                               report):
    fixture, validation = database
    index = json.loads((report / "index.json").read_text())
    item = index["items"]["diagnostics"]
    assert set(item["runs"]) == {str(r) for r in validation.values()}
    assert any("mappo seed 0 recorded no entropy curve" in gap for gap in item["missing"])
    assert not any("lambda_c" in gap and "mappo" in gap for gap in item["missing"])
    image = matplotlib.image.imread(report / "diagnostics.png")
    assert image.shape[0] > 100 and image.std() > 0
    assert (report / "diagnostics.pdf").read_bytes().startswith(b"%PDF")
    # The curves as the report reads them: MAPPO's stored lambda_c zeros are not among them.
    curves = load_report_data(fixture.url).curves
    figure = fg.build_diagnostics_figure(curves[curves["run_id"].isin(validation.values())])
    lines = [len(ax.get_lines()) for ax in figure.figure.axes[:4]]
    assert lines == [1, 2, 1, 1]  # entropy, policy std, lambda_c, episode cost
    assert set(figure.missing) == {"mappo seed 0:entropy", "mappo seed 0:episode_cost"}


def test_all_builds_the_diagnostics_only_where_the_curves_exist(database, tmp_path):
    fixture, _ = database
    plain = build_fixture_database(tmp_path / "plain.db", tmp_path / "artifacts")
    written = build.build_report(plain.url, tmp_path / "plain", all=True, bootstrap_reps=20,
                                 dpi=30)
    names = {p.name for p in written}
    assert "diagnostics.png" not in names and "calibration.md" in names
    written = build.build_report(fixture.url, tmp_path / "with", all=True, bootstrap_reps=20,
                                 dpi=30)
    assert "diagnostics.png" in {p.name for p in written}
