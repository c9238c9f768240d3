"""`execute_batch` on real tiny training runs, with a JobContext that records every call. A
batch of one: curves, checkpoint, evaluation rows and artifacts, monotone progress, a stop
after the first chunk resumed to the same final state, a finished run re-executed without
training, each scenario recorded before the next is evaluated (a lease lost there ends the
evaluation). Larger batches: members equal to the runs alone (a noisy member evaluated with
its own noise), each scenario recorded for every member before the next, a stopped and
resumed batch equal to the uninterrupted one, a partner at another iteration released
untouched, a diverging member failing alone."""

import tasrp  # noqa: F401  (before jax: sets the CPU XLA flag)

# isort: split
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np
import pytest
from entrypoint import SMOKE_GRID
from evaluation_rows import assert_rows_close

from tasrp.config import batch_config, make_run_config
from tasrp.contract import EvaluationRow, JobContext, JobStopped, LeaseLost
from tasrp.platform.grid import expand, load_grid
from tasrp.training.evaluate import ScenarioEvaluator, evaluate_checkpoint, evaluate_policy_file
from tasrp.training.job import (
    CHECKPOINT_NAME,
    ENVS_NAME,
    POLICY_NAME,
    Throughput,
    _cached_trainer,
    batch_trainer,
    chunk_iterations,
    execute_batch,
    save_member,
)
from tasrp.training.train import load_checkpoint
from tasrp.trajectory import load_trajectory

# The smoke grid's MAPPO run: its training and evaluation programs are in the suite's
# compile cache once the smoke grid has run, and the module runs after it (`usefixtures`
# puts it on the smoke grid's xdist worker), so it loads them instead of compiling.
SMOKE_SPEC = load_grid(SMOKE_GRID).spec
pytestmark = pytest.mark.usefixtures("smoke_run")


def tiny_config(seed=3, noise="clean", **train):
    """The smoke grid's MAPPO cell at `seed` and `noise`, with `train` overrides."""
    axes = {"algorithm": ["mappo"], "seed": [seed], "noise": [noise]}
    spec = SMOKE_SPEC.model_copy(update={
        "base": SMOKE_SPEC.base.model_copy(update={"train": {**SMOKE_SPEC.base.train, **train}}),
        "grid": SMOKE_SPEC.grid.model_copy(update=axes),
    })
    (cell,) = expand(spec)
    return cell.config


CONFIG = tiny_config()
STEPS_PER_ITERATION = CONFIG.train.steps_per_iteration  # 16 envs x 24 = 384
ITERATIONS = CONFIG.train.num_iterations  # 3, one a chunk (the curve cadence)
SCENARIOS = CONFIG.eval.scenarios
ROUNDS, INSTANCES = CONFIG.eval.rounds, CONFIG.eval.instances
assert ITERATIONS == 3 and chunk_iterations(CONFIG) == 1, "the tests follow 3 chunks of 1"
FIRST, SECOND, LAST = STEPS_PER_ITERATION, 2 * STEPS_PER_ITERATION, 3 * STEPS_PER_ITERATION


def execute_run(config, ctx) -> None:
    """A single run: `execute_batch` of one, its outcome raised."""
    [outcome] = execute_batch([config], [ctx])
    if outcome is not None:
        raise outcome


@dataclass
class RecordingContext:
    """A JobContext keeping every call in memory; should_stop is true from call `stop_at`."""

    checkpoint_dir: Path
    stop_at: int | None = None
    calls: list[str] = field(default_factory=list)
    curves: list[tuple[int, str, float]] = field(default_factory=list)
    progress: list[tuple[int, int, float]] = field(default_factory=list)
    evaluations: list[EvaluationRow] = field(default_factory=list)
    artifacts: list[tuple[str, Path]] = field(default_factory=list)
    stop_checks: int = 0

    def heartbeat(self) -> None:
        self.calls.append("heartbeat")

    def report_progress(self, env_step: int, total_env_steps: int, steps_per_second: float):
        self.calls.append("progress")
        self.progress.append((env_step, total_env_steps, steps_per_second))

    def write_curves(self, rows):
        self.calls.append("curves")
        self.curves.extend(rows)

    def write_evaluations(self, rows):
        self.calls.append("evaluations")
        self.evaluations.extend(rows)

    def write_artifact(self, kind: str, path: Path) -> None:
        self.calls.append("artifact")
        assert Path(path).is_file()
        self.artifacts.append((kind, Path(path)))

    def should_stop(self) -> bool:
        self.stop_checks += 1
        return self.stop_at is not None and self.stop_checks >= self.stop_at


