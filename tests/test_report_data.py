"""Reports read from a real SQLite database built through the store's API.

DATABASE FIXTURE: every row comes from tests/reportdb.py (generated numbers, not results).
The frames must hold exactly what was inserted, only for done runs; every table and figure
must build from the database; gaps and unfinished runs must be reported as missing.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from pathlib import Path

import matplotlib.image
import numpy as np
import pandas as pd
import pytest
import typer
from reportdb import (
    ALL_SCENARIOS,
    CURVE_STEPS,
    FAILURE_TEXT,
    add_done_run,
    build_fixture_database,
    parse_markdown_table,
)
from scipy import stats as scipy_stats
from typer.testing import CliRunner

from tasrp.config import make_run_config
from tasrp.report import build
from tasrp.report.cli import report_command
from tasrp.report.data import (
    EVALUATION_METRICS,
    RunSelectionError,
    builder_evaluations,
    check_one_config_per_cell,
    load_report_data,
    pick_trajectories,
)

DPI = 60
DONE = {("tasrp", "clean", 0), ("tasrp", "clean", 1), ("mappo", "clean", 0),
        ("mappo", "clean", 1), ("tasrp", "noisy", 0), ("tasrp-no-cost", "clean", 0)}


@pytest.fixture(scope="module")
def fixture_db(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reportdb")
    return build_fixture_database(folder / "results.db", folder / "artifacts")


@pytest.fixture(scope="module")
def data(fixture_db):
    return load_report_data(fixture_db.url)


@pytest.fixture(scope="module")
def report(fixture_db, tmp_path_factory):
    out = tmp_path_factory.mktemp("reports")
    written = build.build_report(fixture_db.url, out, all=True, bootstrap_reps=200, dpi=DPI)
    return out, written


def _done_ids(fixture_db) -> list[int]:
    return sorted(fixture_db.run_ids[key] for key in DONE)


def _rounds_of(fixture_db, run_ids, scenario, metric) -> list[float]:
    return [
        getattr(row, metric)
        for run_id in run_ids
        for row in fixture_db.evaluations[run_id]
        if row.scenario == scenario
    ]


# --------------------------------------------------------------------------- frames


def test_runs_frame_lists_every_run_with_its_status_and_provenance(fixture_db, data):
    runs = data.runs.set_index("run_id")
    assert sorted(runs.index) == sorted(fixture_db.run_ids.values())
    status = {key: runs.loc[run_id, "status"] for key, run_id in fixture_db.run_ids.items()}
    assert status[("happo", "clean", 0)] == "queued"
    assert status[("hatrpo", "clean", 0)] == "failed"
    assert {k for k, s in status.items() if s == "done"} == DONE
    mappo = runs.loc[fixture_db.run_id("mappo")]
    assert (mappo["git_commit"], bool(mappo["git_dirty"]), mappo["device_name"]) == (
        "fixturecommit1", True, "fixture-gpu x1")
    assert mappo["experiments"] == "fixture-main"
    assert (mappo["commits"], mappo["devices"]) == ("fixturecommit1 (dirty)", "fixture-gpu x1")
    # seed 1 trained on two cards over two attempts: the latest in device_name, both listed
    two_cards = runs.loc[fixture_db.run_id("mappo", seed=1)]
    assert two_cards["device_name"] == "fixture-gpu x1"
    assert two_cards["devices"] == "fixture-h200 x1; fixture-gpu x1"
    assert two_cards["commits"] == "fixturecommit2; fixturecommit1"
    assert mappo["spec_paths"] == "fixture-main.yaml"
    for run_id, wall in fixture_db.wall_time_s.items():
        assert runs.loc[run_id, "wall_time_s"] == wall
        assert runs.loc[run_id, "throughput"] == fixture_db.throughput[run_id]
        assert runs.loc[run_id, "env_steps_done"] == 1152
    failed = runs.loc[fixture_db.run_id("hatrpo")]
    assert FAILURE_TEXT in failed["error"]
    assert list(data.unfinished["run_id"]) == [fixture_db.run_id("happo"),
                                               fixture_db.run_id("hatrpo")]


def test_evaluation_frame_holds_exactly_the_rounds_of_done_runs(fixture_db, data):
    frame = data.evaluations
    assert sorted(frame["run_id"].unique()) == _done_ids(fixture_db)
    # The queued and the failed run wrote partial rows; none of them is a result.
    assert fixture_db.run_id("happo") not in set(frame["run_id"])
    assert set(frame["scenario"]) == {"mixed"}  # the training distribution
    for run_id in _done_ids(fixture_db):
        mine = frame[frame["run_id"] == run_id].sort_values(["eval_scenario", "round"])
        inserted = sorted(fixture_db.evaluations[run_id], key=lambda r: (r.scenario, r.round))
        assert list(mine["eval_scenario"]) == [r.scenario for r in inserted]
        assert list(mine["round"]) == [r.round for r in inserted]
        for metric in EVALUATION_METRICS:
            expected = [math.nan if getattr(r, metric) is None else getattr(r, metric)
                        for r in inserted]
            np.testing.assert_array_equal(mine[metric].to_numpy(dtype=float), expected)
    mappo = frame[frame["run_id"] == fixture_db.run_id("mappo")]
    assert set(mappo["eval_scenario"]) == {"random", "blocking"}


def test_builder_frame_names_the_validation_scenario_scenario(data):
    renamed = builder_evaluations(data.evaluations)
    assert set(renamed["train_scenario"]) == {"mixed"}
    assert list(renamed["scenario"]) == list(data.evaluations["eval_scenario"])
    assert "eval_scenario" not in renamed.columns


def test_curve_frame_drops_null_points_and_unfinished_runs(fixture_db, data):
    curves = data.curves
    assert sorted(curves["run_id"].unique()) == _done_ids(fixture_db)
    assert "mean_length" not in set(curves["metric"])  # its only point was NaN -> NULL
    for run_id in _done_ids(fixture_db):
        mine = curves[curves["run_id"] == run_id]
        expected = sorted((m, s, v) for s, m, v in fixture_db.curves[run_id] if not math.isnan(v))
        got = sorted(zip(mine["metric"], mine["env_step"], mine["value"], strict=True))
        assert got == expected
    assert sorted(curves["env_step"].unique()) == list(CURVE_STEPS)


def test_trajectory_artifacts_become_views_and_stale_files_are_reported(fixture_db, data):
    drawn = {(r.run_id, r.eval_scenario) for r in data.trajectories}
    tasrp, mappo0, mappo1 = (fixture_db.run_id("tasrp"), fixture_db.run_id("mappo"),
                             fixture_db.run_id("mappo", seed=1))
    assert drawn == {(tasrp, s) for s in ALL_SCENARIOS} | {(mappo0, "random")}
    assert len(data.trajectory_problems) == 1
    assert data.trajectory_problems[0].startswith(f"run {mappo1}: ")
    assert "file not found" in data.trajectory_problems[0]
    record = next(r for r in data.trajectories if (r.run_id, r.eval_scenario) == (tasrp, "gate"))
    with np.load(fixture_db.trajectories[tasrp]["gate"]) as npz:
        uav, target, obstacles = npz["uav"], npz["target"], npz["obstacles"]
    np.testing.assert_array_equal(record.layout.uav_starts, uav[0])
    np.testing.assert_array_equal(record.layout.target_start, target[0])
    np.testing.assert_array_equal(record.trajectory.uav_trajectories[1], uav[:, 1])
    np.testing.assert_array_equal(record.trajectory.obstacles, obstacles)
    assert (record.layout.arena_radius, record.trajectory.arena_height) == (3.0, 3.0)
    assert (record.outcome, record.captured) == ("truncated", True)
    # mappo's file records only the arrays: the arena comes from the run's stored config
    # (EnvParams defaults, radius 3 m, z_max 3 m) and the outcome is unknown.
    bare = next(r for r in data.trajectories if r.run_id == mappo0)
    assert (bare.layout.arena_radius, bare.trajectory.arena_height) == (3.0, 3.0)
    assert (bare.outcome, bare.captured) == (None, None)
    assert bare.describe() == f"run {mappo0} (mappo, seed 0)"


def test_trajectory_choice_prefers_tasrp_then_the_lowest_seed(data, fixture_db):
    chosen = pick_trajectories(data.trajectories, ("mappo", "tasrp"))
    assert chosen["random"].run_id == fixture_db.run_id("mappo")
    assert chosen["gate"].run_id == fixture_db.run_id("tasrp")
    assert list(pick_trajectories(data.trajectories, ("tasrp",))) == list(ALL_SCENARIOS)


# --------------------------------------------------------------------------- tables


def _read(report, name: str) -> str:
    out, _ = report
    return (out / name).read_text(encoding="utf-8")


def test_every_table_and_figure_is_written_with_an_index(report):
    out, written = report
    expected = {f"{t}.{s}" for t in build.TABLE_NAMES.values() for s in ("md", "tex", "csv",
                                                                         "json")}
    # The diagnostics figure needs validation-protocol curves, which the fixture lacks.
    expected |= {f"{f}.{s}" for f in build.FIGURE_NAMES.values() for s in ("png", "pdf")
                 if f != "diagnostics"}
    expected |= {"README.md", "index.json", "index.html"}
    assert {p.name for p in written} == expected
    assert all(p.parent == out and p.stat().st_size > 0 for p in written)


def test_table6_cells_are_the_inserted_rounds_and_gaps_say_missing(report, fixture_db):
    rows = parse_markdown_table(_read(report, "table6.md"))
    assert len(rows) == 3 * 4 * 5
    cell = {(r["scenario"], r["metric"], r["algorithm"]): r for r in rows}
    seeds = [fixture_db.run_id("tasrp", seed=0), fixture_db.run_id("tasrp", seed=1)]
    for scenario in ALL_SCENARIOS:
        values = _rounds_of(fixture_db, seeds, scenario, "success_rate")
        mean, std = statistics.mean(values), statistics.stdev(values)
        row = cell[(scenario, "success_rate", "tasrp")]
        assert row["ours"] == f"{mean:.3f} ± {std:.3f}"
        assert (row["n_runs"], row["n_rounds"]) == ("2", "6")
        collisions = [sum(r.inter_uav_collisions for r in fixture_db.evaluations[i]
                          if r.scenario == scenario) for i in seeds]
        assert float(cell[(scenario, "inter_uav_collisions", "tasrp")]["ours"]) == (
            statistics.mean(collisions))
    gate = cell[("gate", "success_rate", "mappo")]
    assert gate["ours"] == "MISSING"
    assert "no evaluation on this scenario" in gate["missing"]
    # happo's run is queued (its partial rows are not results), hatrpo's failed.
    for algorithm in ("happo", "hatrpo", "macpo"):
        row = cell[("random", "success_rate", algorithm)]
        assert row["ours"] == "MISSING"
        assert row["missing"] == (f"MISSING: algorithm={algorithm} noise=clean scenario=random "
                                  "(no evaluated runs); fill with experiments/paper-main.yaml")
    frame = pd.read_csv(Path(report[0]) / "table6.csv")
    assert len(frame) == 60
    tasrp_random = frame[(frame["scenario"] == "random") & (frame["metric"] == "success_rate")
                         & (frame["algorithm"] == "tasrp")]
    values = _rounds_of(fixture_db, seeds, "random", "success_rate")
    assert tasrp_random["ours_mean"].item() == pytest.approx(statistics.mean(values), abs=1e-12)


def test_table7_intervals_are_t_intervals_of_each_policys_rounds(report, fixture_db):
    rows = parse_markdown_table(_read(report, "table7.md"))
    # One row per (scenario, metric, algorithm), plus the second seed of tasrp (every
    # scenario) and of mappo (random, blocking; its gate is one MISSING row).
    assert len(rows) == 3 * 2 * 5 + 3 * 2 + 2 * 2
    for seed in (0, 1):
        values = _rounds_of(fixture_db, [fixture_db.run_id("mappo", seed=seed)], "blocking",
                            "obstacle_crash_rate")
        half = scipy_stats.t.ppf(0.975, len(values) - 1) * statistics.stdev(values) / (
            math.sqrt(len(values)))
        mean = statistics.mean(values)
        row = next(r for r in rows if (r["scenario"], r["metric"], r["algorithm"], r["seed"])
                   == ("blocking", "obstacle_crash_rate", "mappo", str(seed)))
        assert row["ours"] == f"[{mean - half:.3f}, {mean + half:.3f}]"
        assert row["n_rounds"] == str(len(values))


def test_table2_ranges_span_the_three_scenarios(report, fixture_db):
    rows = {(r["algorithm"], r["metric"]): r for r in parse_markdown_table(_read(report,
                                                                                 "table2.md"))}
    assert len(rows) == 5 * 4
    seeds = [fixture_db.run_id("tasrp", seed=s) for s in (0, 1)]
    means = [statistics.mean(_rounds_of(fixture_db, seeds, s, "boundary_crash_rate"))
             for s in ALL_SCENARIOS]
    assert rows[("tasrp", "boundary_crash_rate")]["ours"] == f"{min(means):.3f}–{max(means):.3f}"
    assert rows[("mappo", "success_rate")]["ours"] == "MISSING"  # gate never evaluated


def test_table8_times_come_from_done_runs_only(report, fixture_db):
    rows = {r["algorithm"]: r for r in parse_markdown_table(_read(report, "table8.md"))}
    seeds = [fixture_db.run_id("tasrp", seed=s) for s in (0, 1)]
    hours = statistics.mean(fixture_db.wall_time_s[i] for i in seeds) / 3600
    assert rows["tasrp"]["ours_hours"] == f"{hours:.3f}"
    throughput = statistics.mean(fixture_db.throughput[i] for i in seeds)
    assert rows["tasrp"]["ours_env_steps_per_s"] == f"{throughput:.0f}"
    assert rows["tasrp"]["ours_env_steps"] == "1152"
    assert rows["tasrp"]["devices"] == "fixture-cpu x1"
    assert rows["mappo"]["devices"] == "fixture-gpu x1, fixture-h200 x1"  # every attempt's
    assert rows["happo"]["ours_hours"] == "MISSING"  # queued, with 5 s of a given-back attempt
    assert rows["hatrpo"]["ours_hours"] == "MISSING"  # failed


def test_table9_averages_the_noisy_run_over_scenarios(report, fixture_db):
    rows = {(r["algorithm"], r["noise"], r["metric"]): r
            for r in parse_markdown_table(_read(report, "table9.md"))}
    assert len(rows) == 3 * 2 * 4
    noisy = [fixture_db.run_id("tasrp", "noisy")]
    success = statistics.mean(statistics.mean(_rounds_of(fixture_db, noisy, s, "success_rate"))
                              for s in ALL_SCENARIOS)
    assert rows[("tasrp", "noisy", "success_rate")]["ours"] == f"{success:.3f}"
    collisions = sum(sum(_rounds_of(fixture_db, noisy, s, "inter_uav_collisions"))
                     for s in ALL_SCENARIOS)
    assert float(rows[("tasrp", "noisy", "inter_uav_collisions")]["ours"]) == collisions
    assert "paper-noise.yaml" in rows[("mappo", "noisy", "success_rate")]["missing"]


def test_table10_holds_the_ablation_run_and_latex_parses(report, fixture_db):
    rows = parse_markdown_table(_read(report, "table10.md"))
    assert len(rows) == 3 * 4 * 6
    nocost = [r for r in rows if r["algorithm"] == "tasrp-no-cost"]
    assert all(r["ours"] != "MISSING" and r["n_runs"] == "1" for r in nocost)
    assert all(r["ours"] == "MISSING" and "paper-ablation.yaml" in r["missing"]
               for r in rows if r["algorithm"] == "tasrp-no-gate")
    latex = _read(report, "table10.tex")
    body = latex.split(r"\midrule")[1].split(r"\bottomrule")[0].strip().splitlines()
    assert len(body) == len(rows)
    assert all(line.endswith(r"\\") and line.count(" & ") == 8 for line in body)
    with open(Path(report[0]) / "table10.csv", newline="") as handle:
        assert len(list(csv.DictReader(handle))) == len(rows)


# --------------------------------------------------------------------------- figures


# The diagnostics figure draws validation-protocol curves: tests/test_report_calibration.py.
@pytest.mark.parametrize("request_name", [n for n in build.FIGURE_NAMES if n != "diagnostics"])
def test_figures_are_drawn_labelled_and_written(request_name, report, data):
    out, _ = report
    options = build.BuildOptions("mixed", bootstrap_reps=0, dpi=DPI)
    figure = build.build_figure(request_name, data.for_training_scenario("mixed"), options)
    axes = [ax for ax in figure.figure.axes if ax.has_data() or ax.get_title()]
    assert axes
    for ax in axes:
        assert ax.get_xlabel() and ax.get_ylabel(), (request_name, ax.get_title())
        if hasattr(ax, "get_zlabel"):
            assert ax.get_zlabel() == "z (m)"
        assert ax.has_data(), (request_name, ax.get_title())
    image = matplotlib.image.imread(out / f"{build.FIGURE_NAMES[request_name]}.png")
    height, width = image.shape[:2]
    assert width >= 300 and height >= 200
    assert image[..., :3].std() > 0.05  # not blank
    assert (out / f"{build.FIGURE_NAMES[request_name]}.pdf").read_bytes().startswith(b"%PDF")


def test_curve_figures_draw_done_clean_runs_and_name_absent_methods(data):
    options = build.BuildOptions("mixed", bootstrap_reps=0, dpi=DPI)
    figure = build.build_figure("success", data, options)
    legend = [t.get_text() for t in figure.figure.axes[0].get_legend().get_texts()]
    assert legend[:2] == ["TASRP (Ours) (n=2)", "MAPPO (n=2)"]
    assert "HAPPO: missing data" in legend and "MACPO: missing data" in legend
    assert figure.missing == ("happo:success_rate", "hatrpo:success_rate", "macpo:success_rate")
    assert set(figure.run_ids) == {str(i) for i in (1, 2, 3, 4)}


def test_layout_and_trajectory_figures_use_one_tasrp_episode_per_scenario(data, fixture_db):
    options = build.BuildOptions("mixed", bootstrap_reps=0, dpi=DPI)
    for request_name in ("layouts", "trajectories"):
        figure = build.build_figure(request_name, data, options)
        titles = [ax.get_title() for ax in figure.figure.axes]
        assert titles == ["(a) random scenario", "(b) blocking scenario", "(c) gate scenario"]
        assert figure.run_ids == (str(fixture_db.run_id("tasrp")),)
        assert figure.missing == ()
        assert (f"gate: run {fixture_db.run_id('tasrp')} (tasrp, seed 0; truncated, captured)"
                in figure.caption)


# --------------------------------------------------------------------------- README and index


def test_readme_names_files_database_provenance_and_what_is_missing(report, fixture_db):
    out, written = report
    readme = _read(report, "README.md")
    for path in written:
        if path.name not in ("README.md", "index.json"):
            assert path.name in readme
    assert f"`sqlite:///{fixture_db.path.resolve()}`" in readme
    assert "fixturecommit1 (dirty)" in readme and "fixture-gpu x1" in readme
    happo, hatrpo = fixture_db.run_id("happo"), fixture_db.run_id("hatrpo")
    assert f"- run {happo} (happo, mixed, clean, seed 0): queued; experiment fixture-pending" in (
        readme)
    assert f"- run {hatrpo} (hatrpo, mixed, clean, seed 0): failed (attempt 1: {FAILURE_TEXT})" in (
        readme)
    assert "--retry-failed" in readme
    assert "MISSING: algorithm=macpo noise=clean scenario=gate (no evaluated runs); fill with " \
           "experiments/paper-main.yaml" in readme
    assert "file not found" in readme  # the stale trajectory artifact
    index = json.loads(_read(report, "index.json"))
    table6 = index["items"]["table6"]
    assert table6["runs"] == [str(i) for i in (1, 2, 3, 4)]
    assert len(table6["missing"]) == 10


def test_a_partial_rebuild_keeps_earlier_items_in_the_readme(fixture_db, tmp_path):
    written = build.build_report(fixture_db.url, tmp_path, tables=["ablation"],
                                 bootstrap_reps=0, dpi=DPI)
    assert {p.name for p in written} == {"table10.md", "table10.tex", "table10.csv",
                                         "table10.json", "index.json", "README.md"}
    build.build_report(fixture_db.url, tmp_path, figures=["success"], bootstrap_reps=0, dpi=DPI)
    index = json.loads((tmp_path / "index.json").read_text())
    assert list(index["items"]) == ["table10", "figure3"]
    (tmp_path / "table10.md").unlink()
    for suffix in ("tex", "csv", "json"):
        (tmp_path / f"table10.{suffix}").unlink()
    build.build_report(fixture_db.url, tmp_path, figures=["crash"], bootstrap_reps=0, dpi=DPI)
    index = json.loads((tmp_path / "index.json").read_text())
    assert list(index["items"]) == ["figure3", "figure4"]  # deleted files leave the index
    assert "table10" not in (tmp_path / "README.md").read_text()


def test_runs_of_several_training_distributions_need_a_choice(tmp_path):
    fixture = build_fixture_database(tmp_path / "mixed.db", tmp_path / "artifacts")
    run_id = add_done_run(fixture, "fixture-random", "tasrp", "random")
    with pytest.raises(build.ReportRequestError, match=r"several layout distributions \(mixed, "
                                                         r"random\)"):
        build.build_report(fixture.url, tmp_path / "out", tables=["main"])
    build.build_report(fixture.url, tmp_path / "out", tables=["main"], training_scenario="mixed",
                       bootstrap_reps=0)
    readme = (tmp_path / "out" / "README.md").read_text()
    assert f"run {run_id} (tasrp, trained on random)" in readme
    rows = parse_markdown_table((tmp_path / "out" / "table6.md").read_text())
    tasrp = next(r for r in rows if (r["scenario"], r["metric"], r["algorithm"]) ==
                 ("random", "success_rate", "tasrp"))
    assert tasrp["n_runs"] == "2"  # the random-trained run is not pooled in


def test_runs_that_differ_beyond_their_seed_are_not_pooled_until_an_experiment_is_chosen(
    tmp_path,
):
    fixture = build_fixture_database(tmp_path / "two-configs.db", tmp_path / "artifacts")
    other = add_done_run(fixture, "fixture-other", "tasrp", "mixed", num_envs=32)
    out = tmp_path / "out"
    with pytest.raises(build.ReportRequestError, match="differ beyond their seed") as refused:
        build.build_report(fixture.url, out, tables=["main"])
    message = str(refused.value)
    assert "tasrp/mixed/clean" in message and "train.num_envs: 16, 32" in message
    assert f"run {other} (fixture-other)" in message
    assert f"run {fixture.run_id('tasrp')} (fixture-main)" in message
    assert not out.exists()

    build.build_report(fixture.url, out, tables=["main"], experiments=["fixture-main"],
                       bootstrap_reps=0)
    rows = parse_markdown_table((out / "table6.md").read_text())
    tasrp = next(r for r in rows if (r["scenario"], r["metric"], r["algorithm"]) ==
                 ("random", "success_rate", "tasrp"))
    assert tasrp["n_runs"] == "2"  # fixture-main's seeds 0 and 1, not the 32-env run
    assert "experiments: fixture-main;" in (out / "README.md").read_text()
    build.build_report(fixture.url, out, tables=["main"], experiments=["fixture-other"],
                       bootstrap_reps=0)
    rows = parse_markdown_table((out / "table6.md").read_text())
    tasrp = next(r for r in rows if (r["scenario"], r["metric"], r["algorithm"]) ==
                 ("random", "success_rate", "tasrp"))
    assert tasrp["n_runs"] == "1"


def test_an_unknown_experiment_is_named_with_the_ones_there(fixture_db, tmp_path):
    with pytest.raises(build.ReportRequestError, match=(
        r"no experiment 'fixture-mian' in the database; it holds: fixture-ablation, "
        r"fixture-main, fixture-noise, fixture-pending"
    )):
        build.build_report(fixture_db.url, tmp_path, tables=["main"], experiments=["fixture-mian"])


# --------------------------------------------------------------------------- command line


@pytest.fixture(scope="module")
def cli():
    app = typer.Typer()
    app.command("report")(report_command)
    app.command("other")(lambda: None)  # two commands: `report` is addressed by name
    return app


def test_report_command_builds_the_named_items(cli, fixture_db, tmp_path):
    result = CliRunner().invoke(
        cli, ["report", "--table", "time", "--figure", "layouts", "--db", fixture_db.url,
              "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    printed = [Path(line).name for line in result.stdout.splitlines()]
    assert printed == ["table8.md", "table8.tex", "table8.csv", "table8.json", "figure7.png",
                       "figure7.pdf", "index.json", "README.md"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--table", "mian"], "unknown table 'mian'; allowed: summary, main, ci, time, noise, "
                              "ablation"),
        (["--figure", "sucess"], "unknown figure 'sucess'; allowed: success, crash, collisions, "
                                 "tradeoff, layouts, trajectories, ablation-curves, "
                                 "ablation-tradeoff"),
        ([], "nothing to build"),
        (["--all", "--training-scenario", "maze"], "training scenario 'maze'; allowed"),
    ],
)
def test_report_command_rejects_bad_requests_with_exit_2(cli, fixture_db, tmp_path, args,
                                                         message):
    result = CliRunner().invoke(cli, ["report", *args, "--db", fixture_db.url,
                                      "--out", str(tmp_path / "out")])
    assert result.exit_code == 2
    assert message in result.output
    assert not (tmp_path / "out").exists()


def test_report_command_chooses_grids_with_experiment(cli, tmp_path):
    fixture = build_fixture_database(tmp_path / "two-configs.db", tmp_path / "artifacts")
    add_done_run(fixture, "fixture-other", "tasrp", "mixed", num_envs=32)
    args = ["report", "--table", "time", "--db", fixture.url, "--out", str(tmp_path / "out")]
    refused = CliRunner().invoke(cli, args)
    assert refused.exit_code == 2
    assert "choose the grids with --experiment" in refused.output
    chosen = CliRunner().invoke(cli, [*args, "-e", "fixture-main", "--experiment",
                                      "fixture-noise"])
    assert chosen.exit_code == 0, chosen.output
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert index["last_build"]["experiments"] == ["fixture-main", "fixture-noise"]
    # Only --all writes the page, so only --all points to it.
    assert not (tmp_path / "out" / "index.html").exists() and "index.html" not in chosen.output


def test_report_command_on_a_missing_database_exits_2_and_creates_nothing(cli, tmp_path):
    result = CliRunner().invoke(cli, ["report", "--all", "--db", str(tmp_path / "none.db")])
    assert result.exit_code == 2
    assert "no database at" in result.output
    assert not (tmp_path / "none.db").exists()


def test_report_help_carries_an_example(cli):
    result = CliRunner().invoke(cli, ["report", "--help"])
    assert result.exit_code == 0
    assert "Example: tasrp report --table ablation" in result.output
    assert "ablation-tradeoff" in result.output


def test_a_field_left_out_at_its_default_is_named_by_its_value_when_cells_differ():
    dtypes = ("float32", "bfloat16")
    configs = [make_run_config("tasrp", train={"compute_dtype": d}) for d in dtypes]
    cell_configs = []
    for config in configs:
        data = json.loads(config.canonical_json())
        del data["seed"]
        cell_configs.append(json.dumps(data, sort_keys=True))
    runs = pd.DataFrame({
        "run_id": [1, 2], "status": "done", "algorithm": "tasrp", "scenario": "mixed",
        "noise": "clean", "protocol": "test", "experiments": ["grid-f32", "grid-bf16"],
        "cell_config": cell_configs,
    })
    with pytest.raises(RunSelectionError) as refused:
        check_one_config_per_cell(runs)
    assert "train.compute_dtype: 'float32', 'bfloat16'" in str(refused.value)
