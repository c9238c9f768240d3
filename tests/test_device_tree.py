"""What of the checkout travels to the device (scripts/device_tree.py): the light view's
sparse-checkout patterns leave out exactly the files `travels` counts out."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

from devicestate import device_tree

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


def test_fit_drops_the_compile_cache_kept_longest_ago_until_the_call_fits(tmp_path, monkeypatch):
    """A state that grew takes the room back from the carried compile caches, oldest first;
    the tree and the wheels are never touched."""
    repo = tmp_path / "repo"
    (repo / ".device_state" / "paper").mkdir(parents=True)
    (repo / ".device_state" / "paper" / "state.tar.gz").write_bytes(b"s" * 5_000)
    (repo / ".gitignore").write_text("/.whl/\n/.device_cache/\n")
    git(repo, "init", "-q")
    (repo / ".whl").mkdir()
    (repo / ".whl" / "jax.whl").write_bytes(b"w" * 3_000)
    caches = repo / ".device_cache"
    caches.mkdir()
    for age, card in enumerate(["nvidia-h200", "nvidia-h100-80gb-hbm3", "nvidia-a100"]):
        archive = caches / f"jax-cache-{card}.tar"
        archive.write_bytes(b"c" * 2_000)
        os.utime(archive, (1.0e9 - age, 1.0e9 - age))  # the a100's kept longest ago
    monkeypatch.setattr(device_tree, "ROOT", repo)
    tree_and_wheels = 5_000 + len("/.whl/\n/.device_cache/\n") + 3_000
    assert device_tree.travelling_bytes() == tree_and_wheels + 3 * 2_000

    monkeypatch.setattr(device_tree, "CARRY_LIMIT", tree_and_wheels + 2 * 2_000)
    assert device_tree.fit() == ["jax-cache-nvidia-a100.tar"]
    assert device_tree.fit() == []  # it fits now
    monkeypatch.setattr(device_tree, "CARRY_LIMIT", tree_and_wheels + 1_000)
    assert device_tree.fit() == ["jax-cache-nvidia-h100-80gb-hbm3.tar", "jax-cache-nvidia-h200.tar"]
    assert device_tree.travelling_bytes() == tree_and_wheels
    assert (repo / ".whl" / "jax.whl").is_file()
