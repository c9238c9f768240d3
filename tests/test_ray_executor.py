"""The Ray executor in local mode (issue 8) through the real `tasrp run --executor ray`.

Ray starts a local cluster on this machine (no GPU: its tasks ask for none); each task is
a worker that claims exactly its run through the queue, so the database stays the one
source of truth and no run is trained twice.
"""

from __future__ import annotations

import json

import pytest
from entrypoint import SMOKE_GRID, TASRP, run_tasrp
from sqlalchemy import select

from tasrp.store.database import open_database
from tasrp.store.schema import Evaluation, Run

pytest.importorskip("ray", reason="`make test` installs it: pip install -e '.[dev,ray]'")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not TASRP.exists(), reason="run `make test` (it builds .venv)"),
]


def test_a_grid_runs_as_one_ray_task_per_run(smoke_run, tmp_path):
    # The smoke grid cut to two seeds of its cheaper algorithm, evaluated in one scenario:
    # two tasks at once, few programs to compile. Asking for `smoke_run` puts this test
    # after the smoke grid on its pytest-xdist worker: the grid's MAPPO programs are then in
    # `make test`'s compile cache and the two tasks load them instead of both compiling them.
    grid = SMOKE_GRID.read_text()
    for old, new in (("algorithm: [mappo, tasrp]", "algorithm: [mappo]"),
                     ("seed: [0]", "seed: [0, 1]"),
                     ("scenarios: [random, blocking, gate]", "scenarios: [random]")):
        assert old in grid, f"experiments/smoke.yaml no longer says {old!r}"
        grid = grid.replace(old, new)
    (tmp_path / "smoke.yaml").write_text(grid)
    done = run_tasrp(
        "run", "smoke.yaml", "--db", "r.db", "--checkpoints", "ck", "--executor", "ray",
        "--json", cwd=tmp_path, timeout=540, extra_env={"RAY_ADDRESS": ""},  # a local cluster
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads(done.stdout)["counts"] == {"queued": 0, "running": 0, "done": 2, "failed": 0}
    db = open_database(tmp_path / "r.db", must_exist=True)
    with db.session(write=False) as session:
        runs = session.scalars(select(Run).order_by(Run.id)).all()
        rounds = session.scalars(select(Evaluation.run_id)).all()
    db.close()
    assert [(r.seed, r.status, r.attempts) for r in runs] == [
        (0, "done", 1), (1, "done", 1)  # each claimed once
    ]
    # each by the task made for it (tasrp.platform.executors.run_with_ray names them)
    assert [r.worker_id.split("-")[1] for r in runs] == [f"run{r.id}" for r in runs]
    assert sorted(set(rounds)) == [r.id for r in runs] and len(rounds) == 2 * 1 * 2
