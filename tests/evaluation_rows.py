"""Evaluation rows compared across programs of different batch sizes."""

import dataclasses
from collections.abc import Sequence

import pytest

from tasrp.contract import EvaluationRow


def assert_rows_close(got: Sequence[EvaluationRow], want: Sequence[EvaluationRow], what: str):
    """Equal evaluation rows, the mean return and cost to float tolerance: a batch's
    matmuls sum in another order than a batch of one's, and a few steps of the quadrotor
    dynamics carry that rounding into the returns (1e-5 relative on this CPU)."""
    assert len(got) == len(want), what
    for mine, theirs in zip(got, want, strict=True):
        mine, theirs = dataclasses.asdict(mine), dataclasses.asdict(theirs)
        for name in ("mean_return", "mean_cost"):
            assert mine.pop(name) == pytest.approx(theirs.pop(name), rel=1e-4, abs=1e-6), what
        assert mine == theirs, what
