"""`build_report`: the requested tables and figures, rebuilt from the database alone.

Each table is written as Markdown, LaTeX, CSV (and a JSON sidecar), each figure as PNG
and PDF, into one folder (`reports/` by default). The folder's `index.json` remembers, per
item, the database, runs, commits, devices and gaps of the build that last wrote it, so
`README.md` (regenerated from it every time) names every file present even after a
partial rebuild (`tasrp report --table ablation`).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from tasrp.config import TEST_PROTOCOL, VALIDATION_PROTOCOL, TrainConfig
from tasrp.env.params import SCENARIOS
from tasrp.report import calibration as cal
from tasrp.report import claims as cl
from tasrp.report import figures as fg
from tasrp.report import html as report_html
from tasrp.report import paper_values as pv
from tasrp.report import table_types as tt
from tasrp.report import table_writers as tw
from tasrp.report import tables as tb
from tasrp.report.data import (
    ReportData,
    RunSelectionError,
    builder_evaluations,
    load_report_data,
    pick_trajectories,
    select_runs,
    training_scenarios,
)
from tasrp.report.names import FIGURE_NAMES as FIGURE_NAMES  # re-exported (tests use it)
from tasrp.report.names import (
    TABLE_NAMES,
    TABLE_REQUESTS,
    ReportRequestError,
    resolve_request,
)

INDEX_FILE = "index.json"
README_FILE = "README.md"
TRAJECTORY_PREFERENCE = (*pv.MAIN_ALGORITHMS, *pv.ABLATION_ALGORITHMS[1:])


@dataclasses.dataclass(frozen=True)
class BuildOptions:
    training_scenario: str
    bootstrap_reps: int
    dpi: int


# --------------------------------------------------------------------------- requests


def resolve_training_scenario(runs: pd.DataFrame, requested: str | None) -> str:
    """The training layout distribution to report: `requested`, or the only one the done
    runs use (`mixed` when there are none); several without a choice is an error."""
    if requested is not None:
        if requested not in SCENARIOS:
            raise ReportRequestError(
                f"training scenario {requested!r}; allowed: {', '.join(SCENARIOS)}"
            )
        return requested
    present = training_scenarios(runs)
    if len(present) > 1:
        raise ReportRequestError(
            f"the done runs were trained on several layout distributions ({', '.join(present)}); "
            "choose one with --training-scenario"
        )
    return present[0] if present else "mixed"


# --------------------------------------------------------------------------- building


def build_report(
    db_url: str,
    out_dir: str | Path = "reports",
    tables: Sequence[str] = (),
    figures: Sequence[str] = (),
    all: bool = False,
    *,
    training_scenario: str | None = None,
    experiments: Sequence[str] = (),
    artifact_root: str | Path | None = None,
    bootstrap_reps: int = 2000,
    dpi: int = 150,
) -> list[Path]:
    """Build the requested tables (TABLE_NAMES keys) and figures (FIGURE_NAMES keys) from
    the database at `db_url` into `out_dir`, then rewrite `out_dir/README.md`.

    `experiments` restricts the report to the runs of those grids (every run when empty).
    With `all`, also writes `out_dir/index.html` (tasrp.report.html). Returns every path
    written. Raises ReportRequestError for a bad request (also an
    unknown experiment, or runs of one cell whose configs differ beyond the seed) and the
    store's DatabaseMissingError / SchemaError for a database that cannot be read.
    """
    table_names, figure_names = resolve_request(tables, figures, all)
    data, used, options = load_for_report(
        db_url, training_scenario=training_scenario, experiments=experiments,
        artifact_root=artifact_root, bootstrap_reps=bootstrap_reps, dpi=dpi,
    )
    scenario = options.training_scenario
    if all and _diagnostic_curves(used).empty:
        figure_names = [name for name in figure_names if name != "diagnostics"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    built = datetime.now(UTC).isoformat(timespec="seconds")
    written: list[Path] = []
    items: dict[str, dict[str, Any]] = {}
    built_tables: dict[str, tt.ReportTable] = {}
    for request in table_names:
        table = build_table(request, used, options, built_tables)
        paths = list(tw.write_table(table, out, table.name).values())
        items[table.name] = _table_item(request, table, used, paths, data.database, built, scenario)
        written += paths
    pngs: dict[str, str] = {}
    for request in figure_names:
        figure = build_figure(request, used, options)
        files = fg.write_figure(figure, out, figure.name, dpi=dpi)
        paths = list(files.values())
        pngs[figure.name] = files["png"].name
        items[figure.name] = _figure_item(
            request, figure, used, paths, data.database, built, scenario
        )
        written += paths
    last_build = _last_build(data, used, built, scenario, experiments)
    page = all or (out / report_html.HTML_FILE).exists()
    written += write_index(out, items, last_build, page=page)
    if all:
        index = _read_index(out / INDEX_FILE)
        tables_in_order = [built_tables[TABLE_NAMES[request]] for request in table_names]
        written.append(
            report_html.write_page(
                out, index, tables_in_order, pngs, used.done_runs, budget_lines(last_build)
            )
        )
    return written


def load_for_report(
    db_url: str,
    *,
    training_scenario: str | None = None,
    experiments: Sequence[str] = (),
    artifact_root: str | Path | None = None,
    bootstrap_reps: int = 2000,
    dpi: int = 150,
) -> tuple[ReportData, ReportData, BuildOptions]:
    """The database's report data restricted to `experiments`, the same restricted to the
    training scenario reported, and the build options. Raises ReportRequestError as
    `build_report` does."""
    try:
        data = select_runs(load_report_data(db_url, artifact_root), experiments)
    except RunSelectionError as err:
        raise ReportRequestError(str(err)) from err
    scenario = resolve_training_scenario(data.runs, training_scenario)
    return data, data.for_training_scenario(scenario), BuildOptions(scenario, bootstrap_reps, dpi)


def build_tables(
    db_url: str,
    tables: Sequence[str],
    *,
    training_scenario: str | None = None,
    experiments: Sequence[str] = (),
) -> tuple[list[tt.ReportTable], dict[str, Any]]:
    """The named tables (TABLE_NAMES keys) built from the database, written nowhere, and
    the build's summary (`index.json`'s `last_build`: database, runs used, budget)."""
    table_names, _ = resolve_request(tables, [], False)
    data, used, options = load_for_report(
        db_url, training_scenario=training_scenario, experiments=experiments
    )
    built: dict[str, tt.ReportTable] = {}
    chosen = [build_table(request, used, options, built) for request in table_names]
    now = datetime.now(UTC).isoformat(timespec="seconds")
    return chosen, _last_build(data, used, now, options.training_scenario, experiments)


def budget_share(runs: pd.DataFrame) -> float | None:
    """The largest done run's training budget over the paper's (None without done runs)."""
    if runs.empty:
        return None
    return int(runs["total_env_steps"].max()) / TrainConfig().total_env_steps


def training_budget(runs: pd.DataFrame) -> str:
    """The done runs' training budget against the paper's, e.g. '1.77 M transitions per run
    = 0.43 % of the paper's 409.6 M (400,000 steps x 1,024 envs)'."""
    paper = TrainConfig().total_env_steps
    if runs.empty:
        return f"no done runs; the paper trains {paper / 1e6:.1f} M transitions per run"
    budgets = sorted({int(b) for b in runs["total_env_steps"]})
    ends = budgets if len(budgets) == 1 else [budgets[0], budgets[-1]]
    shown = " to ".join(f"{b / 1e6:.4g} M" for b in ends)
    share = " to ".join(f"{100 * b / paper:.3g} %" for b in ends)
    return f"{shown} transitions per run = {share} of the paper's {paper / 1e6:.1f} M"


def build_table(
    request: str,
    data: ReportData,
    options: BuildOptions,
    built: dict[str, tt.ReportTable] | None = None,
) -> tt.ReportTable:
    """One table (a TABLE_NAMES key) from data already restricted to one training scenario.

    `built` (by output name) holds the tables already built from the same data and
    options, and receives this one: the claims reuse the tables they read (`--all` builds
    Tables 6, 8, 9 and 10 before them) instead of building them again.
    """
    built = {} if built is None else built
    calibration = data.for_protocol(VALIDATION_PROTOCOL)
    data = data.for_protocol(TEST_PROTOCOL)  # the paper's tables: test-protocol runs only
    evaluations = builder_evaluations(data.evaluations)
    runs = data.done_runs
    scenario = options.training_scenario
    boot = {"bootstrap_reps": options.bootstrap_reps}
    builders: dict[str, Callable[[], tt.ReportTable]] = {
        "calibration": lambda: cal.build_calibration_table(
            builder_evaluations(calibration.evaluations), calibration.done_runs,
            calibration.curves, scenario,
        ),
        "summary": lambda: tb.build_table2(evaluations, runs, scenario),
        "main": lambda: tb.build_table6(evaluations, runs, scenario, **boot),
        "ci": lambda: tb.build_table7(evaluations, runs, scenario, **boot),
        "time": lambda: tb.build_table8(runs, scenario),
        "noise": lambda: tb.build_table9(evaluations, runs, scenario, **boot),
        "ablation": lambda: tb.build_table10(evaluations, runs, scenario, **boot),
        "claims": lambda: cl.build_claims(
            {name: table_named(name) for name in cl.TABLES_USED}
        ),
    }

    def table_named(name: str) -> tt.ReportTable:
        if name not in built:
            built[name] = builders[TABLE_REQUESTS[name]]()
        return built[name]

    return table_named(TABLE_NAMES[request])


def build_figure(request: str, data: ReportData, options: BuildOptions) -> fg.ReportFigure:
    """One figure (a FIGURE_NAMES key) from data already restricted to one training scenario:
    the diagnostics of the validation-protocol (calibration) runs, the paper's figures of
    test-protocol runs only."""
    diagnostics = _diagnostic_curves(data)
    data = data.for_protocol(TEST_PROTOCOL)
    evaluations = builder_evaluations(data.evaluations)
    # The paper's training curves are of clean runs; noisy runs would be averaged in.
    curves = data.curves[data.curves["noise"] == "clean"]
    scenario = options.training_scenario
    builders: dict[str, Callable[[], fg.ReportFigure]] = {
        "success": lambda: fg.build_figure3(curves, training_scenario=scenario),
        "crash": lambda: fg.build_figure4(curves, training_scenario=scenario),
        "collisions": lambda: fg.build_figure5(curves, training_scenario=scenario),
        "tradeoff": lambda: fg.build_figure6(evaluations),
        "layouts": lambda: _episode_figure(data, fg.build_figure7, "layout"),
        "trajectories": lambda: _episode_figure(data, fg.build_figure8, "trajectory"),
        "ablation-curves": lambda: fg.build_figure9(
            curves, evaluations, training_scenario=scenario
        ),
        "ablation-tradeoff": lambda: fg.build_figure10(evaluations),
        "diagnostics": lambda: fg.build_diagnostics_figure(diagnostics, scenario),
    }
    return builders[request]()


def _diagnostic_curves(data: ReportData) -> pd.DataFrame:
    """The diagnostics curves (fg.DIAGNOSTIC_PANELS) of the validation-protocol runs."""
    curves = data.for_protocol(VALIDATION_PROTOCOL).curves
    return curves[curves["metric"].isin([metric for metric, _ in fg.DIAGNOSTIC_PANELS])]


def _episode_figure(
    data: ReportData, builder: Callable[[list], fg.ReportFigure], view: str
) -> fg.ReportFigure:
    """Figure 7 or 8 from one recorded clean episode per validation scenario (TASRP's
    where it has one), naming the runs drawn and the scenarios without an episode."""
    chosen = pick_trajectories(data.trajectories, TRAJECTORY_PREFERENCE)
    figure = builder([getattr(record, view) for record in chosen.values()])
    drawn = "; ".join(f"{s}: {r.describe()}" for s, r in chosen.items())
    absent = [s for s in pv.SCENARIO_ORDER if s not in chosen]
    caption = figure.caption + (f" Episodes recorded by {drawn}." if drawn else "")
    return dataclasses.replace(
        figure,
        caption=caption,
        missing=tuple(f"trajectory:{s}" for s in absent),
        run_ids=tuple(sorted({str(r.run_id) for r in chosen.values()})),
    )


# --------------------------------------------------------------------------- provenance


def _runs_for(data: ReportData, run_ids: Sequence[Any]) -> pd.DataFrame:
    wanted = {str(r) for r in run_ids}
    runs = data.done_runs
    return runs[runs["run_id"].astype(str).isin(wanted)]


def _provenance(runs: pd.DataFrame) -> dict[str, list[str]]:
    """Runs, and the commits (marked `(dirty)`) and devices of every one of their attempts."""
    return {
        "runs": [str(r) for r in sorted(runs["run_id"])],
        "commits": list(tt.listed_values(runs, "commits", "git_commit")),
        "devices": list(tt.listed_values(runs, "devices", "device_name")),
    }


def _base_item(
    kind: str, request: str, name: str, caption: str, paths: Sequence[Path], database: str,
    built: str, scenario: str,
) -> dict[str, Any]:
    return {
        "kind": kind,
        "request": request,
        "name": name,
        "caption": caption,
        "files": [path.name for path in paths],
        "database": database,
        "built": built,
        "training_scenario": scenario,
    }


def _table_item(
    request: str, table: tt.ReportTable, data: ReportData, paths: Sequence[Path],
    database: str, built: str, scenario: str,
) -> dict[str, Any]:
    item = _base_item("table", request, table.name, table.caption, paths, database, built,
                      scenario)
    item.update(_provenance(_runs_for(data, table.provenance.run_ids)))
    item["missing"] = [cell.describe() for cell in table.missing]
    return item


def describe_figure_gap(gap: str, figure: str = "") -> str:
    """A figure's `algorithm:metric` (or `trajectory:scenario`) gap as a sentence naming
    the grid that fills it (figures use clean runs; the diagnostics, calibration runs)."""
    subject, _, what = gap.partition(":")
    if figure == "diagnostics":
        return (
            f"{tt.MISSING}: {subject} recorded no {what} curve; the training loop records it "
            f"from issue 30 on (rerun {tt.GRID_FILES['calibration']})"
        )
    if subject == "trajectory":
        return (
            f"{tt.MISSING}: no trajectory artifact of a done clean run on the {what} scenario; "
            f"fill with {tt.GRID_FILES['main']}"
        )
    return (
        f"{tt.MISSING}: algorithm={subject} series={what} (no data from done clean runs); "
        f"fill with {tt.grid_for(subject, 'clean')}"
    )


def _figure_item(
    request: str, figure: fg.ReportFigure, data: ReportData, paths: Sequence[Path],
    database: str, built: str, scenario: str,
) -> dict[str, Any]:
    item = _base_item("figure", request, figure.name, figure.caption, paths, database, built,
                      scenario)
    item.update(_provenance(_runs_for(data, figure.run_ids)))
    item["missing"] = [describe_figure_gap(gap, figure.name) for gap in figure.missing]
    return item


def _unfinished_line(run: Any, database: str) -> str:
    where = f"experiment {run.experiments} ({run.spec_paths})" if run.experiments else "no grid"
    identity = f"run {run.run_id} ({run.algorithm}, {run.scenario}, {run.noise}, seed {run.seed})"
    grid = run.spec_paths.split(", ")[0] if run.spec_paths else "GRID"
    if run.status == "failed":
        error = (run.error or "no error text").strip().splitlines()
        reason = error[-1] if error else "no error text"
        action = f"requeue with `tasrp run {grid} --db {database} --retry-failed`"
        return f"{identity}: failed ({reason}); {where}; {action}"
    action = f"finish with `tasrp run {grid} --db {database}` or `tasrp worker --db {database}`"
    return f"{identity}: {run.status}; {where}; {action}"


def _last_build(
    data: ReportData, used: ReportData, built: str, scenario: str, experiments: Sequence[str]
) -> dict[str, Any]:
    done = data.done_runs
    elsewhere = done[done["scenario"] != scenario]
    return {
        "database": data.database,
        "built": built,
        "training_scenario": scenario,
        "experiments": list(experiments),
        "done_runs": len(used.done_runs),
        "budget": training_budget(used.done_runs),
        "budget_share": budget_share(used.done_runs),
        "unfinished": [
            _unfinished_line(run, data.database) for run in data.unfinished.itertuples()
        ],
        "other_training_scenarios": [
            f"run {r.run_id} ({r.algorithm}, trained on {r.scenario})"
            for r in elsewhere.itertuples()
        ],
        "trajectory_problems": list(data.trajectory_problems),
    }


# --------------------------------------------------------------------------- index and README


def _read_index(path: Path) -> dict[str, Any]:
    try:
        index = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {"items": {}}  # absent or unreadable: the index is rebuilt from this build
    return index if isinstance(index.get("items"), dict) else {"items": {}}


def _item_order(name: str) -> tuple[int, int]:
    # Tables in the paper's order, then the claims drawn from them and the calibration
    # table, then figures (the diagnostics, no number, first).
    kind = 0 if name.startswith("table") else 1 if name in ("claims", "calibration") else 2
    digits = "".join(ch for ch in name if ch.isdigit())
    return kind, int(digits or 0)


def write_index(
    out: Path, items: dict[str, dict[str, Any]], last_build: dict[str, Any], page: bool = False
) -> list[Path]:
    """Merge this build's items into `out/index.json` and regenerate `out/README.md`
    (naming `index.html` where `page`: this build writes it or an earlier `--all` did).

    Items whose files are all gone from `out` are dropped. Returns both paths.
    """
    index_path = out / INDEX_FILE
    index = _read_index(index_path)
    merged = {**index["items"], **items}
    merged = {
        name: item
        for name, item in merged.items()
        if any((out / f).exists() for f in item.get("files", []))
    }
    ordered = dict(sorted(merged.items(), key=lambda kv: _item_order(kv[0])))
    index = {"items": ordered, "last_build": last_build}
    index_path.write_text(json.dumps(index, indent=2) + "\n", encoding="utf-8")
    readme = out / README_FILE
    readme.write_text(render_readme(index, page), encoding="utf-8")
    return [index_path, readme]


def _listing(values: Sequence[str]) -> str:
    return ", ".join(values) if values else "none"


PAPER_RESULTS_COMMAND = "tasrp report --all --db registry/results.db"
# A run's budget is rounded down to whole iterations, so paper-budget runs stop just short.
NEAR_PAPER_BUDGET = 0.99


def budget_lines(last_build: dict[str, Any]) -> list[str]:
    """The header lines stating the training budget against the paper's and where the
    paper-budget comparison is (none for an index written before budgets were recorded)."""
    if "budget" not in last_build:
        return []
    line = f"Training budget: {last_build['budget']}."
    share = last_build.get("budget_share")
    if share is not None and share < NEAR_PAPER_BUDGET:
        line += (
            " Runs this far below the paper's budget do not test its results; for the "
            f"comparison at the paper's budget: `{PAPER_RESULTS_COMMAND}`."
        )
    return [line, ""]


def render_readme(index: dict[str, Any], page: bool = False) -> str:
    """The folder's README: every item with its files, database, provenance and gaps, and
    the one-page view `index.html` where `page`."""
    last = index["last_build"]
    lines = [
        "# Reports",
        "",
        "Generated by `tasrp report` from the results database alone; do not edit. "
        "Rebuild everything with `tasrp report --all --db URL`.",
        "",
        f"Last build: {last['built']} from `{last['database']}` (training layouts: "
        f"{last['training_scenario']}; experiments: "
        f"{', '.join(last.get('experiments') or ['all'])}; {last['done_runs']} done runs used).",
        "",
        *budget_lines(last),
        *(
            [f"Everything on one page: `{report_html.HTML_FILE}` (rewritten by each `--all` "
             "build).", ""]
            if page else []
        ),
        "| item | caption | files |",
        "|---|---|---|",
    ]
    for name, item in index["items"].items():
        caption = item["caption"].replace("|", "\\|")
        lines.append(f"| {name} (`{item['request']}`) | {caption} | {', '.join(item['files'])} |")
    lines.append("")
    for name, item in index["items"].items():
        lines += [
            f"## {name}",
            "",
            f"- Files: {', '.join(item['files'])}",
            f"- Database: `{item['database']}`, built {item['built']}, training layouts "
            f"{item['training_scenario']}",
            f"- Runs ({len(item['runs'])}): {_listing(item['runs'])}",
            f"- Commits: {_listing(item['commits'])}",
            f"- Devices: {_listing(item['devices'])}",
            f"- Missing ({len(item['missing'])}):" + ("" if item["missing"] else " nothing"),
        ]
        lines += [f"  - {gap}" for gap in item["missing"]]
        lines.append("")
    lines += ["## Runs that are not results", ""]
    lines.append(
        "Only runs with status `done` count. Runs of the database of the last build that "
        "are not done:"
    )
    lines.append("")
    lines += [f"- {line}" for line in last["unfinished"]] or ["- none"]
    if last["other_training_scenarios"]:
        lines += ["", "Done runs trained on other layout distributions (not used):", ""]
        lines += [f"- {line}" for line in last["other_training_scenarios"]]
    if last["trajectory_problems"]:
        lines += ["", "Trajectory artifacts that could not be drawn:", ""]
        lines += [f"- {line}" for line in last["trajectory_problems"]]
    return "\n".join(lines) + "\n"
