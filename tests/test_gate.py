"""The CI metric gate: baseline parsing, comparison, and `tasrp check` on a real database.

The comparison tests use small hand-made frames whose expected values are worked out in
the comments. The command tests use the DATABASE FIXTURE of tests/reportdb.py (generated
numbers inserted through the store's API, not results).
"""

from __future__ import annotations

import copy
import json
import math
import statistics

import pandas as pd
import pytest
import typer
from entrypoint import SMOKE_GRID
from reportdb import add_done_run, build_fixture_database
from typer.testing import CliRunner

from tasrp.report.cli import check_command
from tasrp.report.gate import (
    DEFAULT_TOLERANCES,
    EXIT_BAD_INPUT,
    EXIT_OK,
    EXIT_REGRESSION,
    BaselineError,
    Tolerance,
    baseline_changes,
    compare,
    current_metrics,
    default_tolerances,
    exit_code,
    make_baseline,
    parse_baseline,
    unbaselined_keys,
)


def valid_baseline() -> dict:
    return {
        "schema": 1,
        "grid": "experiments/smoke.yaml",
        "created": "2026-12-14T00:00:00+00:00",
        "commit": "abc123",
        "tolerances": {
            "success_rate": {"direction": "higher_is_better", "max_regression": 0.1},
            "obstacle_crash_rate": {"direction": "lower_is_better", "max_regression": 0.05},
        },
        "entries": [
            {"algorithm": "tasrp", "scenario": "mixed", "noise": "clean",
             "eval_scenario": "gate", "metrics": {"success_rate": 0.8,
                                                  "obstacle_crash_rate": 0.1}},
        ],
    }


def rounds_frame(rows: list[tuple]) -> pd.DataFrame:
    """(run_id, algorithm, eval_scenario, round, success, obstacle crash) with training
    scenario mixed and clean observations."""
    return pd.DataFrame(
        [
            {"run_id": r, "algorithm": a, "scenario": "mixed", "noise": "clean",
             "eval_scenario": e, "round": i, "success_rate": s, "obstacle_crash_rate": o}
            for r, a, e, i, s, o in rows
        ]
    )


# --------------------------------------------------------------------------- parsing


def test_a_valid_baseline_round_trips():
    parsed = parse_baseline(valid_baseline())
    assert parsed.tolerances["success_rate"] == Tolerance("higher_is_better", 0.1)
    assert parsed.entries[0].key == ("tasrp", "mixed", "clean", "gate")
    expected = valid_baseline()
    expected["tolerances"] = dict(sorted(expected["tolerances"].items()))
    expected["entries"][0]["metrics"] = dict(sorted(expected["entries"][0]["metrics"].items()))
    assert parsed.to_dict() == expected


def _broken(change) -> dict:
    data = copy.deepcopy(valid_baseline())
    change(data)
    return data


MALFORMED = [
    ("schema-2", lambda d: d.update(schema=2), "schema: got 2"),
    ("schema-bool", lambda d: d.update(schema=True), "schema: got True"),
    ("no-entries-key", lambda d: d.pop("entries"), "missing keys ['entries']"),
    ("extra-key", lambda d: d.update(notes="x"), "unknown keys ['notes']"),
    ("empty-entries", lambda d: d.update(entries=[]), "entries: expected a non-empty list"),
    ("direction", lambda d: d["tolerances"]["success_rate"].update(direction="up"),
     "tolerances.success_rate.direction: got 'up'"),
    ("negative", lambda d: d["tolerances"]["success_rate"].update(max_regression=-0.1),
     "must be >= 0"),
    ("string-limit", lambda d: d["tolerances"]["success_rate"].update(max_regression="0.1"),
     "expected a number"),
    ("unknown-metric", lambda d: d["tolerances"].update(speed={"direction": "higher_is_better",
                                                               "max_regression": 1}),
     "tolerances.speed: unknown metric"),
    ("untolerated", lambda d: d["entries"][0]["metrics"].update(boundary_crash_rate=0.0),
     "['boundary_crash_rate'] have no entry in tolerances"),
    ("nan", lambda d: d["entries"][0]["metrics"].update(success_rate=math.nan),
     "expected a finite number"),
    ("entry-key", lambda d: d["entries"][0].pop("noise"), "entries[0]: expected the keys"),
    ("duplicate", lambda d: d["entries"].append(copy.deepcopy(d["entries"][0])), "appears twice"),
    ("not-an-object", lambda d: d.update(tolerances=[]), "tolerances: expected an object"),
]


@pytest.mark.parametrize(("change", "message"), [m[1:] for m in MALFORMED],
                         ids=[m[0] for m in MALFORMED])
