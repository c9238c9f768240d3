"""Figures 3-10 of the paper rebuilt from curve / evaluation frames and plain arrays.

Inputs (long formats; see docs/reports.md):

- curves: `run_id, algorithm, seed, env_step, metric, value`, one row per logged point;
- evaluations: the frame of tasrp.report.tables (one row per run, scenario and round);
- Figures 7 and 8 take plain arrays (`LayoutView`, `TrajectoryView`) so the
  environment can feed them without this module importing it.

Figures are drawn on matplotlib's Agg canvas (no display, no pyplot state) and written
as PNG and PDF. Every algorithm has one colour in every figure (`PALETTE`); a series
that has no data is named in a 'missing data' note on its axes, never silently dropped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle
from matplotlib.ticker import EngFormatter

from tasrp.report import paper_values as pv

CURVE_COLUMNS = ("run_id", "algorithm", "seed", "env_step", "metric", "value")

# One colour per algorithm, the same in every figure (tab10 hues).
PALETTE: dict[str, str] = {
    "tasrp": "#d62728",
    "mappo": "#1f77b4",
    "happo": "#2ca02c",
    "hatrpo": "#ff7f0e",
    "macpo": "#9467bd",
    "tasrp-no-teacher": "#8c564b",
    "tasrp-no-gate": "#e377c2",
    "tasrp-no-residual": "#7f7f7f",
    "tasrp-no-cost": "#bcbd22",
    "tasrp-no-gate-no-cost": "#17becf",
}
SCENARIO_MARKERS = {"random": "o", "blocking": "s", "gate": "^"}
ENTITY_COLOURS = {"uav0": "#1f77b4", "uav1": "#2ca02c", "target": "#d62728"}
METRIC_AXIS_LABELS = {
    "success_rate": "task success rate (fraction of episodes)",
    "obstacle_crash_rate": "obstacle crash rate (fraction of episodes)",
    "boundary_crash_rate": "boundary crash rate (fraction of episodes)",
    "inter_uav_collisions": "inter-UAV collisions (count)",
    "collision_rate": "inter-UAV collisions per finished episode",
    "collisions": "inter-UAV collisions per curve window (count)",
}
STEP_AXIS_LABEL = "environment steps (transitions)"
MISSING_NOTE = "missing data"


@dataclass(frozen=True)
class ReportFigure:
    """A built figure, the series that had no data, and the runs drawn."""

    name: str
    caption: str
    figure: Figure
    missing: tuple[str, ...]
    run_ids: tuple[str, ...]


@dataclass(frozen=True)
class LayoutView:
    """One layout seen from above (Figure 7).

    obstacles: `[M, 5]` rows (x, y, radius, height, active) in m, active in {0, 1};
    uav_starts: `[U, 2]` or `[U, 3]` start positions (m); target_start: `[2]` or `[3]`.
    """

    scenario: str
    obstacles: np.ndarray
    arena_radius: float
    uav_starts: np.ndarray
    target_start: np.ndarray


@dataclass(frozen=True)
class TrajectoryView:
    """One episode in 3-D (Figure 8): obstacles `[M, 5]` as in LayoutView,
    uav_trajectories `[U, T, 3]` (uav0, uav1), target_trajectory `[T, 3]`, all in m."""

    scenario: str
    obstacles: np.ndarray
    arena_radius: float
    arena_height: float
    uav_trajectories: np.ndarray
    target_trajectory: np.ndarray


# --------------------------------------------------------------------------- helpers


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _require_columns(frame: pd.DataFrame, columns: Sequence[str], what: str) -> None:
    absent = [c for c in columns if c not in frame.columns]
    if absent:
        raise ValueError(f"{what} frame lacks columns {absent}")


def _algorithm_label(algorithm: str) -> str:
    return pv.ALGORITHM_LABELS.get(algorithm, algorithm)


def note_nothing_drawn(ax: Axes, missing: Sequence[str]) -> None:
    """A centred 'missing data' note naming the absent series, for an axes left empty."""
    ax.text(0.5, 0.5, f"{MISSING_NOTE}: {', '.join(missing)}", transform=ax.transAxes,
            ha="center", va="center", fontsize=11, color="0.3", wrap=True)


def missing_handles(algorithms: Sequence[str]) -> list[Line2D]:
    """Legend entries 'LABEL: missing data' for absent series.

    In the legend rather than as free text so that matplotlib places them clear of the
    data, next to the series that are drawn.
    """
    return [
        Line2D([], [], ls="none", marker="x", color=PALETTE.get(a, "0.4"),
               label=f"{_algorithm_label(a)}: {MISSING_NOTE}")
        for a in algorithms
    ]


def _legend_or_note(ax: Axes, drawn: list, missing: Sequence[str], **legend_kw) -> None:
    if drawn:
        ax.legend(handles=[*drawn, *missing_handles(missing)], fontsize=7, **legend_kw)
    elif missing:
        note_nothing_drawn(ax, missing)


def curve_band(runs_curves: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Mean and sample std across runs of one algorithm's curve of one metric.

    `runs_curves`: rows `[run_id, env_step, value]`. Runs logged at different steps are
    linearly interpolated onto the union of their steps inside the range all runs cover.
    Returns (steps `[S]`, mean `[S]`, std `[S]` (NaN with one run), number of runs).
    """
    per_run = [
        group.sort_values("env_step")[["env_step", "value"]].to_numpy(dtype=float)
        for _, group in runs_curves.groupby("run_id")
    ]
    start = max(run[0, 0] for run in per_run)
    stop = min(run[-1, 0] for run in per_run)
    steps = np.unique(np.concatenate([run[:, 0] for run in per_run]))
    steps = steps[(steps >= start) & (steps <= stop)]
    values = np.stack([np.interp(steps, run[:, 0], run[:, 1]) for run in per_run])
    std = values.std(axis=0, ddof=1) if len(per_run) > 1 else np.full(len(steps), np.nan)
    return steps, values.mean(axis=0), std, len(per_run)


