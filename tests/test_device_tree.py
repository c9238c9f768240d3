"""What of the checkout travels to the device (scripts/device_tree.py): the light view's
sparse-checkout patterns leave out exactly the files `travels` counts out."""

from __future__ import annotations

import importlib.util
import subprocess
from pathlib import Path

from entrypoint import ROOT

_spec = importlib.util.spec_from_file_location("device_tree", ROOT / "scripts" / "device_tree.py")
device_tree = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(device_tree)

FILES = [
    "tasrp/env/core.py",
    "scripts/device_run.sh",
    ".device_state/paper/state.tar.gz",
    "experiments/paper-ablation.yaml",
    "registry/results.db",
    "registry/calibration.db",
    "registry/baselines/paper.json",
    "registry/baselines/old.db",
    "registry/artifacts/" + "a" * 64 + "/policy.msgpack",
    "reports/table2.md",
    "reports/figures/figure3.png",
    "docs/reports/howto.md",
]


def git(repo: Path, *args: str) -> None:
    subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True)


def test_the_light_view_leaves_out_what_travels_counts_out(tmp_path):
    repo = tmp_path / "repo"
    for name in FILES:
        (repo / name).parent.mkdir(parents=True, exist_ok=True)
        (repo / name).write_text(name)
    git(repo, "init", "-q")
    git(repo, "add", ".")
    git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "files")

    git(repo, "sparse-checkout", "set", "--no-cone", *device_tree.LIGHT_VIEW)
    present = {name for name in FILES if (repo / name).is_file()}
    assert present == {name for name in FILES if device_tree.travels(name)}
    assert present == set(FILES) - {
        "registry/results.db", "registry/calibration.db",
        "registry/artifacts/" + "a" * 64 + "/policy.msgpack",
        "reports/table2.md", "reports/figures/figure3.png",
    }
    status = subprocess.run(["git", "status", "--porcelain"], cwd=repo, capture_output=True,
                            text=True, check=True)
    assert status.stdout == ""  # hidden files stay tracked and unchanged

    git(repo, "sparse-checkout", "disable")
    assert all((repo / name).is_file() for name in FILES)