def test_malformed_baselines_are_refused_naming_the_key(change, message):
    with pytest.raises(BaselineError) as err:
        parse_baseline(_broken(change))
    assert message in str(err.value)


# --------------------------------------------------------------------------- comparison


def test_current_values_average_rounds_within_a_run_then_runs():
    frame = rounds_frame([
        (1, "tasrp", "gate", 0, 0.5, 0.0), (1, "tasrp", "gate", 1, 1.0, 0.0),
        (2, "tasrp", "gate", 0, 0.0, 0.5), (2, "tasrp", "gate", 1, 0.0, 0.5),
        (2, "tasrp", "gate", 2, 0.0, 0.5), (2, "tasrp", "gate", 3, 1.0, 0.5),
    ])
    row = current_metrics(frame, ["success_rate", "obstacle_crash_rate"]).iloc[0]
    # Run 1: 0.75, run 2: 0.25 -> 0.5 (pooling the six rounds would give 2.5 / 6).
    assert row["success_rate"] == 0.5
    assert row["obstacle_crash_rate"] == 0.25
    assert row["n_runs"] == 2


@pytest.mark.parametrize(
    ("success", "crash", "statuses"),
    [
        # 0.8 - 0.7 = 0.1000000000000001 in floats: exactly at the allowed drop, passes.
        (0.7, 0.15, {"success_rate": "pass", "obstacle_crash_rate": "pass"}),
        (0.6875, 0.15, {"success_rate": "fail", "obstacle_crash_rate": "pass"}),
        (0.9, 0.1625, {"success_rate": "pass", "obstacle_crash_rate": "fail"}),
        (1.0, 0.0, {"success_rate": "pass", "obstacle_crash_rate": "pass"}),  # improvements
    ],
)
def test_each_metric_regresses_only_past_its_tolerance_in_its_direction(success, crash,
                                                                        statuses):
    frame = rounds_frame([(1, "tasrp", "gate", 0, success, crash)])
    comparisons = compare(parse_baseline(valid_baseline()), frame)
    assert {c.metric: c.status for c in comparisons} == statuses
    by_metric = {c.metric: c for c in comparisons}
    assert by_metric["success_rate"].delta == pytest.approx(success - 0.8)
    assert by_metric["success_rate"].allowed == ">= 0.7"
    assert by_metric["obstacle_crash_rate"].allowed == "<= 0.15"
    expected = EXIT_REGRESSION if "fail" in statuses.values() else EXIT_OK
    assert exit_code(comparisons) == expected


def test_a_baseline_key_absent_now_is_missing_and_says_why():
    baseline = valid_baseline()
    baseline["entries"].append({"algorithm": "mappo", "scenario": "mixed", "noise": "clean",
                                "eval_scenario": "gate", "metrics": {"success_rate": 0.5}})
    frame = rounds_frame([(1, "tasrp", "gate", 0, 0.1, 0.9)])  # also a regression
    runs = pd.DataFrame([{"algorithm": "mappo", "scenario": "mixed", "noise": "clean",
                          "status": "failed"}])
    comparisons = compare(parse_baseline(baseline), frame, runs)
    missing = [c for c in comparisons if c.status == "missing"]
    assert [(c.key[0], c.metric) for c in missing] == [("mappo", "success_rate")]
    assert missing[0].note == "no run is done (runs: failed 1)"
    assert math.isnan(missing[0].current)
    assert exit_code(comparisons) == EXIT_BAD_INPUT  # missing outranks the regression
    without_runs = compare(parse_baseline(baseline), frame)
    assert [c.note for c in without_runs if c.status == "missing"] == ["no evaluated done run"]


def test_a_metric_never_recorded_now_is_missing():
    frame = rounds_frame([(1, "tasrp", "gate", 0, 0.8, math.nan)])
    statuses = {c.metric: c.status for c in compare(parse_baseline(valid_baseline()), frame)}
    assert statuses == {"success_rate": "pass", "obstacle_crash_rate": "missing"}


def test_new_baselines_hold_every_key_and_changes_are_listed():
    frame = rounds_frame([
        (1, "tasrp", "gate", 0, 0.5, 0.25), (1, "tasrp", "gate", 1, 1.0, 0.25),
        (2, "mappo", "random", 0, 0.25, math.nan),
    ])
    tolerances = parse_baseline(valid_baseline()).tolerances
    new = make_baseline(frame, tolerances, grid="g.yaml", created="now", commit=None)
    assert [(e.key, e.metrics) for e in new.entries] == [
        (("mappo", "mixed", "clean", "random"), {"success_rate": 0.25}),
        (("tasrp", "mixed", "clean", "gate"), {"obstacle_crash_rate": 0.25,
                                               "success_rate": 0.75}),
    ]
    old = parse_baseline(valid_baseline())
    assert baseline_changes(old, new) == [
        "added algorithm=mappo scenario=mixed noise=clean eval_scenario=random: "
        "{'success_rate': 0.25}",
        "changed algorithm=tasrp scenario=mixed noise=clean eval_scenario=gate "
        "obstacle_crash_rate: 0.1 -> 0.25",
        "changed algorithm=tasrp scenario=mixed noise=clean eval_scenario=gate "
        "success_rate: 0.8 -> 0.75",
    ]
    assert baseline_changes(new, new) == []
    assert unbaselined_keys(old, frame) == [("mappo", "mixed", "clean", "random")]
    assert parse_baseline(new.to_dict()) == new