def _plot_curves(ax: Axes, curves: pd.DataFrame, metric: str, algorithms: Sequence[str]) -> list:
    """Draw each algorithm's mean curve with a ±1 std band; return the absent algorithms."""
    missing = []
    for index, algorithm in enumerate(algorithms):
        mine = curves[(curves["algorithm"] == algorithm) & (curves["metric"] == metric)]
        if mine.empty:
            missing.append(algorithm)
            continue
        steps, mean, std, n_runs = curve_band(mine)
        colour = PALETTE[algorithm]
        layer = _layer(index, len(algorithms))
        ax.plot(steps, mean, color=colour, lw=2.0 if index == 0 else 1.4, zorder=layer,
                label=f"{_algorithm_label(algorithm)} (n={n_runs})")
        if n_runs > 1:
            low, high = mean - std, mean + std
            if metric in pv.RATE_METRICS:  # a rate band beyond [0, 1] would show impossible values
                low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
            ax.fill_between(steps, low, high, color=colour, alpha=0.2, lw=0, zorder=layer - 0.5)
    ax.set_xlabel(STEP_AXIS_LABEL)
    ax.set_ylabel(METRIC_AXIS_LABELS.get(metric, metric))
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 400M rather than an offset 1e8
    _value_limits(ax, metric)
    ax.grid(alpha=0.3)
    _legend_or_note(ax, ax.get_lines(), missing, loc="best")
    return missing


COUNT_METRICS = ("collision_rate", "collisions", "inter_uav_collisions")


def _layer(index: int, count: int) -> float:
    """zorder of the index-th algorithm: the first (TASRP, ours) on top, so that an equal
    curve of a baseline cannot hide it."""
    return 2.0 + count - index


