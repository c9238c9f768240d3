"""Result writes: idempotent upserts by natural key, lease checks, evaluation rows."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from dbfixtures import claim_one, tiny_grid
from sqlalchemy import select

from tasrp.contract import EvaluationRow, LeaseLost
from tasrp.platform.queue import enqueue_grid
from tasrp.platform.results import (
    missing_evaluations,
    row_counts,
    write_artifact,
    write_curves,
    write_evaluations,
)
from tasrp.store.schema import Artifact, Curve, Evaluation


def _round(scenario: str, index: int, success: float = 0.5, instances: int = 8) -> EvaluationRow:
    return EvaluationRow(
        scenario=scenario,
        round=index,
        instances=instances,
        success_rate=success,
        obstacle_crash_rate=0.25,
        boundary_crash_rate=0.125,
        inter_uav_collisions=1,
        time_to_first_capture=3.5,
        captured_share=0.2,
        mean_return=10.0,
        mean_cost=0.1,
        extras={"episodes_truncated": 4},
    )


@pytest.fixture
def lease(db):
    enqueue_grid(db, tiny_grid(seeds="[0]"))
    return claim_one(db, "w", lease_seconds=30)


def test_rewriting_curves_replaces_instead_of_duplicating(db, lease):
    write_curves(db, lease, [(384, "success_rate", 0.1), (384, "loss", 2.0)])
    write_curves(db, lease, [(384, "success_rate", 0.3), (768, "success_rate", 0.4)])
    with db.session(write=False) as session:
        rows = session.execute(
            select(Curve.env_step, Curve.metric, Curve.value).order_by(Curve.env_step, Curve.metric)
        ).all()
    assert [tuple(r) for r in rows] == [
        (384, "loss", 2.0),
        (384, "success_rate", 0.3),
        (768, "success_rate", 0.4),
    ]


def test_nan_curve_values_are_stored_as_null_and_repeats_keep_the_last(db, lease):
    rows = [(1, "loss", float("nan")), (2, "loss", 1.0), (2, "loss", np.float32(5))]
    write_curves(db, lease, rows)
    with db.session(write=False) as session:
        values = session.execute(select(Curve.value).order_by(Curve.env_step)).scalars().all()
    assert values == [None, 5.0]


def test_rewriting_evaluations_replaces_by_scenario_and_round(db, lease):
    write_evaluations(db, lease, [_round("gate", 0, 0.5), _round("gate", 1, 0.75)])
    write_evaluations(db, lease, [_round("gate", 1, 0.625), _round("random", 0, 1.0)])
    with db.session(write=False) as session:
        rows = session.execute(
            select(Evaluation.scenario, Evaluation.round, Evaluation.success_rate).order_by(
                Evaluation.scenario, Evaluation.round
            )
        ).all()
        extras = session.scalar(select(Evaluation.extras).limit(1))
    assert [tuple(r) for r in rows] == [("gate", 0, 0.5), ("gate", 1, 0.625), ("random", 0, 1.0)]
    assert extras == {"episodes_truncated": 4}
    assert row_counts(db, lease.run_id) == {"curves": 0, "evaluations": 3, "artifacts": 0}


def test_missing_evaluations_lists_the_protocol_cells_without_a_complete_row(db, lease):
    config = tiny_grid(seeds="[0]").cells[0].config  # 3 scenarios x 2 rounds x 8 instances
    assert len(missing_evaluations(db, lease.run_id, config)) == 6
    rows = [_round(s, r) for s in ("random", "blocking", "gate") for r in (0, 1)]
    rows[-1] = _round("gate", 1, instances=7)  # a partial round does not count
    write_evaluations(db, lease, rows)
    assert missing_evaluations(db, lease.run_id, config) == ["gate round 1"]
    write_evaluations(db, lease, [_round("gate", 1)])
    assert missing_evaluations(db, lease.run_id, config) == []


def test_artifacts_store_the_files_sha256_and_update_on_rewrite(db, lease, tmp_path):
    path = tmp_path / "policy.msgpack"
    path.write_bytes(b"first")
    write_artifact(db, lease, "policy", path)
    path.write_bytes(b"second version")
    write_artifact(db, lease, "policy", path)
    with db.session(write=False) as session:
        rows = session.execute(select(Artifact.kind, Artifact.path, Artifact.sha256,
                                      Artifact.size_bytes)).all()
    assert [tuple(r) for r in rows] == [
        ("policy", str(path.resolve()), hashlib.sha256(b"second version").hexdigest(), 14)
    ]


def test_writes_without_the_lease_are_refused(db, lease, tmp_path):
    from dataclasses import replace

    stolen = replace(lease, attempt=lease.attempt + 1)
    path = tmp_path / "f"
    path.write_bytes(b"x")
    for write in (
        lambda: write_curves(db, stolen, [(1, "loss", 1.0)]),
        lambda: write_evaluations(db, stolen, [_round("gate", 0)]),
        lambda: write_artifact(db, stolen, "policy", path),
    ):
        with pytest.raises(LeaseLost):
            write()
    assert row_counts(db, lease.run_id) == {"curves": 0, "evaluations": 0, "artifacts": 0}


def test_evaluation_rows_take_numpy_scalars_and_turn_nan_into_none():
    row = EvaluationRow(
        scenario="blocking",
        round=np.int64(3),
        instances=np.int32(512),
        success_rate=np.float32(0.75),
        obstacle_crash_rate=0.0,
        boundary_crash_rate=1.0,
        inter_uav_collisions=np.int64(0),
        time_to_first_capture=float("nan"),
        extras={"per_agent": [np.float64(0.5), np.nan], "n": np.int16(2)},
    )
    assert (type(row.round), type(row.instances), type(row.success_rate)) == (int, int, float)
    assert row.time_to_first_capture is None
    assert row.extras == {"per_agent": [0.5, None], "n": 2}


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("scenario", "mixed", "scenario"),
        ("round", -1, "round"),
        ("instances", 0, "instances"),
        ("success_rate", 1.5, "success_rate"),
        ("obstacle_crash_rate", math.nan, "obstacle_crash_rate"),
        ("inter_uav_collisions", 0.5, "inter_uav_collisions"),
        ("mean_return", math.inf, "mean_return"),
        ("extras", {"bad": object()}, "extras.bad"),
    ],
)
def test_evaluation_rows_reject_impossible_values(field, value, message):
    values = {
        "scenario": "gate", "round": 0, "instances": 8, "success_rate": 0.5,
        "obstacle_crash_rate": 0.0, "boundary_crash_rate": 0.0, "inter_uav_collisions": 0,
    }
    values[field] = value
    with pytest.raises(ValueError, match=message):
        EvaluationRow(**values)
