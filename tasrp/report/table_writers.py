"""A report table written out: Markdown, LaTeX, CSV and its JSON metadata."""

from __future__ import annotations

import json
from pathlib import Path

from tasrp.report.table_types import Provenance, ReportTable

# --------------------------------------------------------------------------- writers


def _markdown_cell(value: object) -> str:
    return str(value).replace("|", "\\|").replace("\n", " ")


def to_markdown(table: ReportTable) -> str:
    """The table as GitHub Markdown: caption, pipe table, missing cells, provenance."""
    display = table.display
    lines = [f"**{table.caption}**", ""]
    lines.append("| " + " | ".join(_markdown_cell(c) for c in display.columns) + " |")
    lines.append("|" + "|".join("---" for _ in display.columns) + "|")
    for row in display.itertuples(index=False):
        lines.append("| " + " | ".join(_markdown_cell(v) for v in row) + " |")
    lines.append("")
    if table.missing:
        lines.append(f"Missing cells ({len(table.missing)}):")
        lines.append("")
        lines.extend(f"- {cell.describe()}" for cell in table.missing)
        lines.append("")
    lines += ["Provenance:", ""]
    lines.extend(f"- {line}" for line in _provenance_lines(table.provenance))
    return "\n".join(lines) + "\n"


def _provenance_lines(provenance: Provenance) -> list[str]:
    def listing(values: tuple[str, ...]) -> str:
        return ", ".join(values) if values else "none"

    return [
        f"Runs ({len(provenance.run_ids)}): {listing(provenance.run_ids)}",
        f"Commits: {listing(provenance.commits)}",
        f"Devices: {listing(provenance.devices)}",
    ]


_LATEX_SPECIALS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "±": r"$\pm$",
    "–": "--",
}


def latex_escape(text: object) -> str:
    """Escape LaTeX's special characters (and map ± and the en dash) in one cell."""
    return "".join(_LATEX_SPECIALS.get(ch, ch) for ch in str(text))


def to_latex(table: ReportTable) -> str:
    """The table as a booktabs `table` environment; provenance and gaps as comments."""
    display = table.display
    lines = [f"% {latex_escape(line)}" for line in _provenance_lines(table.provenance)]
    lines.extend(f"% {latex_escape(cell.describe())}" for cell in table.missing)
    lines += [
        r"\begin{table}[ht]",
        r"\centering",
        r"\caption{" + latex_escape(table.caption) + "}",
        r"\label{tab:" + table.name + "}",
        r"\begin{tabular}{" + "l" * len(display.columns) + "}",
        r"\toprule",
        " & ".join(latex_escape(c) for c in display.columns) + r" \\",
        r"\midrule",
    ]
    for row in display.itertuples(index=False):
        lines.append(" & ".join(latex_escape(v) for v in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def write_table(
    table: ReportTable, out_dir: str | Path, name: str | None = None
) -> dict[str, Path]:
    """Write `<name>.md`, `<name>.tex`, `<name>.csv` (the full frame) and `<name>.json`
    (caption, provenance, missing cells) into `out_dir`; returns the paths by suffix."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = name or table.name
    paths = {suffix: out / f"{stem}.{suffix}" for suffix in ("md", "tex", "csv", "json")}
    paths["md"].write_text(to_markdown(table), encoding="utf-8")
    paths["tex"].write_text(to_latex(table), encoding="utf-8")
    table.frame.to_csv(paths["csv"], index=False)
    meta = {
        "name": table.name,
        "caption": table.caption,
        "provenance": table.provenance.to_dict(),
        "missing": [cell.describe() for cell in table.missing],
    }
    paths["json"].write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return paths
