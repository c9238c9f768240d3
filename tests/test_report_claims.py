"""The claims table: the paper's own numbers, planted as our results, make every claim
hold; each perturbation below breaks exactly the claim it targets.

PLANTED FIXTURE: the evaluation rounds are built so that each cell's mean is a value of
the paper's Tables 6, 8, 9 and 10 (or a perturbation of it). None of it is a result.
"""

import pandas as pd
import pytest

from tasrp.report import claims, tables
from tasrp.report import paper_values as pv

SEED_OFFSETS = (-0.01, 0.0, 0.01)  # three training seeds around each planted value
ROUNDS = 4


def _paper_cells() -> dict[tuple[str, str, str], dict[str, float]]:
    """`{(algorithm, noise, scenario): {metric: value}}` from the paper's tables."""
    cells: dict[tuple[str, str, str], dict[str, float]] = {}
    for frame, value in ((pv.table6(), "mean"), (pv.table10(), "value")):
        for row in frame.itertuples(index=False):
            cells.setdefault((row.algorithm, "clean", row.scenario), {})[row.metric] = getattr(
                row, value
            )
    # Table 9 prints scenario averages only: plant the average in every scenario.
    noisy = pv.table9()
    for row in noisy[noisy["noise"] == "noisy"].itertuples(index=False):
        for scenario in pv.SCENARIO_ORDER:
            cells.setdefault((row.algorithm, "noisy", scenario), {})[row.metric] = row.value
    return cells


def _frames(cells, seed_offsets=SEED_OFFSETS) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Evaluation and run frames whose cell means are `cells` exactly: three seeds offset
    by `seed_offsets`, each with rounds alternating +-0.002 around its value."""
    hours = pv.table8().set_index("algorithm")["hours"]
    evaluations, runs = [], []
    combos = sorted({(a, n) for a, n, _ in cells})
    for algorithm, noise in combos:
        for seed, offset in enumerate(seed_offsets):
            run_id = f"{algorithm}-{noise}-{seed}"
            runs.append(
                {
                    "run_id": run_id, "algorithm": algorithm, "scenario": "mixed",
                    "noise": noise, "seed": seed, "git_commit": "planted",
                    "device_name": "planted", "throughput": 1.0,
                    "wall_time_s": 3600.0 * hours.get(algorithm, 1.0),
                    # whole iterations of 1,024 x 24 transitions, as a real run trains
                    "env_steps_done": 409_583_616,
                }
            )
            for scenario in pv.SCENARIO_ORDER:
                values = cells.get((algorithm, noise, scenario))
                if values is None:
                    continue
                for round_index in range(ROUNDS):
                    jitter = 0.002 if round_index % 2 else -0.002
                    evaluations.append(
                        {
                            "run_id": run_id, "algorithm": algorithm, "noise": noise,
                            "seed": seed, "scenario": scenario, "round": round_index,
                            **{
                                m: values[m] + offset + jitter
                                for m in pv.RATE_METRICS
                            },
                            "inter_uav_collisions": 0,
                        }
                    )
    return pd.DataFrame(evaluations), pd.DataFrame(runs)


def _claims(evaluations, runs):
    built = tables.build_all_tables(evaluations, runs, bootstrap_reps=200)
    table = claims.build_claims(built)
    return table, table.frame.set_index("claim")


@pytest.fixture(scope="module")
def paper_frames():
    return _frames(_paper_cells())


def test_the_papers_own_numbers_make_every_claim_hold(paper_frames):
    table, frame = _claims(*paper_frames)
    assert list(frame.index) == [c.key for c in claims.CLAIMS]
    assert set(frame["verdict"]) == {claims.HOLDS}, frame["verdict"].to_dict()
    assert not table.missing
    # planted means are the paper's: our text and the paper's agree to the printed digits
    main = frame.loc["main-success"]
    assert "random: TASRP (Ours) 0.790 vs best other HATRPO 0.740" in main["ours"]
    assert main["ours"] == main["paper"]
    # seeds 0.01 apart, every compared cell of the paper's at least 0.03 away
    compared = frame.drop(["noise-degradation", "time-order"])
    assert set(compared["seeds"]) == {"separated"}, compared["seeds"].to_dict()
    assert frame.loc["noise-degradation", "seeds"].startswith("n/a (a ratio")
    assert frame.loc["time-order", "seeds"].startswith("n/a (training hours")
    noise = frame.loc["noise-degradation"]
    # 0.7733 (the mean of Table 6's three cells) rather than the paper's rounded 0.773
    assert "TASRP (Ours) 0.773 -> 0.721 (6.8 %)" in noise["ours"]
    assert "MAPPO 0.700 -> 0.612 (12.6 %)" in noise["ours"]
    assert "TASRP (Ours) 32.760 h (1.072 x MAPPO)" in frame.loc["time-order"]["ours"]


def test_a_rival_ahead_in_one_scenario_breaks_only_the_success_claim():
    cells = _paper_cells()
    cells[("mappo", "clean", "gate")]["success_rate"] = 0.80  # TASRP: 0.75
    _, frame = _claims(*_frames(cells))
    broken = frame.index[frame["verdict"] != claims.HOLDS]
    assert list(broken) == ["main-success"]
    assert frame.loc["main-success", "verdict"] == claims.FAILS
    assert "gate: TASRP (Ours) 0.750 vs best other MAPPO 0.800" in frame.loc[
        "main-success", "ours"
    ]


def test_spread_seeds_hold_on_means_but_overlap_across_seeds():
    _, frame = _claims(*_frames(_paper_cells(), seed_offsets=(-0.3, 0.0, 0.3)))
    success = frame.loc["main-success"]
    assert success["verdict"] == claims.HOLDS
    assert success["seeds"].startswith("not separated (random: TASRP (Ours) [")
    # an ablation claim names the scenario and only the two cells it compares
    cost = frame.loc["ablation-cost"]
    assert cost["verdict"] == claims.HOLDS
    assert cost["seeds"].startswith("not separated (random: TASRP (Ours) [")
    assert cost["seeds"].count("[") == 2 and "w/o Safety-Cost Critic [" in cost["seeds"]
    assert frame.loc["noise-best", "seeds"].startswith("not separated (noisy, ")
    assert frame.loc["ablation-joint-safety", "seeds"].startswith("obstacle: not separated (")
    one_seed = _claims(*_frames(_paper_cells(), seed_offsets=(0.0,)))[1]
    for key in ("main-success", "noise-best", "ablation-gate", "ablation-joint-safety"):
        assert one_seed.loc[key, "seeds"].startswith("n/a (fewer than 2 seeds"), key


def test_seeds_use_each_claims_own_direction():
    """The interval check reads the same condition as the verdict: a collapse needs the
    variant's upper end below half of TASRP's lower end, a raise the variant's lower end
    above TASRP's upper end; a reversed order is not separated even with disjoint intervals."""
    cells = _paper_cells()
    for scenario in pv.SCENARIO_ORDER:
        # TASRP's gate success 0.75 (seeds 0.74-0.76): half of it 0.375, of its lower end 0.37
        cells[("tasrp-no-teacher", "clean", scenario)]["success_rate"] = 0.37
        cells[("tasrp-no-gate", "clean", scenario)]["obstacle_crash_rate"] = 0.05  # below 0.13
    _, frame = _claims(*_frames(cells))
    teacher = frame.loc["ablation-teacher"]
    assert teacher["verdict"] == claims.HOLDS  # 0.37 < 0.5 x 0.75 on the means
    assert teacher["seeds"].startswith("not separated (gate: ")  # upper end 0.38 > 0.37
    gate = frame.loc["ablation-gate"]
    assert gate["verdict"] == claims.FAILS
    assert gate["seeds"].startswith("not separated (random: TASRP (Ours) [")


