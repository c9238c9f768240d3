"""Whether bfloat16 hidden layers learn what float32 ones do (issue 31, "A faster update").

Reads the grids of one database that differ only in `train.compute_dtype`
(experiments/calibration/precision-float32.yaml and precision-bfloat16.yaml: MAPPO and TASRP,
seeds 0-2; precision-2-float32.yaml and precision-2-bfloat16.yaml: TASRP, seeds 3-5; all at
12 % of the budget, validation protocol) and writes:

* a Markdown table: per algorithm, validation scenario and metric, each dtype's seed values,
  their mean, and the verdict of the rule below;
* a figure: the training curves of both dtypes overlaid (every seed, one line each).

The rule ("within the seed-to-seed spread"): for each algorithm, scenario and metric the
bfloat16 seeds' mean must lie within the float32 seeds' mean +- 2 standard errors of the
difference of the two seed means (Welch, from both groups' seed standard deviations), that is
|t| <= 2. A metric whose difference is larger is reported as such; nothing here is tuned.

    JAX_PLATFORMS=cpu python scripts/precision_compare.py --db registry/calibration.db \
        --out-table /tmp/precision.md --out-figure docs/precision-curves.png
"""

from __future__ import annotations

import argparse
import math
import statistics
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from tasrp.report.data import load_report_data  # noqa: E402

GRIDS = {
    dtype: (f"calibration-precision-{dtype}", f"calibration-precision-2-{dtype}")
    for dtype in ("float32", "bfloat16")
}
METRICS = {
    "success_rate": "success",
    "obstacle_crash_rate": "obstacle",
    "boundary_crash_rate": "boundary",
    "inter_uav_share": "inter-UAV",
}
CURVES = ("mean_return", "success_rate", "obstacle_crash_rate", "policy_std")
T_LIMIT = 2.0


def seed_values(evaluations: pd.DataFrame) -> pd.DataFrame:
    """Per run and validation scenario, each metric's mean over the rounds."""
    frame = evaluations.assign(
        inter_uav_share=evaluations["inter_uav_collisions"] / evaluations["instances"]
    )
    keys = ["algorithm", "seed", "eval_scenario"]
    return frame.groupby(keys, as_index=False)[list(METRICS)].mean()


def welch_t(full: list[float], low: list[float]) -> float:
    """(mean(low) - mean(full)) / sqrt(s_full^2 / n + s_low^2 / m); 0 when both spreads are 0."""
    se = math.sqrt(statistics.variance(full) / len(full) + statistics.variance(low) / len(low))
    diff = statistics.fmean(low) - statistics.fmean(full)
    return 0.0 if se == 0 else diff / se


def comparison_rows(values: dict[str, pd.DataFrame]) -> list[dict[str, object]]:
    rows = []
    full, low = values["float32"], values["bfloat16"]
    for (algorithm, scenario), cell in full.groupby(["algorithm", "eval_scenario"]):
        other = low[(low["algorithm"] == algorithm) & (low["eval_scenario"] == scenario)]
        for metric, label in METRICS.items():
            a = cell.sort_values("seed")[metric].tolist()
            b = other.sort_values("seed")[metric].tolist()
            t = welch_t(a, b)
            rows.append({
                "algorithm": algorithm,
                "scenario": scenario,
                "metric": label,
                "float32 seeds": " / ".join(f"{v:.3f}" for v in a),
                "float32 mean": statistics.fmean(a),
                "bfloat16 seeds": " / ".join(f"{v:.3f}" for v in b),
                "bfloat16 mean": statistics.fmean(b),
                "difference": statistics.fmean(b) - statistics.fmean(a),
                "t": t,
                "within": abs(t) <= T_LIMIT,
            })
    return rows


def markdown(rows: list[dict[str, object]]) -> str:
    columns = list(rows[0])
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        cells = []
        for key in columns:
            value = row[key]
            if isinstance(value, bool):
                cells.append("yes" if value else "**no**")
            elif isinstance(value, float):
                cells.append(f"{value:+.3f}" if key in ("difference", "t") else f"{value:.3f}")
            else:
                cells.append(str(value))
        lines.append("| " + " | ".join(cells) + " |")
    held = sum(bool(r["within"]) for r in rows)
    lines.append("")
    lines.append(f"{held} of {len(rows)} comparisons within |t| <= {T_LIMIT:g}.")
    return "\n".join(lines) + "\n"


def plot_curves(curves: dict[str, pd.DataFrame], path: Path) -> None:
    algorithms = sorted(set(curves["float32"]["algorithm"]))
    fig, axes = plt.subplots(
        len(algorithms), len(CURVES), figsize=(4 * len(CURVES), 3.2 * len(algorithms)),
        squeeze=False,
    )
    colours = {"float32": "tab:blue", "bfloat16": "tab:orange"}
    for i, algorithm in enumerate(algorithms):
        for j, metric in enumerate(CURVES):
            ax = axes[i][j]
            for dtype, frame in curves.items():
                part = frame[(frame["algorithm"] == algorithm) & (frame["metric"] == metric)]
                for n, (_, line) in enumerate(part.groupby("seed")):
                    line = line.sort_values("env_step")
                    ax.plot(
                        line["env_step"] / 1e6, line["value"], color=colours[dtype],
                        alpha=0.8, linewidth=1.0, label=dtype if n == 0 else None,
                    )
            ax.set_title(f"{algorithm}: {metric}", fontsize=9)
            ax.set_xlabel("env steps (M)", fontsize=8)
            ax.tick_params(labelsize=7)
            if i == 0 and j == 0 and ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
    fig.suptitle("float32 against bfloat16 hidden layers: every seed a line, 5e7 transitions")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", default="registry/calibration.db")
    parser.add_argument("--out-table", type=Path, required=True)
    parser.add_argument("--out-figure", type=Path, required=True)
    args = parser.parse_args()
    data = load_report_data(args.db)
    values, curves = {}, {}
    for dtype, grids in GRIDS.items():
        part = data.for_experiments(list(grids))
        values[dtype] = seed_values(part.evaluations)
        curves[dtype] = part.curves
    args.out_table.parent.mkdir(parents=True, exist_ok=True)
    args.out_table.write_text(markdown(comparison_rows(values)), encoding="utf-8")
    plot_curves(curves, args.out_figure)
    print(args.out_table, args.out_figure)


if __name__ == "__main__":
    main()