def _value_limits(ax: Axes, metric: str) -> None:
    """Rates on the whole [0, 1] range, counts from 0: panels compare at a glance and a flat
    zero line is not shown on a negative axis."""
    if metric in pv.RATE_METRICS:
        ax.set_ylim(-0.02, 1.02)
    elif metric in COUNT_METRICS:
        ax.set_ylim(bottom=0.0, top=max(ax.get_ylim()[1], 0.05))


def _curve_figure(
    name: str,
    caption: str,
    curves: pd.DataFrame,
    panels: Sequence[tuple[str, str]],
    algorithms: Sequence[str],
    training_scenario: str,
) -> ReportFigure:
    _require_columns(curves, CURVE_COLUMNS, "curves")
    figure = _new_figure(6.0 * len(panels), 4.2)
    missing = []
    for ax, (metric, title) in zip(figure.subplots(1, len(panels), squeeze=False)[0], panels,
                                   strict=True):
        absent = _plot_curves(ax, curves, metric, algorithms)
        missing += [f"{algorithm}:{metric}" for algorithm in absent]
        ax.set_title(f"{title} (training layouts: {training_scenario})")
    used = curves[curves["algorithm"].isin(algorithms)]
    return ReportFigure(name, caption, figure, tuple(missing), _run_ids(used))


def _run_ids(frame: pd.DataFrame) -> tuple[str, ...]:
    return tuple(sorted(str(r) for r in frame["run_id"].unique()))


# --------------------------------------------------------------------------- training curves


def build_figure3(
    curves: pd.DataFrame,
    algorithms: Sequence[str] = pv.MAIN_ALGORITHMS,
    training_scenario: str = "mixed",
) -> ReportFigure:
    """Figure 3: task success rate vs env steps, mean over seeds ± 1 std band."""
    return _curve_figure(
        "figure3",
        "Figure 3. Task success rate during training (mean over seeds, band ±1 std).",
        curves,
        [("success_rate", "Task success rate")],
        algorithms,
        training_scenario,
    )


def build_figure4(
    curves: pd.DataFrame,
    algorithms: Sequence[str] = pv.MAIN_ALGORITHMS,
    training_scenario: str = "mixed",
) -> ReportFigure:
    """Figure 4: (a) obstacle and (b) boundary crash rate vs env steps."""
    return _curve_figure(
        "figure4",
        "Figure 4. Safety during training: (a) obstacle crash rate, (b) boundary crash rate.",
        curves,
        [("obstacle_crash_rate", "(a) Obstacle crash rate"),
         ("boundary_crash_rate", "(b) Boundary crash rate")],
        algorithms,
        training_scenario,
    )


def build_figure5(
    curves: pd.DataFrame,
    algorithms: Sequence[str] = pv.MAIN_ALGORITHMS,
    training_scenario: str = "mixed",
    metric: str = "collision_rate",
) -> ReportFigure:
    """Figure 5: inter-UAV collisions vs env steps.

    The trainer's curves log `collision_rate` (collisions per finished episode, which does
    not depend on the curve cadence) and `collisions` (a count per curve window).
    """
    return _curve_figure(
        "figure5",
        "Figure 5. Inter-UAV collisions during training (mean over seeds, band ±1 std).",
        curves,
        [(metric, "Inter-UAV collisions")],
        algorithms,
        training_scenario,
    )


