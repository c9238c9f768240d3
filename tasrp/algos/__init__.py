"""Training algorithms on one shared core (SPEC §4).

`ALGORITHMS` maps each algorithm name to its builder `(RunConfig) -> Algorithm`; see
`tasrp.algos.base` for the record and `docs/training.md` for the design.
"""

from tasrp.algos.base import Algorithm, Batch, LearnerState, PolicyOutput
from tasrp.algos.registry import ALGORITHMS, build_algorithm

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "Batch",
    "LearnerState",
    "PolicyOutput",
    "build_algorithm",
]