def final_state(directory: Path):
    return load_checkpoint(
        directory / CHECKPOINT_NAME, batch_trainer(CONFIG).checkpoint_templates()[0]
    )


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    ctx = RecordingContext(tmp_path_factory.mktemp("uninterrupted"))
    execute_run(CONFIG, ctx)
    return ctx


@pytest.fixture(scope="module")
def stopped_and_resumed(tmp_path_factory):
    directory = tmp_path_factory.mktemp("resumed")
    stopped = RecordingContext(directory, stop_at=1)
    with pytest.raises(JobStopped):
        execute_run(CONFIG, stopped)
    after_stop = final_state(directory)
    resumed = RecordingContext(directory)
    execute_run(CONFIG, resumed)
    return stopped, after_stop, resumed


def test_recorder_satisfies_the_job_contract(tmp_path):
    assert isinstance(RecordingContext(tmp_path), JobContext)


def test_chunk_size_follows_the_curve_cadence_or_the_config():
    assert chunk_iterations(CONFIG) == 1
    assert chunk_iterations(tiny_config(curve_every_env_steps=2 * STEPS_PER_ITERATION)) == 2
    assert chunk_iterations(tiny_config(iterations_per_chunk=2)) == 2
    assert chunk_iterations(tiny_config(iterations_per_chunk=50)) == ITERATIONS
    assert chunk_iterations(tiny_config(curve_every_env_steps=1)) == 1
    # Paper sizes: 1,048,576 / (1024 x 24) = 42.7 -> 43 iterations a chunk.
    assert chunk_iterations(make_run_config("tasrp")) == 43


def test_throughput_leaves_out_compiling_chunks():
    rate = Throughput()
    rate.add(100, 10.0, compiled=True)
    assert rate.steps_per_second == 10.0
    rate.add(100, 1.0, compiled=False)
    rate.add(300, 1.0, compiled=False)
    assert rate.steps_per_second == 200.0


def test_run_writes_curves_checkpoint_evaluations_and_artifacts(uninterrupted):
    ctx = uninterrupted
    names = {metric for _, metric, _ in ctx.curves}
    assert names >= {"episodes_finished", "episode_cost", "lambda_c"}
    assert sorted({step for step, _, _ in ctx.curves}) == [FIRST, SECOND, LAST]  # one a chunk
    state = final_state(ctx.checkpoint_dir)
    assert int(state.iteration) == ITERATIONS
    assert [(r.scenario, r.round) for r in ctx.evaluations] == [
        (s, r) for s in SCENARIOS for r in range(ROUNDS)
    ]
    assert all(r.instances == INSTANCES for r in ctx.evaluations)
    kinds = sorted(kind for kind, _ in ctx.artifacts)
    assert kinds == ["checkpoint", "policy"] + ["trajectory"] * len(SCENARIOS)
    for kind, path in ctx.artifacts:
        if kind == "trajectory":
            trajectory = load_trajectory(path)
            assert path.name == f"trajectory-{trajectory.scenario}.npz"
            assert trajectory.uav_pos.shape[1:] == (2, 3)
        elif kind == "policy":
            assert path == ctx.checkpoint_dir / POLICY_NAME
            # the final state's policy: it re-evaluates to the recorded rows
            assert evaluate_policy_file(CONFIG, path).rows == ctx.evaluations
        else:
            assert path == ctx.checkpoint_dir / CHECKPOINT_NAME
    assert ctx.calls[-2:] == ["evaluations", "heartbeat"]


