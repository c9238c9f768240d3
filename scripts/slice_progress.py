"""What one device slice did to each run, from the log scripts/device_run.sh returns: the
transitions it trained, the rate once compiled, how long compiling took, and each batch's
summed rate (the numbers docs/BENCHMARKS.md `paper_ablation_progress_gpu` records).

    python scripts/slice_progress.py <files_at>/log-paper-ablation.txt [more logs ...]

The workers' progress lines (`tasrp.platform.worker run 37 macpo mixed clean s0: training
184M/410M env steps (45 %), 233k steps/s, ...`) give the times and rates; the run lists the
command appends (`tasrp runs list --json`) give each run's exact transitions at the stop.
A run's rate once compiled is the median of its training lines but the first after each
`compiling` line (that one's interval holds the compile); the compile time is that first
interval less the time its transitions take at the compiled rate. Ids are the carried
state's, not registry/results.db's.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

PROGRESS = re.compile(
    r"^(?P<time>\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) tasrp\.platform\.worker run (?P<id>\d+) "
    r"(?P<label>[^:]+): (?P<phase>compiling|training)(?: [^ ]+)*? (?P<done>[\d.]+)(?P<unit>[kM])/"
    r"[\d.]+[kM] env steps \(\d+ %\)(?:, (?P<rate>[\d.]+)(?P<rate_unit>k|M)? steps/s)?"
)
BATCH = re.compile(r"tasrp\.platform\.worker batch of runs \[(?P<ids>[\d, ]+)\]")
EXIT = re.compile(r"^tasrp run: exit (?P<code>\d+) after (?P<seconds>\d+) s")
UNITS = {"k": 1e3, "M": 1e6, None: 1.0}


@dataclass
class RunSlice:
    """One run's progress lines in a slice: (seconds, transitions, phase, rate or None)."""

    label: str
    lines: list[tuple[float, float, str, float | None]] = field(default_factory=list)
    final_steps: int | None = None

    def compiled_rate(self) -> float | None:
        rates = [rate for i, (_, _, phase, rate) in enumerate(self.lines)
                 if phase == "training" and rate and not self._after_compile(i)]
        return statistics.median(rates) if rates else None

    def compile_s(self) -> float | None:
        """Seconds of the first compile in the slice (None without a compile or a rate)."""
        rate = self.compiled_rate()
        for i, (time, steps, phase, _) in enumerate(self.lines):
            if phase == "compiling" and i + 1 < len(self.lines) and rate:
                next_time, next_steps, _, _ = self.lines[i + 1]
                return max(0.0, next_time - time - (next_steps - steps) / rate)
        return None

    def _after_compile(self, index: int) -> bool:
        return index > 0 and self.lines[index - 1][2] == "compiling"


def _seconds(stamp: str) -> float:
    return datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()


def _run_lists(text: str) -> list[dict]:
    """Every JSON list of runs in the log (the lines that open with '[')."""
    decoder, runs = json.JSONDecoder(), []
    for match in re.finditer(r"^\[", text, flags=re.MULTILINE):
        try:
            value, _ = decoder.raw_decode(text, match.start())
        except json.JSONDecodeError:
            continue
        runs.extend(row for row in value if isinstance(row, dict) and "id" in row)
    return runs


def read_log(text: str) -> tuple[dict[int, RunSlice], list[list[int]], str | None]:
    """(runs by the state's id, the batches claimed, the `tasrp run: exit ...` line)."""
    runs: dict[int, RunSlice] = {}
    batches, exit_line = [], None
    for line in text.splitlines():
        if match := PROGRESS.match(line):
            run = runs.setdefault(int(match["id"]), RunSlice(match["label"]))
            rate = match["rate"] and float(match["rate"]) * UNITS[match["rate_unit"]]
            run.lines.append((_seconds(match["time"]),
                              float(match["done"]) * UNITS[match["unit"]], match["phase"], rate))
        elif match := BATCH.search(line):
            batches.append([int(i) for i in match["ids"].split(",")])
        elif EXIT.match(line):
            exit_line = line.strip()
    for row in _run_lists(text):
        if row["id"] in runs:
            runs[row["id"]].final_steps = int(row["env_steps_done"])
    return runs, batches, exit_line


def report(text: str) -> str:
    """The slice's table, one row a run and one a batch (markdown)."""
    runs, batches, exit_line = read_log(text)
    rows = [exit_line or "no `tasrp run: exit` line (the slice was cut)", "",
            "| run | label | transitions at the first line -> the stop | once compiled | "
            "compiling |", "|---|---|---|---|---|"]
    for run_id, run in sorted(runs.items()):
        rate, compile_s = run.compiled_rate(), run.compile_s()
        final = f"{run.final_steps:,}" if run.final_steps is not None else "?"
        rows.append(f"| {run_id} | {run.label} | {run.lines[0][1] / 1e6:.1f} M -> {final} | "
                    f"{f'{rate / 1e3:.0f} k/s' if rate else '-'} | "
                    f"{f'{compile_s:.0f} s' if compile_s is not None else '-'} |")
    for batch in batches:
        rates = [runs[i].compiled_rate() for i in batch if i in runs]
        if rates and all(rates):
            rows.append(f"| batch {batch} | | | {sum(rates) / 1e6:.2f} M/s summed | |")
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", type=Path, nargs="+")
    args = parser.parse_args()
    for log in args.logs:
        if not log.is_file():
            raise SystemExit(f"slice_progress: no log at {log}")
        print(f"## {log}\n\n{report(log.read_text(errors='replace'))}\n")


if __name__ == "__main__":
    main()