def build_figure9(
    curves: pd.DataFrame,
    evaluations: pd.DataFrame,
    algorithms: Sequence[str] = pv.ABLATION_ALGORITHMS,
    training_scenario: str = "mixed",
) -> ReportFigure:
    """Figure 9: ablation training curves (a) success, (b) obstacle crash, (c) boundary
    crash, and (d) validation inter-UAV collisions per scenario (clean evaluations)."""
    _require_columns(curves, CURVE_COLUMNS, "curves")
    figure = _new_figure(12.0, 8.4)
    axes = figure.subplots(2, 2).ravel()
    panels = [
        ("success_rate", "(a) Task success rate"),
        ("obstacle_crash_rate", "(b) Obstacle crash rate"),
        ("boundary_crash_rate", "(c) Boundary crash rate"),
    ]
    missing = []
    for ax, (metric, title) in zip(axes[:3], panels, strict=True):
        absent = _plot_curves(ax, curves, metric, algorithms)
        missing += [f"{algorithm}:{metric}" for algorithm in absent]
        ax.set_title(f"{title} (training layouts: {training_scenario})")
    clean = evaluations[evaluations["noise"] == "clean"]
    missing += [f"{a}:validation collisions" for a in _collision_bars(axes[3], clean, algorithms)]
    used = pd.concat([curves[["run_id", "algorithm"]], clean[["run_id", "algorithm"]]])
    return ReportFigure(
        "figure9",
        "Figure 9. TASRP and its ablations: training curves (a-c) and validation inter-UAV "
        "collisions (d).",
        figure,
        tuple(missing),
        _run_ids(used[used["algorithm"].isin(algorithms)]),
    )


# Training diagnostics (issue 30 items 1-2): the curve metric and its panel title.
DIAGNOSTIC_PANELS = (
    ("entropy", "(a) Policy entropy"),
    ("policy_std", "(b) Policy std (action range: 1)"),
    ("lambda_c", "(c) Lagrange multiplier lambda_c"),
    ("episode_cost", "(d) Mean cost of finished episodes"),
)


def build_diagnostics_figure(
    curves: pd.DataFrame, training_scenario: str = "mixed"
) -> ReportFigure:
    """Training diagnostics vs env steps: entropy, policy std, lambda_c and episode cost
    panels (DIAGNOSTIC_PANELS), one line per run of `curves` (`[points, CURVE_COLUMNS]`),
    coloured by algorithm. `missing` names `algorithm seed S:metric` for every run that did
    not record a panel's metric (lambda_c only for pv.LAGRANGIAN_ALGORITHMS)."""
    _require_columns(curves, CURVE_COLUMNS, "curves")
    figure = _new_figure(12.0, 8.4)
    runs = curves[["run_id", "algorithm", "seed"]].drop_duplicates().sort_values("run_id")
    missing = []
    for ax, (metric, title) in zip(figure.subplots(2, 2).ravel(), DIAGNOSTIC_PANELS,
                                   strict=True):
        absent = []
        for run in runs.itertuples(index=False):
            label = f"{_algorithm_label(run.algorithm)} seed {run.seed}"
            mine = curves[(curves["run_id"] == run.run_id) & (curves["metric"] == metric)]
            if mine.empty:
                if metric != "lambda_c" or run.algorithm in pv.LAGRANGIAN_ALGORITHMS:
                    absent.append(label)
                    missing.append(f"{run.algorithm} seed {run.seed}:{metric}")
                continue
            mine = mine.sort_values("env_step")
            ax.plot(mine["env_step"], mine["value"], color=PALETTE.get(run.algorithm, "0.4"),
                    lw=1.4, label=f"{label} (run {run.run_id})")
        ax.set_title(f"{title} (training layouts: {training_scenario})")
        ax.set_xlabel(STEP_AXIS_LABEL)
        ax.set_ylabel(metric)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
        if ax.get_lines():
            ax.legend(fontsize=7, loc="best")
            if absent:
                ax.text(0.01, 0.01, f"{MISSING_NOTE}: {', '.join(absent)}", fontsize=7,
                        color="0.3", transform=ax.transAxes, wrap=True)
        else:
            note_nothing_drawn(ax, absent or ["no run"])
    return ReportFigure(
        "diagnostics",
        "Training diagnostics: policy entropy, policy std, lambda_c and the mean cost of the "
        "finished episodes vs environment steps, one line per run.",
        figure,
        tuple(missing),
        _run_ids(runs),
    )


