"""scripts/precision_compare.py's verdicts on planted seed values, against Welch's t worked by
hand, and its figure opened from the file."""

from __future__ import annotations

import math

import pandas as pd
import pytest
from entrypoint import load_script
from PIL import Image

precision_compare = load_script("precision_compare")


def _values(successes: list[float]) -> pd.DataFrame:
    return pd.DataFrame({
        "algorithm": "tasrp",
        "seed": range(len(successes)),
        "eval_scenario": "gate",
        "success_rate": successes,
        "obstacle_crash_rate": 0.5,
        "boundary_crash_rate": [0.1, 0.2, 0.3][: len(successes)],
        "inter_uav_share": 0.01,
    })


def test_welch_t_against_the_hand_computed_value():
    # means 0.5 and 0.6; variances 0.01 and 0.0025 over 3 seeds: se = sqrt(0.0125 / 3)
    t = precision_compare.welch_t([0.4, 0.5, 0.6], [0.55, 0.6, 0.65])
    assert t == pytest.approx(0.1 / math.sqrt(0.0125 / 3))
    assert precision_compare.welch_t([0.5] * 3, [0.5] * 3) == 0.0


def test_a_shift_beyond_two_standard_errors_is_reported_and_a_small_one_is_not():
    rows = precision_compare.comparison_rows({
        "float32": _values([0.60, 0.61, 0.62]),
        "bfloat16": _values([0.50, 0.51, 0.52]),  # 0.1 lower, se 0.008: |t| = 12
    })
    by_metric = {row["metric"]: row for row in rows}
    assert by_metric["success"]["within"] is False
    assert by_metric["success"]["difference"] == pytest.approx(-0.1)
    assert by_metric["boundary"]["within"] is True  # the same values at both dtypes
    assert by_metric["obstacle"]["within"] is True  # no spread, no difference
    text = precision_compare.markdown(rows)
    assert "| tasrp | gate | success | 0.600 / 0.610 / 0.620 |" in text
    assert "3 of 4 comparisons within |t| <= 2." in text


def test_the_figure_holds_one_panel_per_algorithm_and_curve(tmp_path):
    curves = {
        dtype: pd.DataFrame({
            "algorithm": ["mappo", "mappo", "tasrp", "tasrp"],
            "seed": 0,
            "env_step": [1e6, 2e6, 1e6, 2e6],
            "metric": "success_rate",
            "value": [0.1, 0.2 + shift, 0.1, 0.3 + shift],
        })
        for dtype, shift in (("float32", 0.0), ("bfloat16", 0.05))
    }
    path = tmp_path / "curves.png"
    precision_compare.plot_curves(curves, path)
    with Image.open(path) as image:
        width, height = image.size
    columns = len(precision_compare.CURVES)
    assert width == pytest.approx(4 * columns * 110, rel=0.02)  # 4 inches a panel at 110 dpi
    assert height == pytest.approx(2 * 3.2 * 110, rel=0.02)  # two algorithms