def test_progress_is_monotone_and_ends_at_the_budget(uninterrupted):
    steps = [p[0] for p in uninterrupted.progress]
    assert steps == [FIRST, SECOND, LAST]
    assert all(total == LAST for _, total, _ in uninterrupted.progress)
    assert all(rate > 0 for _, _, rate in uninterrupted.progress)


def test_stopped_and_resumed_run_equals_the_uninterrupted_one(uninterrupted, stopped_and_resumed):
    stopped, after_stop, resumed = stopped_and_resumed
    assert int(after_stop.iteration) == 1  # stopped after the first chunk, checkpoint saved
    assert stopped.evaluations == [] and stopped.progress == [(FIRST, LAST, stopped.progress[0][2])]
    assert [p[0] for p in resumed.progress] == [SECOND, LAST]  # continued, did not start over
    a = jax.tree_util.tree_leaves(final_state(uninterrupted.checkpoint_dir))
    b = jax.tree_util.tree_leaves(final_state(resumed.checkpoint_dir))
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert stopped.curves + resumed.curves == uninterrupted.curves
    assert resumed.evaluations == uninterrupted.evaluations


def test_a_run_resumed_without_its_env_state_resets_its_envs_and_completes(
    uninterrupted, stopped_and_resumed, tmp_path
):
    """A slice boundary (scripts/device_state.py drops envs.msgpack): the resumed run goes
    on from its iteration with fresh envs; its loop keys are the uninterrupted run's."""
    stopped = RecordingContext(tmp_path, stop_at=1)
    with pytest.raises(JobStopped):
        execute_run(CONFIG, stopped)
    assert (tmp_path / ENVS_NAME).is_file()  # saved beside the rest while training
    (tmp_path / ENVS_NAME).unlink()
    resumed = RecordingContext(tmp_path)
    execute_run(CONFIG, resumed)
    assert [p[0] for p in resumed.progress] == [SECOND, LAST]  # went on, did not start over
    assert stopped.curves + resumed.curves != uninterrupted.curves  # other episodes after the cut
    final, whole = final_state(tmp_path), final_state(uninterrupted.checkpoint_dir)
    assert int(final.iteration) == ITERATIONS
    np.testing.assert_array_equal(np.asarray(final.key), np.asarray(whole.key))
    assert len(resumed.evaluations) == len(uninterrupted.evaluations)
    # training complete: the env state is not kept (here, nor in the exactly resumed run)
    assert not (tmp_path / ENVS_NAME).exists()
    assert not (stopped_and_resumed[2].checkpoint_dir / ENVS_NAME).exists()


def test_evaluating_the_saved_checkpoint_again_gives_the_same_rows(uninterrupted):
    again = evaluate_checkpoint(CONFIG, uninterrupted.checkpoint_dir / CHECKPOINT_NAME)
    assert again.rows == uninterrupted.evaluations


def test_finished_run_executed_again_only_evaluates(uninterrupted):
    ctx = RecordingContext(uninterrupted.checkpoint_dir)
    execute_run(CONFIG, ctx)
    assert ctx.curves == [] and ctx.progress == []
    assert ctx.evaluations == uninterrupted.evaluations


@dataclass
class OrderContext(RecordingContext):
    """A RecordingContext that notes in `events` (shared with `note_evaluations`) each
    scenario whose rows it is given; its `lose_at`-th write of rows raises LeaseLost."""

    events: list[tuple[str, ...]] = field(default_factory=list)
    name: str = ""
    lose_at: int | None = None

    def write_evaluations(self, rows):
        writes = self.calls.count("evaluations") + 1
        if writes == self.lose_at:
            raise LeaseLost("taken away mid-evaluation")
        super().write_evaluations(rows)
        scenarios = dict.fromkeys(row.scenario for row in rows)  # in order, once each
        self.events.extend(("written", self.name, scenario) for scenario in scenarios)