def _collision_bars(ax: Axes, evaluations: pd.DataFrame, algorithms: Sequence[str]) -> list:
    """Grouped bars: per scenario, each algorithm's collisions summed over the rounds of a
    run and averaged over runs (the Table 6 / 10 cell value). Returns absent algorithms."""
    width = 0.8 / len(algorithms)
    missing = []
    for index, algorithm in enumerate(algorithms):
        mine = evaluations[evaluations["algorithm"] == algorithm]
        if mine.empty:
            missing.append(algorithm)
            continue
        totals = mine.groupby(["scenario", "run_id"])["inter_uav_collisions"].sum()
        per_scenario = totals.groupby("scenario").mean()
        xs = [i + (index - (len(algorithms) - 1) / 2) * width
              for i, s in enumerate(pv.SCENARIO_ORDER) if s in per_scenario.index]
        heights = [per_scenario[s] for s in pv.SCENARIO_ORDER if s in per_scenario.index]
        ax.bar(xs, heights, width=width, color=PALETTE[algorithm],
               label=_algorithm_label(algorithm))
        if not any(heights):  # a zero bar is invisible: mark where it stands
            ax.scatter(xs, heights, marker="_", s=120, color=PALETTE[algorithm], zorder=3,
                       clip_on=False)
    ax.set_xticks(range(len(pv.SCENARIO_ORDER)), [f"{s}" for s in pv.SCENARIO_ORDER])
    ax.set_xlim(-0.5, len(pv.SCENARIO_ORDER) - 0.5)
    ax.set_xlabel("validation scenario")
    ax.set_ylabel("inter-UAV collisions per run (count over all rounds)")
    ax.set_title("(d) Validation inter-UAV collisions (clean)")
    _value_limits(ax, "inter_uav_collisions")
    _legend_or_note(ax, ax.get_legend_handles_labels()[0], missing, loc="best")
    return missing


# --------------------------------------------------------------------------- trade-off scatter


def _scatter_tradeoff(
    ax: Axes, evaluations: pd.DataFrame, crash_metric: str, algorithms: Sequence[str]
) -> list:
    """One point per evaluation round: crash rate (x) vs success rate (y), colour by
    algorithm, marker by validation scenario. Returns the absent algorithms."""
    missing = []
    for index, algorithm in enumerate(algorithms):
        mine = evaluations[evaluations["algorithm"] == algorithm]
        if mine.empty:
            missing.append(algorithm)
            continue
        for scenario, marker in SCENARIO_MARKERS.items():
            rows = mine[mine["scenario"] == scenario]
            ax.scatter(rows[crash_metric], rows["success_rate"], s=36, marker=marker,
                       color=PALETTE[algorithm], alpha=0.75, edgecolors="white",
                       linewidths=0.4, zorder=_layer(index, len(algorithms)))
    ax.set_xlabel(METRIC_AXIS_LABELS[crash_metric])
    ax.set_ylabel(METRIC_AXIS_LABELS["success_rate"])
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    colour_handles = [
        Line2D([], [], ls="", marker="o", color=PALETTE[a], label=_algorithm_label(a))
        for a in algorithms
        if a not in missing
    ]
    _legend_or_note(ax, colour_handles, missing, loc="upper right")
    if colour_handles:
        ax.add_artist(ax.get_legend())  # keep it when the marker legend is added
        marker_handles = [
            Line2D([], [], ls="", marker=m, color="0.4", label=s)
            for s, m in SCENARIO_MARKERS.items()
        ]
        ax.legend(handles=marker_handles, fontsize=7, loc="lower left", title="scenario",
                  title_fontsize=7)
    return missing


