"""`index.html`: the report as one self-contained page a person can browse.

No network: inline CSS, no scripts, figures linked relatively (they sit beside the page).
Every table with ours beside the paper's, every figure, the claims' verdicts coloured,
per-run provenance (card, commit, wall time), the training budget against the paper's,
and all MISSING cells in one collapsible list. Rendered from what `build_report` built
and the folder's index (tasrp.report.build.write_index), never from the database.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from tasrp.report.table_types import MISSING, ReportTable

HTML_FILE = "index.html"
VERDICT_CLASSES = {"holds": "holds", "does not hold": "fails", "not measured": "unmeasured"}
_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 80em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
td.ours { font-weight: bold; background: #eef5ff; }
td.paper { background: #f7f7f7; }
td.missing { color: #999; font-weight: normal; }
td.holds { background: #d4f4d4; color: #0a5a0a; font-weight: bold; }
td.fails { background: #f9d4d4; color: #8a0a0a; font-weight: bold; }
td.unmeasured { background: #f4f0d0; color: #6a5a00; }
nav { margin: 1em 0; }
caption { text-align: left; font-weight: bold; padding: 0.3em 0; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; border: 1px solid #ddd; }
.note { color: #555; font-size: 0.9em; }
.budget { background: #fff6d6; border: 1px solid #e0c860; padding: 0.5em 1em; }
"""


def _e(value: object) -> str:
    return html.escape(str(value), quote=True)


def _cell_class(column: str, value: object) -> str:
    text = str(value)
    if text.startswith(MISSING):
        return "missing"
    if column == "verdict":
        return VERDICT_CLASSES.get(text, "")
    if column.startswith("ours"):
        return "ours"
    if column.startswith("paper"):
        return "paper"
    return ""


def render_table(table: ReportTable) -> str:
    """One table as HTML: its display columns except the long `missing` text (listed once,
    in the page's MISSING section), ours and the paper's marked, verdicts coloured."""
    columns = [c for c in table.display_columns if c != "missing"]
    head = "".join(f"<th>{_e(c)}</th>" for c in columns)
    rows = []
    for record in table.display.to_dict(orient="records"):
        cells = "".join(
            f'<td class="{_cell_class(c, record[c])}">{_e(record[c])}</td>' for c in columns
        )
        rows.append(f"<tr>{cells}</tr>")
    return (
        f'<table id="{_e(table.name)}"><caption>{_e(table.caption)}</caption>'
        f"<thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"
    )


def _provenance_table(runs: pd.DataFrame) -> str:
    columns = ("run_id", "algorithm", "scenario", "noise", "seed", "devices", "commits",
               "wall_time_s")
    heads = ("run", "algorithm", "layouts", "noise", "seed", "card", "commit", "wall time")
    head = "".join(f"<th>{h}</th>" for h in heads)
    rows = []
    for run in runs.sort_values("run_id").to_dict(orient="records"):
        values = {**run}
        values["devices"] = run.get("devices") or run.get("device_name") or "unknown"
        values["commits"] = run.get("commits") or run.get("git_commit") or "unknown"
        wall = run.get("wall_time_s")
        values["wall_time_s"] = "n/a" if pd.isna(wall) else f"{wall / 3600:.2f} h"
        rows.append("<tr>" + "".join(f"<td>{_e(values[c])}</td>" for c in columns) + "</tr>")
    return (
        f'<table id="runs"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>'
    )


def render_page(
    index: dict[str, Any],
    tables: Sequence[ReportTable],
    figures: dict[str, str],
    runs: pd.DataFrame,
    budget_lines: Sequence[str],
) -> str:
    """The whole page. `index` is the folder's index.json content, `figures` maps each
    figure's name to its PNG file name (beside the page), `runs` are the done runs used."""
    last = index["last_build"]
    items = index["items"]
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        "<title>TASRP report</title>",
        f"<style>{_STYLE}</style></head><body>",
        "<h1>TASRP report</h1>",
        f'<p class="note">Built {_e(last["built"])} by <code>tasrp report</code> from '
        f"<code>{_e(last['database'])}</code> alone (training layouts "
        f"{_e(last['training_scenario'])}; experiments "
        f"{_e(', '.join(last.get('experiments') or ['all']))}; {last['done_runs']} done runs "
        "used).</p>",
    ]
    parts += [f'<p class="budget">{_e(line)}</p>' for line in budget_lines if line]
    # The claims (the paper's verdicts on our tables) come first, then the tables.
    ordered = sorted(tables, key=lambda table: table.name != "claims")
    links = [*(table.name for table in ordered), *figures, "runs", "missing"]
    parts.append(
        "<nav>" + " · ".join(f'<a href="#{_e(name)}">{_e(name)}</a>' for name in links)
        + "</nav>"
    )
    parts.append("<h2>Claims and tables</h2>")
    parts += [render_table(table) for table in ordered]
    parts.append("<h2>Figures</h2>")
    for name, png in figures.items():
        caption = items.get(name, {}).get("caption", name)
        parts.append(
            f'<figure id="{_e(name)}"><img src="{_e(png)}" alt="{_e(name)}">'
            f"<figcaption>{_e(name)}: {_e(caption)}</figcaption></figure>"
        )
    parts += ["<h2>Runs</h2>", _provenance_table(runs)]
    missing = [(name, gap) for name, item in items.items() for gap in item.get("missing", [])]
    parts.append(
        f'<details id="missing"><summary>{len(missing)} MISSING cells or series '
        "(each names the grid that fills it)</summary><ul>"
        + "".join(f"<li>{_e(name)}: {_e(gap)}</li>" for name, gap in missing)
        + "</ul></details>"
    )
    unfinished = last.get("unfinished") or []
    parts.append(f"<h2>Runs that are not results ({len(unfinished)})</h2><ul>")
    parts += [f"<li>{_e(line)}</li>" for line in unfinished] or ["<li>none</li>"]
    parts += ["</ul>", "</body></html>"]
    return "\n".join(parts) + "\n"


def write_page(
    out: Path,
    index: dict[str, Any],
    tables: Sequence[ReportTable],
    figures: dict[str, str],
    runs: pd.DataFrame,
    budget_lines: Sequence[str],
) -> Path:
    """Write `out/index.html` (render_page); returns its path."""
    path = out / HTML_FILE
    path.write_text(render_page(index, tables, figures, runs, budget_lines), encoding="utf-8")
    return path
