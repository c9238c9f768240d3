"""scripts/trim_wheels.py: a GPU wheel rewritten without the folders nothing imports stays a
consistent wheel (its RECORD names exactly what it holds) and installs with pip."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

from entrypoint import load_script

trim_wheels = load_script("trim_wheels")

DIST = "mujoco_mjx-3.17.0.dist-info"


def _wheel(folder: Path) -> Path:
    """A minimal pure-Python wheel of `mujoco_mjx` with a test_data folder."""
    files = {
        "mujoco/mjx/__init__.py": b"VALUE = 7\n",
        "mujoco/mjx/test_data/model.xml": b"<mujoco/>" * 500,
        "mujoco/mjx/test_data/sub/data.bin": bytes(range(256)) * 40,
        f"{DIST}/METADATA": b"Metadata-Version: 2.1\nName: mujoco-mjx\nVersion: 3.17.0\n",
        f"{DIST}/WHEEL": b"Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\n"
        b"Tag: py3-none-any\n",
    }
    record = "".join(f"{name},,\n" for name in files) + f"{DIST}/RECORD,,\n"
    path = folder / "mujoco_mjx-3.17.0-py3-none-any.whl"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as wheel:
        for name, data in files.items():
            wheel.writestr(name, data)
        wheel.writestr(f"{DIST}/RECORD", record)
    return path


def test_the_test_data_leaves_the_wheel_and_its_record(tmp_path):
    wheel = _wheel(tmp_path)
    other = tmp_path / "brax-0.14.2-py3-none-any.whl"
    other.write_bytes(b"not touched")
    before = wheel.stat().st_size
    [(name, count, size_before, size_after)] = trim_wheels.trim_folder(tmp_path)
    assert (name, count, size_before) == (wheel.name, 2, before)
    assert size_after == wheel.stat().st_size < before
    assert other.read_bytes() == b"not touched"
    with zipfile.ZipFile(wheel) as trimmed:
        names = trimmed.namelist()
        record = trimmed.read(f"{DIST}/RECORD").decode()
    assert not [n for n in names if "test_data" in n] and "mujoco/mjx/__init__.py" in names
    assert sorted(line.split(",")[0] for line in record.splitlines()) == sorted(names)
    assert trim_wheels.trim_folder(tmp_path) == []  # nothing left to drop: untouched


def test_the_trimmed_wheel_installs_and_imports(tmp_path):
    wheel = _wheel(tmp_path)
    trim_wheels.trim_folder(tmp_path)
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index",
         "--target", str(target), str(wheel)],
        check=True, capture_output=True,
    )
    assert (target / "mujoco" / "mjx" / "__init__.py").read_text() == "VALUE = 7\n"
    assert not (target / "mujoco" / "mjx" / "test_data").exists()