def _tradeoff_figure(
    name: str,
    caption: str,
    evaluations: pd.DataFrame,
    panels: Sequence[tuple[str, str]],
    algorithms: Sequence[str],
    noise: str,
) -> ReportFigure:
    chosen = evaluations[evaluations["noise"] == noise]
    figure = _new_figure(12.0, 5.0)
    missing = []
    for ax, (crash_metric, title) in zip(figure.subplots(1, 2), panels, strict=True):
        absent = _scatter_tradeoff(ax, chosen, crash_metric, algorithms)
        missing += [f"{algorithm}:{crash_metric}" for algorithm in absent]
        ax.set_title(f"{title}\n(validation scenarios: random, blocking, gate; {noise})")
    return ReportFigure(
        name, caption, figure, tuple(missing),
        _run_ids(chosen[chosen["algorithm"].isin(algorithms)]),
    )


def build_figure6(
    evaluations: pd.DataFrame,
    algorithms: Sequence[str] = pv.MAIN_ALGORITHMS,
    noise: str = "clean",
) -> ReportFigure:
    """Figure 6: success vs (a) boundary and (b) obstacle crash rate, one point per round."""
    return _tradeoff_figure(
        "figure6",
        "Figure 6. Safety-performance trade-off per evaluation round: (a) success vs boundary "
        "crash rate, (b) success vs obstacle crash rate.",
        evaluations,
        [("boundary_crash_rate", "(a) Success vs boundary crash"),
         ("obstacle_crash_rate", "(b) Success vs obstacle crash")],
        algorithms,
        noise,
    )


def build_figure10(
    evaluations: pd.DataFrame,
    algorithms: Sequence[str] = pv.ABLATION_ALGORITHMS,
    noise: str = "clean",
) -> ReportFigure:
    """Figure 10: the ablations' success vs (a) obstacle and (b) boundary crash rate."""
    return _tradeoff_figure(
        "figure10",
        "Figure 10. Ablation trade-off per evaluation round: (a) success vs obstacle crash "
        "rate, (b) success vs boundary crash rate.",
        evaluations,
        [("obstacle_crash_rate", "(a) Success vs obstacle crash"),
         ("boundary_crash_rate", "(b) Success vs boundary crash")],
        algorithms,
        noise,
    )


# --------------------------------------------------------------------------- environment views


def _check_obstacles(obstacles: np.ndarray) -> np.ndarray:
    array = np.asarray(obstacles, dtype=float)
    if array.ndim != 2 or array.shape[1] != 5:
        raise ValueError(
            f"obstacles must be [M, 5] (x, y, radius, height, active), got {array.shape}"
        )
    return array[array[:, 4] > 0.5]


def _panel_title(index: int, scenario: str) -> str:
    return f"({chr(ord('a') + index)}) {scenario} scenario"


def _empty_views_figure(name: str, caption: str, what: str) -> ReportFigure:
    figure = _new_figure(5.0, 4.0)
    ax = figure.subplots()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(what)
    note_nothing_drawn(ax, [what])
    return ReportFigure(name, caption, figure, (what,), ())


def build_figure7(layouts: Sequence[LayoutView]) -> ReportFigure:
    """Figure 7: top view of each layout (arena, active obstacles, UAV and target starts)."""
    caption = "Figure 7. Obstacle layouts seen from above, one panel per validation scenario."
    if not layouts:
        return _empty_views_figure("figure7", caption, "no layouts supplied")
    figure = _new_figure(4.6 * len(layouts), 4.9)
    for index, (ax, view) in enumerate(
        zip(figure.subplots(1, len(layouts), squeeze=False)[0], layouts, strict=True)
    ):
        ax.add_patch(Circle((0.0, 0.0), view.arena_radius, fill=False, color="0.2", lw=1.2))
        for x, y, radius, _, _ in _check_obstacles(view.obstacles):
            ax.add_patch(Circle((x, y), radius, color="0.55", alpha=0.8))
        starts = np.atleast_2d(np.asarray(view.uav_starts, dtype=float))
        for uav, start in enumerate(starts):
            colour = ENTITY_COLOURS.get(f"uav{uav}", "0.2")
            ax.plot(start[0], start[1], "o", color=colour, ms=7, label=f"UAV {uav} start")
        target = np.asarray(view.target_start, dtype=float)
        ax.plot(target[0], target[1], "*", color=ENTITY_COLOURS["target"], ms=12,
                label="target start")
        limit = view.arena_radius * 1.05
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-limit, limit)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(_panel_title(index, view.scenario))
        ax.legend(handles=[*ax.get_lines(), Circle((0, 0), 1, color="0.55", label="obstacle")],
                  fontsize=7, loc="upper right")
    return ReportFigure("figure7", caption, figure, (), ())