def note_evaluations(monkeypatch, events: list[tuple[str, ...]]) -> None:
    """Note ("evaluating", scenario) in `events` as each scenario's evaluation starts (its
    initial states)."""
    initial_states = ScenarioEvaluator.initial_states

    def noted(self, scenario, noise_stds=None):
        events.append(("evaluating", scenario))
        return initial_states(self, scenario, noise_stds)

    monkeypatch.setattr(ScenarioEvaluator, "initial_states", noted)


def test_each_scenario_is_recorded_before_the_next_is_evaluated(uninterrupted, monkeypatch):
    events: list[tuple[str, ...]] = []
    note_evaluations(monkeypatch, events)
    ctx = OrderContext(uninterrupted.checkpoint_dir, events=events, name="run")
    execute_run(CONFIG, ctx)  # trained already: evaluates only
    assert events == [e for s in SCENARIOS for e in (("evaluating", s), ("written", "run", s))]
    # checkpoint and policy first; then per scenario its trajectory, rows and a heartbeat
    assert ctx.calls == ["artifact"] * 2 + ["artifact", "evaluations", "heartbeat"] * 3
    assert ctx.evaluations == uninterrupted.evaluations


def test_a_lease_lost_mid_evaluation_ends_it_before_the_next_scenario(
    uninterrupted, monkeypatch
):
    events: list[tuple[str, ...]] = []
    note_evaluations(monkeypatch, events)
    ctx = OrderContext(uninterrupted.checkpoint_dir, events=events, name="run", lose_at=2)
    [outcome] = execute_batch([CONFIG], [ctx])
    assert isinstance(outcome, LeaseLost)
    first, second, _ = SCENARIOS
    # lost writing the second scenario: nobody is left to evaluate the third for
    assert events == [("evaluating", first), ("written", "run", first), ("evaluating", second)]
    assert ctx.evaluations == [r for r in uninterrupted.evaluations if r.scenario == first]


def test_another_seed_reuses_the_compiled_trainer_and_trains_differently(
    stopped_and_resumed, tmp_path
):
    other = dataclasses.replace(CONFIG, seed=4)
    assert batch_trainer(other) is batch_trainer(CONFIG)
    ctx = RecordingContext(tmp_path, stop_at=1)
    with pytest.raises(JobStopped):
        execute_run(other, ctx)
    mine = final_state(tmp_path)
    seed3 = stopped_and_resumed[1]  # seed 3 after the same iteration
    assert int(mine.iteration) == int(seed3.iteration) == 1
    pairs = zip(jax.tree_util.tree_leaves(mine.learner.actor_params),
                jax.tree_util.tree_leaves(seed3.learner.actor_params), strict=True)
    assert not all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in pairs)


# Batches of several runs in one vmapped program.

SEEDS = (3, 4)
GROUP_CONFIGS = [tiny_config(seed=seed) for seed in SEEDS]


def leaves(state):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(state)]


def curve_values(ctx):
    return {(step, metric): value for step, metric, value in ctx.curves}


@pytest.fixture(scope="module")
def seed4_alone(tmp_path_factory):
    ctx = RecordingContext(tmp_path_factory.mktemp("seed4-alone"))
    execute_run(GROUP_CONFIGS[1], ctx)
    return ctx


@pytest.fixture(scope="module")
def group(tmp_path_factory):
    contexts = [RecordingContext(tmp_path_factory.mktemp(f"group-{s}")) for s in SEEDS]
    assert execute_batch(GROUP_CONFIGS, contexts) == [None, None]
    return contexts


@pytest.fixture(scope="module")
def group_stopped_and_resumed(tmp_path_factory):
    directories = [tmp_path_factory.mktemp(f"group-resumed-{s}") for s in SEEDS]
    stopped = [RecordingContext(directories[0], stop_at=1), RecordingContext(directories[1])]
    outcomes = execute_batch(GROUP_CONFIGS, stopped)
    assert [type(o) for o in outcomes] == [JobStopped, JobStopped]
    after_stop = [final_state(d) for d in directories]
    resumed = [RecordingContext(d) for d in directories]
    assert execute_batch(GROUP_CONFIGS, resumed) == [None, None]
    return stopped, after_stop, resumed


