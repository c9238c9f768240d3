"""`tasrp report` as a person uses it (issue 34 item 2): a table asked for by name prints
in the terminal and writes nothing; --format pipes it; --all without --out writes to
reports/<database name>/, never over the committed reports/."""

from __future__ import annotations

import csv
import hashlib
import io
import json
from pathlib import Path

import pytest
from reportdb import build_fixture_database
from typer.testing import CliRunner

from tasrp.cli import app
from tasrp.report.cli import default_out_dir


@pytest.fixture(scope="module")
def fixture_db(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reportdb")
    return build_fixture_database(folder / "results.db", folder / "artifacts")


def _tree(root: Path) -> dict[str, str]:
    """Every file under `root` with its sha256."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture
def workdir(tmp_path, monkeypatch, fixture_db):
    """A working folder holding a committed-looking reports/ and a copy of the database."""
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "table8.md").write_text("committed\n")
    (tmp_path / "tasrp.db").write_bytes(Path(fixture_db.path).read_bytes())
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_a_named_table_prints_ours_beside_the_paper_and_writes_nothing(workdir):
    before = _tree(workdir)
    result = CliRunner().invoke(app, ["report", "--table", "time", "--db", "tasrp.db"])
    assert result.exit_code == 0, result.output
    assert "Table 8" in result.stdout
    header = next(line for line in result.stdout.splitlines() if "ours_hours" in line)
    assert "paper_hours" in header
    # happo has no done run in the fixture: its cell is MISSING, counted once per grid.
    assert "MISSING" in result.stdout and "cells MISSING; fill with" in result.stdout
    assert "Nothing written" in result.stdout
    assert _tree(workdir) == before


def test_missing_cells_are_dim_on_a_terminal(workdir, fixture_db):
    from rich.console import Console

    from tasrp.report.build import build_tables
    from tasrp.report.cli import print_table

    (table,), _ = build_tables(fixture_db.url, ["time"])
    console = Console(file=io.StringIO(), force_terminal=True, color_system="standard",
                      width=200)
    print_table(console, table)
    assert "\x1b[2mMISSING" in console.file.getvalue()  # SGR 2: dim


@pytest.mark.parametrize("output_format", ["md", "csv", "json", "tex"])
def test_format_pipes_the_table_to_stdout_and_writes_nothing(workdir, output_format):
    before = _tree(workdir)
    result = CliRunner().invoke(
        app, ["report", "--table", "time", "--db", "tasrp.db", "--format", output_format]
    )
    assert result.exit_code == 0, result.output
    text = result.stdout
    if output_format == "md":
        assert text.startswith("**Table 8.") and "| algorithm |" in text
    elif output_format == "csv":
        rows = list(csv.DictReader(io.StringIO(text)))
        assert [r["algorithm"] for r in rows] == ["tasrp", "mappo", "happo", "hatrpo", "macpo"]
        assert rows[2]["ours_hours"] == "MISSING"
    elif output_format == "json":
        document = json.loads(text)
        assert list(document) == ["table8"]
        assert document["table8"]["columns"][0] == "algorithm"
        assert document["table8"]["missing"]
    else:
        assert text.startswith("% Runs") and r"\begin{tabular}" in text
    assert _tree(workdir) == before


def test_all_without_out_writes_to_a_folder_named_after_the_database(workdir):
    committed = _tree(workdir / "reports")
    result = CliRunner().invoke(app, ["report", "--all", "--db", "tasrp.db"])
    assert result.exit_code == 0, result.output
    assert all(Path(line).parts[:2] == ("reports", "tasrp") for line in result.stdout.split())
    after = _tree(workdir / "reports")
    assert {k: v for k, v in after.items() if not k.startswith("tasrp/")} == committed
    assert "tasrp/index.json" in after and "tasrp/table8.md" in after
    assert "Training budget:" in result.stderr
    assert "open reports/tasrp/index.html" in result.stderr


def test_the_default_folder_is_named_after_the_sqlite_file_or_the_database():
    assert default_out_dir("tasrp.db") == Path("reports/tasrp")
    assert default_out_dir("registry/results.db") == Path("reports/results")
    assert default_out_dir("postgresql+psycopg://u:secret@host/paper") == Path("reports/paper")


def test_the_budget_is_stated_against_the_papers():
    import pandas as pd

    from tasrp.report.build import budget_lines, budget_share, training_budget

    quickstart = pd.DataFrame({"total_env_steps": [1_769_472, 1_769_472]})
    assert training_budget(quickstart) == (
        "1.769 M transitions per run = 0.432 % of the paper's 409.6 M"
    )
    (line, _) = budget_lines({"budget": training_budget(quickstart),
                              "budget_share": budget_share(quickstart)})
    assert "`tasrp report --all --db registry/results.db`" in line
    paper = pd.DataFrame({"total_env_steps": [409_583_616]})  # whole iterations, just short
    (line, _) = budget_lines(
        {"budget": training_budget(paper), "budget_share": budget_share(paper)}
    )
    assert line == "Training budget: 409.6 M transitions per run = 100 % of the paper's 409.6 M."


def test_the_readme_header_states_the_budget_and_where_the_paper_comparison_is(workdir):
    result = CliRunner().invoke(app, ["report", "--table", "time", "--db", "tasrp.db",
                                      "--out", "mine"])
    assert result.exit_code == 0, result.output
    header = (workdir / "mine" / "README.md").read_text().split("| item |")[0]
    assert "Training budget: 0.001152 M transitions per run = 0.000281 % of the paper's " \
           "409.6 M." in header
    assert "`tasrp report --all --db registry/results.db`" in header
