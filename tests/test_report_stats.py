"""Statistics of tasrp.report.stats against the paper's own tables and hand-computed values.

Table 7 from Table 6: every one of the 30 printed intervals (5 methods x 3 scenarios x
{success, obstacle crash}) is reproduced to 3 decimals by mean ± t(0.975, 9) s / sqrt(10),
MACPO's wide ones included, so all of them are asserted; no cell is left out.
"""

import math

import numpy as np
import pandas as pd
import pytest

from tasrp.report import paper_values, stats, table_types, tables


def test_t_critical_is_the_papers_2_262_for_ten_rounds():
    assert round(stats.t_critical(10), 3) == 2.262
    assert stats.t_critical(10, 0.99) > stats.t_critical(10, 0.95)
    with pytest.raises(ValueError):
        stats.t_critical(1)


@pytest.mark.parametrize("algorithm", paper_values.MAIN_ALGORITHMS)
def test_t_interval_reproduces_table7_from_table6(algorithm):
    table6 = paper_values.table6()
    table7 = paper_values.table7()
    cells = table7[table7["algorithm"] == algorithm].merge(
        table6, on=["algorithm", "scenario", "metric"]
    )
    assert len(cells) == 6  # 3 scenarios x 2 metrics
    for cell in cells.itertuples():
        low, high = stats.t_interval(cell.mean, cell.std, n=10)
        assert (round(low, 3), round(high, 3)) == (cell.low, cell.high), cell


def test_t_interval_example_from_the_brief():
    low, high = stats.t_interval(0.79, 0.02, 10)
    assert (round(low, 3), round(high, 3)) == (0.776, 0.804)