def test_a_batch_trains_each_member_as_it_would_train_alone(
    group, uninterrupted, seed4_alone
):
    for member, alone in zip(group, (uninterrupted, seed4_alone), strict=True):
        got, want = leaves(final_state(member.checkpoint_dir)), leaves(
            final_state(alone.checkpoint_dir)
        )
        assert len(got) == len(want)
        # Batched matmuls may sum in another order; over the smoke run's 24 updates the
        # parameters drift apart by up to ~2e-4 relative (seeds 3 and 4 differ by O(1)).
        for x, y in zip(got, want, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-3, atol=1e-5)
        mine, theirs = curve_values(member), curve_values(alone)
        assert sorted(mine) == sorted(theirs) and {s for s, _ in mine} == {FIRST, SECOND, LAST}
        for key, value in theirs.items():
            assert mine[key] == pytest.approx(value, rel=1e-3, abs=1e-5, nan_ok=True), key
        assert [p[:2] for p in member.progress] == [(FIRST, LAST), (SECOND, LAST), (LAST, LAST)]
        assert [(r.scenario, r.round) for r in member.evaluations] == [
            (r.scenario, r.round) for r in alone.evaluations
        ]
        kinds = sorted(kind for kind, _ in member.artifacts)
        assert kinds == ["checkpoint", "policy"] + ["trajectory"] * len(SCENARIOS)
        assert all(path.parent == member.checkpoint_dir for _, path in member.artifacts)
    assert (1, 2) in _cached_trainer(batch_config(CONFIG)).sizes_run  # the batch of two
    seed3, seed4 = (leaves(final_state(m.checkpoint_dir)) for m in group)
    assert not all(np.array_equal(x, y) for x, y in zip(seed3, seed4, strict=True))


def test_a_batch_records_each_scenario_of_every_member_before_the_next(group, monkeypatch):
    events: list[tuple[str, ...]] = []
    note_evaluations(monkeypatch, events)
    again = [
        OrderContext(member.checkpoint_dir, events=events, name=str(seed))
        for member, seed in zip(group, SEEDS, strict=True)
    ]
    assert execute_batch(GROUP_CONFIGS, again) == [None, None]  # trained: evaluates only
    assert events == [
        e for s in SCENARIOS for e in (("evaluating", s), ("written", "3", s), ("written", "4", s))
    ]
    for member, first in zip(again, group, strict=True):
        assert member.evaluations == first.evaluations  # the group program, as before


def test_a_stopped_and_resumed_batch_equals_the_uninterrupted_batch(
    group, group_stopped_and_resumed
):
    stopped, after_stop, resumed = group_stopped_and_resumed
    assert [int(s.iteration) for s in after_stop] == [1, 1]  # both saved after chunk 1
    assert all(ctx.evaluations == [] for ctx in stopped)
    assert [[p[0] for p in ctx.progress] for ctx in stopped] == [[FIRST], [FIRST]]
    assert [[p[0] for p in ctx.progress] for ctx in resumed] == [[SECOND, LAST]] * 2
    for whole, first, second in zip(group, stopped, resumed, strict=True):
        for x, y in zip(leaves(final_state(whole.checkpoint_dir)),
                        leaves(final_state(second.checkpoint_dir)), strict=True):
            np.testing.assert_array_equal(x, y)
        assert first.curves + second.curves == whole.curves
        assert second.evaluations == whole.evaluations