def test_default_tolerances_are_valid_and_directed():
    tolerances = default_tolerances()
    assert tolerances["success_rate"].direction == "higher_is_better"
    assert all(t.direction == "lower_is_better" for m, t in tolerances.items()
               if m != "success_rate")
    assert set(tolerances) == set(DEFAULT_TOLERANCES)


# --------------------------------------------------------------------------- tasrp check


@pytest.fixture(scope="module")
def databases(tmp_path_factory):
    """The fixture database and the same one with every tasrp success rate 0.25 lower."""
    folder = tmp_path_factory.mktemp("gate")
    same = build_fixture_database(folder / "base.db", folder / "art-base")
    worse = build_fixture_database(folder / "worse.db", folder / "art-worse", success_shift=0.25)
    return same, worse


@pytest.fixture(scope="module")
def cli():
    app = typer.Typer()
    app.command("check")(check_command)
    app.command("other")(lambda: None)  # two commands: `check` is addressed by name
    return app


def _check(cli, *args):
    return CliRunner().invoke(cli, ["check", *map(str, args)])


def _expected_entries(fixture) -> dict[tuple, dict[str, float]]:
    """Reference: per key, the mean over runs of each run's mean over rounds."""
    per_run: dict[tuple, dict[str, list[float]]] = {}
    done = {run_id for run_id in fixture.wall_time_s}
    for (algorithm, noise, _seed), run_id in fixture.run_ids.items():
        if run_id not in done:
            continue
        for scenario in ("random", "blocking", "gate"):
            rows = [r for r in fixture.evaluations[run_id] if r.scenario == scenario]
            if not rows:
                continue
            means = per_run.setdefault((algorithm, "mixed", noise, scenario), {})
            for metric in DEFAULT_TOLERANCES:
                means.setdefault(metric, []).append(
                    statistics.mean(getattr(r, metric) for r in rows))
    return {k: {m: statistics.mean(v) for m, v in d.items()} for k, d in per_run.items()}


def test_update_writes_a_baseline_that_the_same_database_passes(cli, databases, tmp_path):
    same, _ = databases
    path = tmp_path / "registry" / "ci.json"
    result = _check(cli, path, "--db", same.url, "--update")
    assert result.exit_code == 0, result.output
    assert "creating" in result.output and "new baseline: 11 entries" in result.output
    stored = json.loads(path.read_text())
    assert stored["grid"] == ("fixture-ablation.yaml, fixture-main.yaml, fixture-noise.yaml")
    assert stored["commit"] == "fixturecommit0,fixturecommit1"
    assert stored["tolerances"] == dict(sorted(DEFAULT_TOLERANCES.items()))
    entries = {tuple(e[k] for k in ("algorithm", "scenario", "noise", "eval_scenario")):
               e["metrics"] for e in stored["entries"]}
    expected = _expected_entries(same)
    assert set(entries) == set(expected)
    for key, metrics in expected.items():
        assert entries[key] == pytest.approx(metrics, abs=1e-12)

    result = _check(cli, path, "--db", same.url)
    assert result.exit_code == 0, result.output
    assert "44 compared: 44 pass, 0 fail, 0 missing" in result.output
    assert "tasrp check: passed" in result.output


def test_a_planted_regression_fails_with_exit_1(cli, databases, tmp_path):
    same, worse = databases
    path = tmp_path / "ci.json"
    assert _check(cli, path, "--db", same.url, "--update").exit_code == 0
    result = _check(cli, path, "--db", worse.url)
    assert result.exit_code == 1, result.output
    # tasrp's success drops by exactly 0.25 > 0.125 on its 3 clean and 3 noisy keys.
    assert "44 compared: 38 pass, 6 fail, 0 missing" in result.output
    failed = [line for line in result.output.splitlines() if " fail " in line]
    assert len(failed) == 6
    assert all("tasrp " in line and "success_rate" in line and "-0.25" in line
               for line in failed)
    assert "FAILED (regression)" in result.output