@pytest.mark.parametrize(
    ("cell", "metric", "value", "claim"),
    [
        (("tasrp", "noisy"), "success_rate", 0.60, "noise-degradation"),  # -22 %, > MAPPO's
        (("tasrp-no-teacher", "clean"), "success_rate", 0.50, "ablation-teacher"),
        (("tasrp-no-residual", "clean"), "success_rate", 0.60, "ablation-residual"),
        (("tasrp-no-gate", "clean"), "obstacle_crash_rate", 0.10, "ablation-gate"),
        (("tasrp-no-cost", "clean"), "obstacle_crash_rate", 0.12, "ablation-cost"),
        (("tasrp-no-gate-no-cost", "clean"), "boundary_crash_rate", 0.03, "ablation-joint-safety"),
        (("tasrp-no-gate-no-cost", "clean"), "success_rate", 0.30, "ablation-joint-success"),
    ],
)
def test_each_perturbation_breaks_its_claim(cell, metric, value, claim):
    cells = _paper_cells()
    for scenario in pv.SCENARIO_ORDER:
        cells[(*cell, scenario)][metric] = value
    _, frame = _claims(*_frames(cells))
    assert frame.loc[claim, "verdict"] == claims.FAILS
    # the tasrp noisy change also costs it the noisy lead; nothing else moves
    allowed = {claim, "noise-best"} if cell == ("tasrp", "noisy") else {claim}
    assert set(frame.index[frame["verdict"] != claims.HOLDS]) == allowed


def test_missing_cells_make_a_claim_not_measured_and_name_them(paper_frames):
    evaluations, runs = paper_frames
    absent = (evaluations["algorithm"] == "happo") & (evaluations["noise"] == "noisy")
    table, frame = _claims(evaluations[~absent], runs[runs["run_id"] != "x"])
    for key in ("noise-degradation", "noise-best"):
        assert frame.loc[key, "verdict"] == claims.NOT_MEASURED
        assert "algorithm=happo noise=noisy" in frame.loc[key, "missing"]
        assert "paper-noise.yaml" in frame.loc[key, "missing"]
    assert (frame.drop(["noise-degradation", "noise-best"])["verdict"] == claims.HOLDS).all()
    assert {c.algorithm for c in table.missing} == {"happo"}


def test_training_time_needs_the_papers_budget_and_the_order(paper_frames):
    evaluations, runs = paper_frames
    short = runs.assign(env_steps_done=runs["env_steps_done"] // 2)
    frame = _claims(evaluations, short)[1]
    assert frame.loc["time-order", "verdict"] == claims.NOT_MEASURED
    assert "not at the paper's budget" in frame.loc["time-order", "ours"]
    fast = runs.copy()
    fast.loc[fast["algorithm"] == "tasrp", "wall_time_s"] = 3600.0 * 20.0
    frame = _claims(evaluations, fast)[1]
    assert frame.loc["time-order", "verdict"] == claims.FAILS
    assert "[wall hours]" in frame.loc["time-order", "ours"]
    shared = runs.assign(device_time_s=runs["wall_time_s"] / 3.0)
    frame = _claims(evaluations, shared)[1]
    assert frame.loc["time-order", "verdict"] == claims.HOLDS
    assert "TASRP (Ours) 10.920 h" in frame.loc["time-order", "ours"]
    assert "[device hours]" in frame.loc["time-order", "ours"]


def test_claims_refuse_without_their_tables(paper_frames):
    built = tables.build_all_tables(*paper_frames, bootstrap_reps=0)
    del built["table9"]
    with pytest.raises(ValueError, match="table9"):
        claims.build_claims(built)
