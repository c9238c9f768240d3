"""bench.record: a benchmark's JSON becomes its own section of docs/BENCHMARKS.md, a table
whose cells stay cells (nested rows flattened, `|` escaped), replaced in place when re-run."""

import json
import re

from bench.record import record

RESULT = {
    "device": "NVIDIA H200",
    "commit": "abc1234",
    "rows": [{
        "batch": 7,
        "wall_ms": 113.10849,
        "steps": 1520946.8,
        "stages": {"rollout": {"kernels": 1223.6, "busy_ms": 4.2510224}},
        "lines": ["/device:GPU:0|Stream #14", "/device:GPU:0|Stream #174"],
    }],
}


def cells(line: str) -> list[str]:
    """A markdown table line's cells, split on the pipes that are not escaped."""
    return re.split(r"(?<!\\)\|", line.strip())[1:-1]


def test_a_result_becomes_one_table_whose_cells_stay_cells(tmp_path):
    doc, path = tmp_path / "BENCHMARKS.md", tmp_path / "kernel_trace_gpu.json"
    path.write_text(json.dumps(RESULT))
    record(path, note="first", doc=doc)
    text = doc.read_text()
    header, _, row = [line for line in text.splitlines() if line.startswith("|")]
    assert len(cells(row)) == len(cells(header)) == 5
    assert [c.strip() for c in cells(row)] == [
        "7", "113", "1,520,947", "rollout: (kernels: 1,224; busy_ms: 4.25)",
        "/device:GPU:0\\|Stream #14; /device:GPU:0\\|Stream #174",
    ]
    path.write_text(json.dumps({**RESULT, "rows": [{**RESULT["rows"][0], "batch": 8}]}))
    record(path, note="second", doc=doc)
    text = doc.read_text()
    assert text.count("<!-- bench:kernel_trace_gpu -->") == 1
    assert "second" in text and "first" not in text and "| 8 |" in text
