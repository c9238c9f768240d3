"""The paper's claims checked against our tables: holds, does not hold, or not measured.

Each claim restates a sentence of the paper's section 5 as a comparison of cells of
Tables 6, 8, 9 and 10, read from the tables `tasrp.report.tables` built from the
database, so a verdict uses exactly the numbers the tables show. A claim whose cells
are not all filled is `not measured` and names the missing cells; it is never guessed.

The verdict compares the paper-style cell values (rates: the mean over every evaluation
round of a cell's runs). Where the cells have several training seeds, `seeds` says whether
the claim's condition also holds between the 95 % stratified-bootstrap CIs of the per-seed
IQMs (Tables 6, 9 and 10): `separated` when it holds in every scenario with each cell that
the condition puts on the larger side at its interval's low end and every other cell at
its high end.
The criteria, and the threshold where the paper's wording is qualitative ("collapses"),
are documented in docs/reports.md "Claims".
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from tasrp.config import TrainConfig
from tasrp.report import paper_values as pv
from tasrp.report.table_types import MissingCell, Provenance, ReportTable

HOLDS = "holds"
FAILS = "does not hold"
NOT_MEASURED = "not measured"
# "Collapses" (Table 10: 0.79 -> 0.15 without the teacher): below this fraction of full
# TASRP's success in every scenario. The paper's collapses fall to 0.17-0.20 of it.
COLLAPSE_FRACTION = 0.5
PAPER_BUDGET = TrainConfig().total_env_steps
# A run trains whole iterations (num_envs x H transitions each), so it stops a little
# short of the budget: 409,583,616 transitions at 1,024 envs and H = 24 (4e-5 short).
BUDGET_RTOL = 1e-3
TABLES_USED = ("table6", "table8", "table9", "table10")
SEPARATED, NOT_SEPARATED = "separated", "not separated"
# The frame columns a per-seed check reads: the IQM CI's ends and the cell's run count.
_BOUND_COLUMNS = ("ours_iqm_low", "ours_iqm_high", "n_runs")


@dataclass(frozen=True)
class Finding:
    """One claim's outcome: the verdict, our numbers and the paper's in words, the
    across-seed check and the cells that kept it from being measured."""

    verdict: str
    ours: str
    paper: str
    seeds: str = "n/a"
    missing: tuple[MissingCell, ...] = field(default=())


@dataclass(frozen=True)
class Ordering:
    """A claim's condition on one scenario's `[algorithm]` cell values: the algorithms it
    reads (`cells`) and those it puts on the larger side of its comparisons (`upper`)."""

    holds_in: Callable[[pd.Series], bool]
    cells: tuple[str, ...]
    upper: frozenset[str]


@dataclass(frozen=True)
class Bounds:
    """The per-seed IQM CIs and run counts of a comparison's cells, `[where, algorithm]`
    (where: a scenario, or a metric of Table 9's scenario averages)."""

    low: pd.DataFrame
    high: pd.DataFrame
    n_runs: pd.DataFrame


@dataclass(frozen=True)
class Claim:
    key: str
    source: str
    statement: str
    criterion: str
    check: Callable[[dict[str, ReportTable]], Finding]


def _label(algorithm: str) -> str:
    return pv.ALGORITHM_LABELS.get(algorithm, algorithm)


def _fmt(value: float) -> str:
    return f"{value:.3f}"


def _gaps(table: ReportTable, algorithms: Sequence[str], noise: str) -> tuple[MissingCell, ...]:
    return tuple(c for c in table.missing if c.algorithm in algorithms and c.noise == noise)


def _not_measured(table: ReportTable, algorithms: Sequence[str], noise: str) -> Finding:
    return Finding(NOT_MEASURED, "", "", missing=_gaps(table, algorithms, noise))


def _scenario_values(
    frame: pd.DataFrame, metric: str, algorithms: Sequence[str], column: str
) -> pd.DataFrame:
    """`[scenario, algorithm]` of `column` for one metric (scenarios in the paper's order)."""
    rows = frame[(frame["metric"] == metric) & frame["algorithm"].isin(algorithms)]
    table = rows.pivot(index="scenario", columns="algorithm", values=column)
    return table.reindex(index=list(pv.SCENARIO_ORDER), columns=list(algorithms))


def _beats(a: float, b: float, higher_is_better: bool) -> bool:
    return a > b if higher_is_better else a < b


def _leads(who: str, rivals: Sequence[str], higher_is_better: bool) -> Ordering:
    """`who`'s cell beats every rival's."""
    return Ordering(
        lambda row: all(_beats(row[who], row[r], higher_is_better) for r in rivals),
        (who, *rivals),
        frozenset([who] if higher_is_better else rivals),
    )


def _scenario_bounds(frame: pd.DataFrame, metric: str, algorithms: Sequence[str]) -> Bounds:
    return Bounds(*(_scenario_values(frame, metric, algorithms, c) for c in _BOUND_COLUMNS))


def _seed_separation(bounds: Bounds, ordering: Ordering) -> str:
    """Whether `ordering` holds in every row of `bounds` with its `upper` cells at their
    CI's low end and the others at their high end; else the first row where it does not
    (`not separated`: the intervals overlap there, or are ordered against the claim)."""
    if (bounds.n_runs < 2).to_numpy().any():
        return "n/a (fewer than 2 seeds in a cell)"
    if pd.concat([bounds.low, bounds.high]).isna().to_numpy().any():
        return "n/a (no bootstrap interval)"
    for where, low in bounds.low.iterrows():
        high = bounds.high.loc[where]
        worst = low.where(low.index.isin(list(ordering.upper)), high)
        if not ordering.holds_in(worst):
            intervals = ", ".join(
                f"{_label(a)} [{_fmt(low[a])}, {_fmt(high[a])}]" for a in low.index
            )
            return f"{NOT_SEPARATED} ({where}: {intervals})"
    return SEPARATED


def _first_gap(separations: Sequence[str]) -> str:
    """Several checks of one claim: `separated` only when every one is."""
    return next((s for s in separations if s != SEPARATED), SEPARATED)


def _best_text(values: pd.DataFrame, who: str, rivals: Sequence[str], higher: bool) -> str:
    parts = []
    for scenario, row in values.iterrows():
        rival = (row[list(rivals)].idxmax() if higher else row[list(rivals)].idxmin())
        parts.append(
            f"{scenario}: {_label(who)} {_fmt(row[who])} vs best other "
            f"{_label(rival)} {_fmt(row[rival])}"
        )
    return "; ".join(parts)


def best_in_every_scenario(
    metric: str, higher_is_better: bool
) -> Callable[[dict[str, ReportTable]], Finding]:
    """Table 6: TASRP's cell beats every other main method's in each of the three scenarios."""
    algorithms = pv.MAIN_ALGORITHMS
    who, rivals = algorithms[0], list(algorithms[1:])

    def check(tables: dict[str, ReportTable]) -> Finding:
        table = tables["table6"]
        ours = _scenario_values(table.frame, metric, algorithms, "ours_value")
        if ours.isna().to_numpy().any():
            return _not_measured(table, algorithms, "clean")
        paper = _scenario_values(table.frame, metric, algorithms, "paper_mean")
        ordering = _leads(who, rivals, higher_is_better)
        holds = all(ordering.holds_in(row) for _, row in ours.iterrows())
        return Finding(
            HOLDS if holds else FAILS,
            _best_text(ours, who, rivals, higher_is_better),
            _best_text(paper, who, rivals, higher_is_better),
            _seed_separation(_scenario_bounds(table.frame, metric, ordering.cells), ordering),
        )

    return check


def _noise_values(frame: pd.DataFrame, metric: str, noise: str, column: str) -> pd.Series:
    rows = frame[(frame["metric"] == metric) & (frame["noise"] == noise)]
    return rows.set_index("algorithm")[column].reindex(list(pv.NOISE_ALGORITHMS))


def _relative_drop(clean: pd.Series, noisy: pd.Series) -> pd.Series:
    return (clean - noisy) / clean


def smallest_noise_degradation(tables: dict[str, ReportTable]) -> Finding:
    """Table 9: TASRP's relative loss of success from clean to noisy is the smallest."""
    table = tables["table9"]
    metric = "success_rate"
    ours_clean, ours_noisy = (
        _noise_values(table.frame, metric, n, "ours_value") for n in ("clean", "noisy")
    )
    if pd.concat([ours_clean, ours_noisy]).isna().any():
        missing = _gaps(table, pv.NOISE_ALGORITHMS, "clean") + _gaps(
            table, pv.NOISE_ALGORITHMS, "noisy"
        )
        return Finding(NOT_MEASURED, "", "", missing=missing)

    def text(clean: pd.Series, noisy: pd.Series) -> str:
        drop = _relative_drop(clean, noisy)
        return "; ".join(
            f"{_label(a)} {_fmt(clean[a])} -> {_fmt(noisy[a])} ({100 * drop[a]:.1f} %)"
            for a in pv.NOISE_ALGORITHMS
        )

    drop = _relative_drop(ours_clean, ours_noisy)
    holds = all(drop["tasrp"] < drop[a] for a in pv.NOISE_ALGORITHMS[1:])
    paper_clean, paper_noisy = (
        _noise_values(table.frame, metric, n, "paper_value") for n in ("clean", "noisy")
    )
    return Finding(HOLDS if holds else FAILS, text(ours_clean, ours_noisy),
                   text(paper_clean, paper_noisy),
                   "n/a (a ratio of two cells' means; no interval)")


def best_under_noise(tables: dict[str, ReportTable]) -> Finding:
    """Table 9: with noisy observations TASRP still has the highest success and the lowest
    obstacle crash rate (scenario averages)."""
    table = tables["table9"]
    metrics = (("success_rate", True), ("obstacle_crash_rate", False))
    ours = {m: _noise_values(table.frame, m, "noisy", "ours_value") for m, _ in metrics}
    if pd.concat(list(ours.values())).isna().any():
        return _not_measured(table, pv.NOISE_ALGORITHMS, "noisy")
    paper = {m: _noise_values(table.frame, m, "noisy", "paper_value") for m, _ in metrics}

    def text(values: dict[str, pd.Series]) -> str:
        return "; ".join(
            f"{pv.METRIC_LABELS[m]}: "
            + ", ".join(f"{_label(a)} {_fmt(values[m][a])}" for a in pv.NOISE_ALGORITHMS)
            for m, _ in metrics
        )

    who, rivals = pv.NOISE_ALGORITHMS[0], pv.NOISE_ALGORITHMS[1:]
    orderings = {m: _leads(who, rivals, higher) for m, higher in metrics}
    holds = all(orderings[m].holds_in(ours[m]) for m, _ in metrics)

    def bounds(metric: str) -> Bounds:
        where = f"noisy, {pv.METRIC_LABELS[metric]}"
        return Bounds(*(
            _noise_values(table.frame, metric, "noisy", c).to_frame(where).T
            for c in _BOUND_COLUMNS
        ))

    seeds = _first_gap([_seed_separation(bounds(m), orderings[m]) for m, _ in metrics])
    return Finding(HOLDS if holds else FAILS, text(ours), text(paper), seeds)


def _ablation_values(
    tables: dict[str, ReportTable], metric: str, variants: Sequence[str], column: str
) -> pd.DataFrame:
    return _scenario_values(tables["table10"].frame, metric, ["tasrp", *variants], column)


def _per_scenario_text(values: pd.DataFrame) -> str:
    return "; ".join(
        f"{scenario}: " + ", ".join(f"{_label(a)} {_fmt(v)}" for a, v in row.items())
        for scenario, row in values.iterrows()
    )


def ablation_comparison(
    metric: str, variants: Sequence[str], ordering: Ordering
) -> Callable[[dict[str, ReportTable]], Finding]:
    """Table 10: `ordering` holds in every scenario, on rows holding full TASRP's and the
    `variants`' cell values of `metric`."""

    def check(tables: dict[str, ReportTable]) -> Finding:
        ours = _ablation_values(tables, metric, variants, "ours_value")
        if ours.isna().to_numpy().any():
            return _not_measured(tables["table10"], ["tasrp", *variants], "clean")
        paper = _ablation_values(tables, metric, variants, "paper_value")
        holds = all(ordering.holds_in(row) for _, row in ours.iterrows())
        bounds = _scenario_bounds(tables["table10"].frame, metric, ordering.cells)
        return Finding(HOLDS if holds else FAILS, _per_scenario_text(ours),
                       _per_scenario_text(paper), _seed_separation(bounds, ordering))

    return check


def _collapsed(variant: str) -> Ordering:
    return Ordering(
        lambda row: row[variant] < COLLAPSE_FRACTION * row["tasrp"],
        ("tasrp", variant), frozenset(["tasrp"]),
    )


def _not_collapsed(variant: str) -> Ordering:
    return Ordering(
        lambda row: row[variant] >= COLLAPSE_FRACTION * row["tasrp"],
        ("tasrp", variant), frozenset([variant]),
    )


def _raised(variant: str) -> Ordering:
    return Ordering(
        lambda row: row[variant] > row["tasrp"], ("tasrp", variant), frozenset([variant])
    )


_ABOVE_SINGLES = Ordering(
    lambda row: row["tasrp-no-gate-no-cost"] > max(row["tasrp-no-gate"], row["tasrp-no-cost"]),
    ("tasrp-no-gate", "tasrp-no-cost", "tasrp-no-gate-no-cost"),
    frozenset(["tasrp-no-gate-no-cost"]),
)


def joint_removal_broader(tables: dict[str, ReportTable]) -> Finding:
    """Table 10: removing gating and the cost critic together raises both crash rates above
    removing either alone, in every scenario."""
    variants = ("tasrp-no-gate", "tasrp-no-cost", "tasrp-no-gate-no-cost")
    findings = [
        ablation_comparison(metric, variants, _ABOVE_SINGLES)(tables)
        for metric in ("obstacle_crash_rate", "boundary_crash_rate")
    ]
    if any(f.verdict == NOT_MEASURED for f in findings):
        return findings[0]
    verdict = HOLDS if all(f.verdict == HOLDS for f in findings) else FAILS
    labelled = list(zip(("obstacle", "boundary"), findings, strict=True))
    ours = " | ".join(f"{label}: {f.ours}" for label, f in labelled)
    paper = " | ".join(f"{label}: {f.paper}" for label, f in labelled)
    seeds = _first_gap(
        [f"{label}: {f.seeds}" if f.seeds.startswith(NOT_SEPARATED) else f.seeds
         for label, f in labelled]
    )
    return Finding(verdict, ours, paper, seeds)


def training_time_order(tables: dict[str, ReportTable]) -> Finding:
    """Table 8: TASRP trains longer than MAPPO and shorter than HATRPO, at the paper's budget
    (device hours where every run of the three records them, else wall hours)."""
    table = tables["table8"]
    compared = ("tasrp", "mappo", "hatrpo")
    frame = table.frame.set_index("algorithm").reindex(list(compared))
    hours = frame["ours_hours_value"]
    if hours.isna().any():
        return _not_measured(table, compared, "clean")
    budgets = frame["ours_env_steps_value"]
    if not np.allclose(budgets.to_numpy(dtype=float), PAPER_BUDGET, rtol=BUDGET_RTOL):
        trained = ", ".join(f"{_label(a)} {budgets[a]:.4g}" for a in compared)
        return Finding(
            NOT_MEASURED,
            f"runs not at the paper's budget of {PAPER_BUDGET:.4g} transitions ({trained})",
            "",
        )
    device = frame["ours_device_hours_value"]
    basis, values = ("device hours", device) if device.notna().all() else ("wall hours", hours)
    paper = frame["paper_hours_value"]

    def text(values: pd.Series, unit: str) -> str:
        ratios = ", ".join(
            f"{_label(a)} {values[a]:.3f} h ({values[a] / values['mappo']:.3f} x MAPPO)"
            for a in compared
        )
        return f"{ratios} [{unit}]"

    holds = values["mappo"] < values["tasrp"] < values["hatrpo"]
    return Finding(HOLDS if holds else FAILS, text(values, basis), text(paper, pv.TABLE8_DEVICE),
                   "n/a (training hours, not per-seed scores)")


NO_TEACHER, NO_GATE, NO_RESIDUAL, NO_COST, NO_GATE_NO_COST = pv.ABLATION_ALGORITHMS[1:]

CLAIMS: tuple[Claim, ...] = (
    Claim(
        "main-success", "Table 6 (sec. 5.2)",
        "TASRP has the highest task success rate in all three scenarios.",
        "TASRP's success rate above every other main method's in each scenario",
        best_in_every_scenario("success_rate", True),
    ),
    Claim(
        "main-obstacle", "Table 6 (sec. 5.2)",
        "TASRP has the lowest obstacle crash rate in all three scenarios.",
        "TASRP's obstacle crash rate below every other main method's in each scenario",
        best_in_every_scenario("obstacle_crash_rate", False),
    ),
    Claim(
        "noise-degradation", "Table 9 (sec. 5.3)",
        "Under observation noise TASRP degrades least (success -6.7 % against -12.6 % and "
        "-13.7 % for MAPPO and HAPPO).",
        "TASRP's relative loss of scenario-averaged success, clean to noisy, smaller than "
        "MAPPO's and HAPPO's",
        smallest_noise_degradation,
    ),
    Claim(
        "noise-best", "Table 9 (sec. 5.3)",
        "Under noise TASRP still has the highest success and the lowest obstacle crash rate.",
        "noisy, scenario-averaged: TASRP's success above and obstacle crash rate below "
        "MAPPO's and HAPPO's",
        best_under_noise,
    ),
    Claim(
        "ablation-teacher", "Table 10 (sec. 5.6)",
        "Removing the goal-oriented teacher collapses task success.",
        f"success without the teacher below {COLLAPSE_FRACTION:g} x full TASRP's in each "
        "scenario",
        ablation_comparison("success_rate", [NO_TEACHER], _collapsed(NO_TEACHER)),
    ),
    Claim(
        "ablation-residual", "Table 10 (sec. 5.6)",
        "Removing the dual-head residual collapses task success.",
        f"success without the dual-head residual below {COLLAPSE_FRACTION:g} x full "
        "TASRP's in each scenario",
        ablation_comparison("success_rate", [NO_RESIDUAL], _collapsed(NO_RESIDUAL)),
    ),
    Claim(
        "ablation-gate", "Table 10 (sec. 5.6)",
        "Removing risk gating raises the obstacle crash rate.",
        "obstacle crash rate without gating above full TASRP's in each scenario",
        ablation_comparison("obstacle_crash_rate", [NO_GATE], _raised(NO_GATE)),
    ),
    Claim(
        "ablation-cost", "Table 10 (sec. 5.6)",
        "Removing the safety-cost critic raises the obstacle crash rate.",
        "obstacle crash rate without the cost critic above full TASRP's in each scenario",
        ablation_comparison("obstacle_crash_rate", [NO_COST], _raised(NO_COST)),
    ),
    Claim(
        "ablation-joint-safety", "Table 10 (sec. 5.6)",
        "Removing gating and the cost critic together deteriorates safety more broadly than "
        "removing either alone.",
        "without both: obstacle and boundary crash rates above each single removal's in "
        "each scenario",
        joint_removal_broader,
    ),
    Claim(
        "ablation-joint-success", "Table 10 (sec. 5.6)",
        "Removing gating and the cost critic together does not collapse task success.",
        f"success without both at least {COLLAPSE_FRACTION:g} x full TASRP's in each scenario",
        ablation_comparison("success_rate", [NO_GATE_NO_COST], _not_collapsed(NO_GATE_NO_COST)),
    ),
    Claim(
        "time-order", "Table 8 (sec. 5.2)",
        "TASRP costs moderately more training time than MAPPO and much less than HATRPO.",
        "hours at the paper's budget: MAPPO < TASRP < HATRPO",
        training_time_order,
    ),
)


def build_claims(tables: dict[str, ReportTable]) -> ReportTable:
    """The claims table from the built tables (`TABLES_USED` keys of
    `tasrp.report.tables.build_all_tables`): one row per claim of `CLAIMS`."""
    absent = [name for name in TABLES_USED if name not in tables]
    if absent:
        raise ValueError(f"the claims need tables {absent}")
    rows, missing = [], []
    for claim in CLAIMS:
        finding = claim.check(tables)
        missing += finding.missing
        rows.append(
            {
                "claim": claim.key,
                "source": claim.source,
                "statement": claim.statement,
                "criterion": claim.criterion,
                "verdict": finding.verdict,
                "ours": finding.ours or "n/a",
                "paper": finding.paper or "n/a",
                "seeds": finding.seeds,
                "missing": "; ".join(c.describe() for c in finding.missing),
            }
        )
    run_ids = sorted({r for name in TABLES_USED for r in tables[name].provenance.run_ids})
    provenance = Provenance(
        run_ids=tuple(run_ids),
        commits=tuple(sorted({c for n in TABLES_USED for c in tables[n].provenance.commits})),
        devices=tuple(sorted({d for n in TABLES_USED for d in tables[n].provenance.devices})),
    )
    return ReportTable(
        name="claims",
        caption=(
            "The paper's claims (section 5) against our tables: holds / does not hold / not "
            "measured, with our numbers and the paper's; seeds: whether the per-seed IQM "
            "95 % bootstrap CIs are also separated."
        ),
        frame=pd.DataFrame(rows),
        display_columns=(
            "claim", "source", "statement", "verdict", "ours", "paper", "seeds", "criterion",
        ),
        provenance=provenance,
        missing=tuple(dict.fromkeys(missing)),
    )