def test_sample_mean_std_uses_ddof_one():
    mean, std = stats.sample_mean_std([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5
    assert std == pytest.approx(math.sqrt(5.0 / 3.0))
    assert math.isnan(stats.sample_mean_std([0.3])[1])
    with pytest.raises(ValueError):
        stats.sample_mean_std([])


def test_summarize_rounds_per_group_and_metric():
    frame = pd.DataFrame(
        {
            "algorithm": ["a", "a", "a", "b"],
            "scenario": ["gate"] * 4,
            "success_rate": [0.5, 0.7, 0.9, 0.4],
            "inter_uav_collisions": [1, 0, 2, 3],
        }
    )
    out = stats.summarize_rounds(
        frame, ["algorithm", "scenario"], ["success_rate", "inter_uav_collisions"]
    )
    assert list(out.columns) == [
        "algorithm", "scenario", "metric", "n", "mean", "std", "ci_low", "ci_high", "total",
    ]
    a = out[(out.algorithm == "a") & (out.metric == "success_rate")].iloc[0]
    assert a["n"] == 3 and a["mean"] == pytest.approx(0.7) and a["std"] == pytest.approx(0.2)
    half = 4.302652729911275 * 0.2 / math.sqrt(3)  # t(0.975, 2)
    assert (a["ci_low"], a["ci_high"]) == pytest.approx((0.7 - half, 0.7 + half))
    collisions = out[(out.algorithm == "a") & (out.metric == "inter_uav_collisions")].iloc[0]
    assert collisions["total"] == 3.0
    b = out[(out.algorithm == "b") & (out.metric == "success_rate")].iloc[0]
    assert b["n"] == 1 and math.isnan(b["std"]) and math.isnan(b["ci_low"])
    with pytest.raises(ValueError, match="lacks columns"):
        stats.summarize_rounds(frame, ["noise"], ["success_rate"])


def test_scenario_average_reproduces_table9_clean_rows_from_table6():
    table6 = paper_values.table6().rename(columns={"mean": "value"})
    clean = stats.scenario_average(
        table6[table6.algorithm.isin(paper_values.NOISE_ALGORITHMS)],
        by=["algorithm"],
        count_metrics=paper_values.COUNT_METRICS,
    )
    table9 = paper_values.table9()
    expected = table9[table9.noise == "clean"].merge(clean, on=["algorithm", "metric"])
    assert len(expected) == 12
    assert (expected["n_scenarios"] == 3).all()
    for row in expected.itertuples():
        assert round(row.value_y, 3) == pytest.approx(row.value_x), row


def test_scenario_range_reproduces_table2_from_table6():
    ranges = stats.scenario_range(
        paper_values.table6().rename(columns={"mean": "value"}), by=["algorithm"]
    )
    merged = paper_values.table2().merge(ranges, on=["algorithm", "metric"])
    assert len(merged) == 20
    assert np.allclose(merged["low_x"], merged["low_y"])
    assert np.allclose(merged["high_x"], merged["high_y"])


def test_iqm_hand_computed_n_multiple_of_four():
    # sorted: 0 1 | 2 3 5 8 | 13 40: drop 2 each side -> (2 + 3 + 5 + 8) / 4
    assert stats.iqm([13, 0, 8, 2, 40, 1, 5, 3]) == pytest.approx(4.5)


def test_iqm_hand_computed_n_not_multiple_of_four():
    # n = 10: rliable's trim_mean drops floor(2.5) = 2 per side and averages the middle 6:
    # (2 + 4 + 8 + 16 + 32 + 64) / 6 = 21. A fractionally weighted IQM (half weight on the
    # 3rd and 8th values) would give (1 + 4 + 8 + 16 + 32 + 32) / 5 = 18.6 instead.
    scores = [256, 0, 64, 1, 32, 2, 128, 4, 16, 8]
    assert stats.iqm(scores) == pytest.approx(21.0)
    # n = 5: drop floor(1.25) = 1 per side.
    assert stats.iqm([10.0, 0.0, 3.0, 1.0, 2.0]) == pytest.approx(2.0)
    # A [runs, tasks] matrix is flattened first (IQM across runs and tasks).
    assert stats.iqm(np.array(scores, dtype=float).reshape(5, 2)) == pytest.approx(21.0)


def _batched_mean(replicates):
    return replicates.mean(axis=(1, 2))


def test_batched_iqm_matches_iqm_per_replicate():
    stack = np.random.default_rng(5).normal(size=(4, 5, 3))
    assert np.allclose(stats.batched_iqm(stack), [stats.iqm(r) for r in stack])


def test_stratified_bootstrap_is_deterministic_and_contains_the_estimate():
    rng = np.random.default_rng(7)
    scores = rng.normal(0.7, 0.05, size=(10, 3))
    first = stats.stratified_bootstrap_ci(scores, reps=500, seed=3)
    again = stats.stratified_bootstrap_ci(scores, reps=500, seed=3)
    other = stats.stratified_bootstrap_ci(scores, reps=500, seed=4)
    assert first == again
    assert first != other
    assert first[0] < stats.iqm(scores) < first[1]


def test_stratified_bootstrap_resamples_within_each_task():
    # Task 0 scores are all 0, task 1 all 1: resampling within tasks keeps three of each in
    # every replicate, so the replicate mean is exactly 0.5; pooled resampling would not.
    scores = np.array([[0.0, 1.0]] * 3)
    low, high = stats.stratified_bootstrap_ci(scores, statistic=_batched_mean, reps=200, seed=0)
    assert low == pytest.approx(0.5) and high == pytest.approx(0.5)


def test_bootstrap_of_the_mean_matches_the_normal_interval_for_a_large_sample():
    x = np.random.default_rng(11).normal(0.0, 1.0, size=400)
    low, high = stats.stratified_bootstrap_ci(x, statistic=_batched_mean, reps=2000, seed=1)
    half = 1.959964 * np.std(x, ddof=1) / math.sqrt(x.size)
    assert (high - low) / 2 == pytest.approx(half, rel=0.1)
    assert (low + high) / 2 == pytest.approx(np.mean(x), abs=0.2 * half)


def test_bootstrap_rejects_incomplete_scores():
    with pytest.raises(ValueError, match="NaN"):
        stats.stratified_bootstrap_ci([[0.1, np.nan], [0.2, 0.3]])
    with pytest.raises(ValueError, match="one value per replicate"):
        stats.stratified_bootstrap_ci([0.1, 0.2], statistic=np.mean, reps=10)


def test_seed_score_matrix_means_rounds_and_keeps_complete_runs():
    frame = pd.DataFrame(
        {
            "run_id": [1, 1, 1, 2, 2, 3],
            "scenario": ["random", "random", "gate", "random", "gate", "random"],
            "success_rate": [0.2, 0.4, 0.6, 0.5, 0.7, 0.9],
        }
    )
    matrix, run_ids = stats.seed_score_matrix(frame, "success_rate", ["random", "gate"])
    assert run_ids == [1, 2]  # run 3 has no gate evaluation
    assert np.allclose(matrix, [[0.3, 0.6], [0.5, 0.7]])


# --------------------------------------------------------------------------- Table 7 per policy

T_0975_9 = 2.2621571627409915  # t(0.975, 9): the paper's 2.262 (Table 7 footnote)


def _planted_table7_frames() -> tuple[pd.DataFrame, pd.DataFrame]:
    """tasrp, 3 seeds x 10 rounds per scenario, rates k / 512 from a fixed generator."""
    rng = np.random.default_rng(30)
    runs = pd.DataFrame(
        [{"run_id": 10 + seed, "algorithm": "tasrp", "scenario": "mixed", "noise": "clean",
          "seed": seed, "git_commit": "c", "device_name": "d", "wall_time_s": 1.0,
          "throughput": 1.0} for seed in range(3)]
    )
    rows = [
        {"run_id": 10 + seed, "algorithm": "tasrp", "noise": "clean", "scenario": scenario,
         "round": r, "success_rate": int(rng.integers(200 + 80 * seed, 400 + 80 * seed)) / 512,
         "obstacle_crash_rate": int(rng.integers(0, 200)) / 512,
         "boundary_crash_rate": 0.0, "inter_uav_collisions": 0}
        for seed in range(3) for scenario in paper_values.SCENARIO_ORDER for r in range(10)
    ]
    return pd.DataFrame(rows), runs


def _reference_interval(values: list[float]) -> tuple[float, float]:
    """mean ± 2.262 s / sqrt(10), summed by hand."""
    n = len(values)
    mean = sum(values) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean - T_0975_9 * std / math.sqrt(n), mean + T_0975_9 * std / math.sqrt(n)


def test_table7_gives_each_policy_its_own_ten_round_interval_beside_the_seed_iqm():
    evaluations, runs = _planted_table7_frames()
    table = tables.build_table7(evaluations, runs, bootstrap_reps=200)
    frame = table.frame
    for scenario in paper_values.SCENARIO_ORDER:
        for metric in ("success_rate", "obstacle_crash_rate"):
            mine = frame[(frame["algorithm"] == "tasrp") & (frame["scenario"] == scenario)
                         & (frame["metric"] == metric)]
            assert list(mine["seed"]) == [0, 1, 2]
            seed_means = []
            for row in mine.itertuples():
                values = list(evaluations[(evaluations["run_id"] == row.run_id)
                                          & (evaluations["scenario"] == scenario)][metric])
                low, high = _reference_interval(values)
                assert (row.ours_low, row.ours_high) == pytest.approx((low, high), abs=1e-9)
                assert row.ours == f"[{low:.3f}, {high:.3f}]" and row.n_rounds == 10
                seed_means.append(sum(values) / len(values))
            # IQM of 3 seeds trims nothing (floor(3 / 4) = 0): their mean, on every row.
            assert mine["ours_iqm"].tolist() == pytest.approx([sum(seed_means) / 3] * 3)
            assert (mine["ours_iqm_low"] <= mine["ours_iqm"]).all()
            assert (mine["ours_iqm"] <= mine["ours_iqm_high"]).all()
    happo = frame[frame["algorithm"] == "happo"]
    assert len(happo) == 3 * 2 and (happo["ours"] == table_types.MISSING).all()
