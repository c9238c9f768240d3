"""The committed results: registry/results.db, the reports built from it and the paper
baseline stay consistent (issue 7: `tasrp report --all` on a fresh checkout rebuilds
every table; `tasrp check registry/baselines/paper.json` passes on the committed database).

Both run the real entry point on a copy of the database, so the committed file is never
touched (a store opened on an older schema would migrate it).
"""

import json
import shutil

import pytest

from tests.entrypoint import ROOT, run_tasrp

REGISTRY_DB = ROOT / "registry" / "results.db"
PAPER_BASELINE = ROOT / "registry" / "baselines" / "paper.json"
REPORTS = ROOT / "reports"


def _last_build() -> dict:
    """How reports/ was last built (the grids and training layouts it reports);
    scripts/device_collect.sh rebuilds reports/ and paper.json from the same grids."""
    return json.loads((REPORTS / "index.json").read_text())["last_build"]


def _experiment_args(last_build: dict) -> list[str]:
    return [arg for name in last_build["experiments"] for arg in ("-e", name)]


@pytest.fixture()
def database_copy(tmp_path):
    copy = tmp_path / "results.db"
    shutil.copyfile(REGISTRY_DB, copy)
    return copy


def test_the_paper_baseline_passes_on_the_committed_database(database_copy, tmp_path):
    result = run_tasrp("check", str(PAPER_BASELINE), "--db", str(database_copy),
                       *_experiment_args(_last_build()), cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    baseline = json.loads(PAPER_BASELINE.read_text())
    compared = sum(len(entry["metrics"]) for entry in baseline["entries"])
    assert f"{compared} compared: {compared} pass, 0 fail, 0 missing" in result.stdout
    assert "not in the baseline" not in result.stdout  # every evaluated key is gated


def test_the_committed_tables_are_what_the_committed_database_rebuilds(database_copy, tmp_path):
    last_build = _last_build()
    out = tmp_path / "reports"
    result = run_tasrp(
        "report", "--all", "--db", str(database_copy), "--out", str(out),
        "--training-scenario", last_build["training_scenario"], *_experiment_args(last_build),
        cwd=ROOT, timeout=300.0,  # trajectory artifacts are recorded relative to the root
    )
    assert result.returncode == 0, result.stdout + result.stderr
    tables = sorted(p.name for p in REPORTS.glob("*") if p.suffix in (".md", ".csv", ".json")
                    and p.name not in ("README.md", "index.json"))
    assert "claims.md" in tables and "table6.csv" in tables
    stale = [name for name in tables if (out / name).read_bytes() != (REPORTS / name).read_bytes()]
    assert not stale, f"reports/ is stale; rebuild with `tasrp report --all`: {stale}"