def test_a_partner_at_another_iteration_is_released_untouched(
    group_stopped_and_resumed, uninterrupted, tmp_path
):
    from tasrp.training.train import save_checkpoint

    lead = RecordingContext(tmp_path / "lead")
    partner = RecordingContext(tmp_path / "partner")
    partner.checkpoint_dir.mkdir()
    lead.checkpoint_dir.mkdir()
    saved = partner.checkpoint_dir / CHECKPOINT_NAME
    save_checkpoint(saved, group_stopped_and_resumed[1][1])  # seed 4 at iteration 1
    before = saved.read_bytes()
    reports = []
    outcomes = execute_batch(
        GROUP_CONFIGS, [lead, partner],
        on_outcome=lambda i, outcome: reports.append((i, outcome, len(lead.calls))),
    )
    assert outcomes[0] is None
    assert isinstance(outcomes[1], JobStopped) and "iteration 1" in str(outcomes[1])
    assert reports[0] == (1, outcomes[1], 0)  # given back before the lead trained
    assert reports[1][:2] == (0, None) and len(reports) == 2
    assert partner.calls == [] and saved.read_bytes() == before
    # the lead trained alone: the single-run program, bit for bit
    for x, y in zip(leaves(final_state(lead.checkpoint_dir)),
                    leaves(final_state(uninterrupted.checkpoint_dir)), strict=True):
        np.testing.assert_array_equal(x, y)
    assert lead.curves == uninterrupted.curves and lead.evaluations == uninterrupted.evaluations


def test_a_diverging_member_fails_alone_and_the_others_are_released_saved(tmp_path):
    from tasrp.training.train import TrainingDivergedError, checkpoint_parts

    trainer = batch_trainer(CONFIG)

    def initial(config):
        [state] = trainer.member_states(trainer.init_batch([config]))
        return state

    contexts = [RecordingContext(tmp_path / str(s)) for s in SEEDS]
    for ctx in contexts:
        ctx.checkpoint_dir.mkdir()
    good = initial(GROUP_CONFIGS[1])
    bad = good.replace(
        learner=good.learner.replace(
            actor_params=jax.tree_util.tree_map(lambda x: x * np.nan, good.learner.actor_params)
        )
    )
    save_member(contexts[1].checkpoint_dir, bad)  # iteration 0, NaN
    outcomes = execute_batch(GROUP_CONFIGS, contexts)
    assert isinstance(outcomes[1], TrainingDivergedError) and outcomes[1].seed_index == 1
    assert isinstance(outcomes[0], JobStopped) and "mappo clean seed 4" in str(outcomes[0])
    kept = final_state(contexts[0].checkpoint_dir)  # seed 3's last good state, saved
    assert int(kept.iteration) == 0
    last_good = checkpoint_parts(initial(GROUP_CONFIGS[0]))[0]  # as a checkpoint keeps it
    for x, y in zip(leaves(kept), leaves(last_good), strict=True):
        np.testing.assert_array_equal(x, y)
    assert all(ctx.curves == [] and ctx.evaluations == [] for ctx in contexts)


def test_a_batch_of_different_batch_keys_is_refused(tmp_path):
    other = tiny_config(seed=4, learning_rate=1e-3)
    outcomes = execute_batch([CONFIG, other], [RecordingContext(tmp_path)] * 2)
    assert all(isinstance(o, ValueError) for o in outcomes)


def test_a_noisy_member_trains_as_the_noisy_run_alone_and_is_evaluated_noisy(
    uninterrupted, tmp_path
):
    """A clean and a noisy run of one cell share a batch; each member is evaluated with its
    own observation noise."""
    noisy = tiny_config(noise="noisy")
    alone = RecordingContext(tmp_path / "alone")
    execute_run(noisy, alone)
    contexts = [RecordingContext(tmp_path / name) for name in ("clean", "noisy")]
    assert execute_batch([CONFIG, noisy], contexts) == [None, None]
    for member, single in zip(contexts, (uninterrupted, alone), strict=True):
        for x, y in zip(leaves(final_state(member.checkpoint_dir)),
                        leaves(final_state(single.checkpoint_dir)), strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-3, atol=1e-5)
    saved = contexts[1].checkpoint_dir / CHECKPOINT_NAME
    # Evaluated with the clean member in one program: equal up to the batch's rounding.
    assert_rows_close(contexts[1].evaluations, evaluate_checkpoint(noisy, saved).rows, "noisy")
    assert contexts[1].evaluations != evaluate_checkpoint(CONFIG, saved).rows  # seen clean