def _draw_cylinder(ax: Axes, x: float, y: float, radius: float, height: float) -> None:
    angle, z = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.array([0.0, height]))
    ax.plot_surface(x + radius * np.cos(angle), y + radius * np.sin(angle), z,
                    color="0.6", alpha=0.35, linewidth=0)


def build_figure8(trajectories: Sequence[TrajectoryView]) -> ReportFigure:
    """Figure 8: 3-D trajectories of UAV 0, UAV 1 and the target among the obstacles."""
    caption = "Figure 8. Three-dimensional trajectories of UAV 0, UAV 1 and the target."
    if not trajectories:
        return _empty_views_figure("figure8", caption, "no trajectories supplied")
    figure = _new_figure(5.0 * len(trajectories), 5.0)
    for index, view in enumerate(trajectories):
        ax = figure.add_subplot(1, len(trajectories), index + 1, projection="3d")
        for x, y, radius, height, _ in _check_obstacles(view.obstacles):
            _draw_cylinder(ax, x, y, radius, height)
        rim = np.linspace(0, 2 * np.pi, 90)
        ax.plot(view.arena_radius * np.cos(rim), view.arena_radius * np.sin(rim), 0.0,
                color="0.2", lw=0.8, label="arena boundary")
        paths = np.asarray(view.uav_trajectories, dtype=float)
        if paths.ndim != 3 or paths.shape[2] != 3:
            raise ValueError(f"uav_trajectories must be [U, T, 3], got {paths.shape}")
        named = [(f"uav{i}", f"UAV {i}", path) for i, path in enumerate(paths)]
        named.append(("target", "target", np.asarray(view.target_trajectory, dtype=float)))
        for key, label, path in named:
            colour = ENTITY_COLOURS.get(key, "0.2")
            ax.plot(path[:, 0], path[:, 1], path[:, 2], color=colour, lw=1.4, label=label)
            ax.scatter(*path[0], color=colour, marker="o", s=18)
            ax.scatter(*path[-1], color=colour, marker="x", s=24)
        limit = view.arena_radius * 1.05
        ax.set_xlim(-limit, limit)
        ax.set_ylim(-limit, limit)
        ax.set_zlim(0.0, view.arena_height)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(_panel_title(index, view.scenario))
        ax.set_box_aspect(None, zoom=0.82)  # room for the z label inside the panel
        ends = [Line2D([], [], ls="", marker="o", color="0.3", label="start"),
                Line2D([], [], ls="", marker="x", color="0.3", label="end")]
        ax.legend(handles=ax.get_legend_handles_labels()[0] + ends, fontsize=7, loc="upper left")
    return ReportFigure("figure8", caption, figure, (), ())


# --------------------------------------------------------------------------- writing


def write_figure(
    report_figure: ReportFigure, out_dir: str | Path, name: str | None = None, dpi: int = 150
) -> dict[str, Path]:
    """Write `<name>.png` and `<name>.pdf` into `out_dir`; returns the paths by suffix."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = name or report_figure.name
    paths = {suffix: out / f"{stem}.{suffix}" for suffix in ("png", "pdf")}
    report_figure.figure.savefig(paths["png"], dpi=dpi)
    # No creation date: a rebuild from an unchanged database leaves the PDF byte-identical.
    report_figure.figure.savefig(paths["pdf"], metadata={"CreationDate": None})
    return paths