def test_a_baseline_key_absent_from_the_database_exits_2(cli, databases, tmp_path):
    same, _ = databases
    baseline = valid_baseline()
    baseline["entries"][0]["algorithm"] = "hatrpo"  # its only run failed
    path = tmp_path / "ci.json"
    path.write_text(json.dumps(baseline))
    result = _check(cli, path, "--db", same.url)
    assert result.exit_code == 2
    assert "MISSING algorithm=hatrpo scenario=mixed noise=clean eval_scenario=gate" in (
        result.output)
    assert "no run is done (runs: failed 1)" in result.output
    assert "not in the baseline (not compared): algorithm=tasrp" in result.output


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "not valid JSON"),
        (json.dumps(_broken(lambda d: d.update(schema=7))), "malformed baseline: schema: got 7"),
    ],
)
def test_a_malformed_baseline_file_exits_2(cli, databases, tmp_path, text, message):
    path = tmp_path / "ci.json"
    path.write_text(text)
    result = _check(cli, path, "--db", databases[0].url)
    assert result.exit_code == 2
    assert message in result.output
    result = _check(cli, path, "--db", databases[0].url, "--update")
    assert result.exit_code == 2  # an unreadable baseline is not overwritten either
    assert path.read_text() == text


def test_no_baseline_is_written_without_update(cli, databases, tmp_path):
    path = tmp_path / "ci.json"
    result = _check(cli, path, "--db", databases[0].url)
    assert result.exit_code == 2
    assert "create it deliberately with --update" in result.output
    assert not path.exists()


def test_update_keeps_tolerances_and_prints_what_changed(cli, databases, tmp_path):
    same, worse = databases
    path = tmp_path / "ci.json"
    assert _check(cli, path, "--db", same.url, "--update").exit_code == 0
    stored = json.loads(path.read_text())
    stored["tolerances"]["success_rate"]["max_regression"] = 0.3
    path.write_text(json.dumps(stored))
    assert _check(cli, path, "--db", worse.url).exit_code == 0  # 0.25 < 0.3 now
    result = _check(cli, path, "--db", worse.url, "--update")
    assert result.exit_code == 0
    changed = [line for line in result.output.splitlines() if "changed" in line]
    assert len(changed) == 6 and all("success_rate" in line for line in changed)
    assert json.loads(path.read_text())["tolerances"]["success_rate"]["max_regression"] == 0.3
    written = path.read_bytes()
    again = _check(cli, path, "--db", worse.url, "--update")
    assert "no change in entries or tolerances" in again.output and "left as is" in again.output
    assert path.read_bytes() == written  # not rewritten: `created` keeps its date


def test_run_smoke_refuses_a_database_argument(cli, tmp_path):
    result = _check(cli, tmp_path / "ci.json", "--run-smoke", "--db", tmp_path / "x.db")
    assert result.exit_code == 2
    assert "leave out --db" in result.output


def test_check_refuses_to_pool_runs_of_different_configs_until_an_experiment_is_chosen(
    cli, tmp_path
):
    fixture = build_fixture_database(tmp_path / "two-configs.db", tmp_path / "artifacts")
    path = tmp_path / "ci.json"
    assert _check(cli, path, "--db", fixture.url, "--update").exit_code == 0
    add_done_run(fixture, "fixture-other", "tasrp", "mixed", num_envs=32)
    refused = _check(cli, path, "--db", fixture.url)
    assert refused.exit_code == 2
    assert "train.num_envs: 16, 32" in refused.output
    chosen = _check(cli, path, "--db", fixture.url, "-e", "fixture-main", "-e", "fixture-noise",
                    "-e", "fixture-ablation")
    assert chosen.exit_code == 0, chosen.output
    assert "44 compared: 44 pass, 0 fail, 0 missing" in chosen.output


def test_check_help_carries_an_example(cli):
    result = CliRunner().invoke(cli, ["check", "--help"])
    assert result.exit_code == 0
    assert "Example: tasrp check registry/baselines/ci.json --run-smoke" in result.output


@pytest.mark.slow
def test_run_smoke_reports_a_smoke_run_that_did_not_finish(cli, tmp_path):
    """The smoke grid goes through the real `tasrp run` in a subprocess; a grid it rejects
    (exit 2 there) makes the gate exit 1 with that output, and no baseline is written."""
    grid = tmp_path / "bad-smoke.yaml"
    smoke = SMOKE_GRID.read_text()
    grid.write_text(smoke.replace("[mappo, tasrp]", "[mappo, ppo]"))
    path = tmp_path / "ci.json"
    result = _check(cli, path, "--run-smoke", "--smoke-grid", grid, "--update")
    assert result.exit_code == 1, result.output
    assert "the smoke grid did not finish (exit 2)" in result.output
    assert "key `grid.algorithm[1]`: got 'ppo'" in result.output
    assert not path.exists()
