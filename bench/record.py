"""Write a benchmark's JSON result into docs/BENCHMARKS.md.

Each result becomes (or replaces) the section between `<!-- bench:NAME -->` markers, where
NAME is the JSON file's stem, so re-running a benchmark updates its own table only.

    python -m bench.record bench/results/env_throughput.json [--note "text"]
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

DOC = Path("docs/BENCHMARKS.md")
HEADER = "# Benchmarks\n\nMeasured numbers only; each section names its card, commit and date.\n"


def _format(value: Any) -> str:
    """A table cell: floats to 3 significant digits (from 1,000 on, whole), nested rows as
    `key: value` lists, a `|` escaped so that it cannot end the cell."""
    if isinstance(value, float):
        if abs(value) >= 1000:
            return f"{value:,.0f}"
        return f"{value:.3g}"
    if isinstance(value, dict):
        return "; ".join(f"{key}: {_nested(item)}" for key, item in value.items())
    if isinstance(value, list):
        return "; ".join(_nested(item) for item in value)
    return str(value).replace("|", "\\|")


def _nested(value: Any) -> str:
    text = _format(value)
    return f"({text})" if isinstance(value, dict | list) else text


def render(name: str, result: dict[str, Any], note: str | None) -> str:
    rows = result.get("rows", [])
    prov = ", ".join(
        f"{k}: {result[k]}"
        for k in ("device", "device_kind", "date", "commit", "jax", "python", "cpu_count")
        if k in result
    )
    extra = {
        k: v for k, v in result.items() if k not in {"rows"} and not isinstance(v, list | dict)
    }
    settings = ", ".join(f"{k}={v}" for k, v in extra.items() if k not in prov)
    lines = [f"<!-- bench:{name} -->", f"## {name}", "", f"*{prov}*", ""]
    if settings:
        lines += [f"Settings: {settings}", ""]
    if note:
        lines += [note, ""]
    if rows:
        columns = list(rows[0])
        lines.append("| " + " | ".join(columns) + " |")
        lines.append("|" + "---|" * len(columns))
        for row in rows:
            lines.append("| " + " | ".join(_format(row.get(c, "")) for c in columns) + " |")
    lines += ["", f"<!-- /bench:{name} -->"]
    return "\n".join(lines)


def record(path: Path, note: str | None = None, doc: Path = DOC) -> None:
    result = json.loads(path.read_text())
    name = path.stem
    section = render(name, result, note)
    text = doc.read_text() if doc.exists() else HEADER
    pattern = re.compile(
        rf"<!-- bench:{re.escape(name)} -->.*?<!-- /bench:{re.escape(name)} -->", re.S
    )
    text = (
        pattern.sub(lambda _: section, text)
        if pattern.search(text)
        else (text.rstrip("\n") + "\n\n" + section + "\n")
    )
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, nargs="+")
    parser.add_argument("--note", default=None)
    args = parser.parse_args()
    for path in args.results:
        record(path, args.note)


if __name__ == "__main__":
    main()
