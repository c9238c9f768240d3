"""A slice's log read back (scripts/slice_progress.py): rates once compiled, the compile's
seconds and the exact transitions at the stop, on a planted log of hand-chosen numbers."""

from __future__ import annotations

import json
import subprocess
import sys

from devicestate import slice_progress
from entrypoint import ROOT

W = "tasrp.platform.worker"


def _line(clock: str, run: int, phase: str, steps: str, rate: str | None = None) -> str:
    tail = f", {rate} steps/s, ETA 9m59s" if rate else ""
    return (f"2026-12-24 15:{clock},000 {W} run {run} macpo mixed clean s{run - 37}: "
            f"{phase} {steps}/410M env steps (40 %){tail}")


RUN_LIST = [{"id": 37, "algorithm": "macpo", "env_steps_done": 190_840_832, "status": "queued"},
            {"id": 38, "algorithm": "macpo", "env_steps_done": 190_840_832, "status": "queued"}]

LOG = "\n".join([
    '{\n  "runs": 2\n}',
    "tasrp run: exit 124 after 504 s",
    json.dumps(RUN_LIST, indent=2),
    f"2026-12-24 15:00:00,000 {W} batch of runs [37, 38]",
    _line("00:00", 37, "compiling", "175M", "238k"),  # the rate carried from the last slice
    _line("00:00", 38, "compiling", "175M", "238k"),
    # 60 s later, 4M further: 4M at the compiled 200k/s is 20 s, so the compile took 40 s
    _line("01:00", 37, "training", "179M", "66.7k"),
    _line("01:00", 38, "training", "179M", "66.7k"),
    _line("01:20", 37, "training", "183M", "200k"),
    _line("01:40", 37, "training", "187M", "190k"),
    _line("02:00", 37, "training", "191M", "210k"),
    _line("01:20", 38, "training", "183M", "100k"),
    _line("01:40", 38, "training", "187M", "100k"),
    "2026-12-24 15:02:05,000 tasrp.platform.worker signal 2: stopping after the current checkpoint",
])


def test_rates_once_compiled_leave_out_the_interval_that_holds_the_compile():
    runs, batches, exit_line = slice_progress.read_log(LOG)
    assert exit_line == "tasrp run: exit 124 after 504 s"
    assert batches == [[37, 38]]
    assert runs[37].compiled_rate() == 200e3  # median of 200k, 190k, 210k; not 66.7k
    assert runs[37].compile_s() == 40.0
    assert runs[37].final_steps == 190_840_832
    assert runs[38].compiled_rate() == 100e3
    assert runs[38].compile_s() == 20.0  # 4M at 100k/s is 40 s of the 60


def test_the_table_names_each_run_and_sums_the_batch():
    table = slice_progress.report(LOG)
    assert "| 37 | macpo mixed clean s0 | 175.0 M -> 190,840,832 | 200 k/s | 40 s |" in table
    assert "| batch [37, 38] | | | 0.30 M/s summed | |" in table


def test_a_cut_slice_says_so_and_a_missing_log_is_one_line():
    cut = "\n".join(line for line in LOG.splitlines() if "tasrp run: exit" not in line)
    assert slice_progress.report(cut).startswith("no `tasrp run: exit` line (the slice was cut)")
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "slice_progress.py"),
                           "/nonexistent/log.txt"], capture_output=True, text=True)
    assert done.returncode == 1
    assert done.stderr.strip() == "slice_progress: no log at /nonexistent/log.txt"
