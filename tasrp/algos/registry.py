"""Algorithm name -> builder `(RunConfig) -> Algorithm`.

Names are those of `tasrp.config.ALGORITHM_NAMES`; a builder reads everything it needs from the
frozen RunConfig (Table 5 defaults), and the TASRP ablations differ only in config.tasrp's
flags, which `RunConfig` forces to follow the name.
"""

from __future__ import annotations

from collections.abc import Callable

from tasrp.algos.base import Algorithm
from tasrp.algos.happo import build_happo
from tasrp.algos.hatrpo import build_hatrpo
from tasrp.algos.macpo import build_macpo
from tasrp.algos.mappo import build_mappo
from tasrp.algos.tasrp import TasrpSwitches, build_tasrp
from tasrp.config import ABLATION_FLAGS, RunConfig

Builder = Callable[[RunConfig], Algorithm]

ALGORITHMS: dict[str, Builder] = {
    "mappo": build_mappo,
    "happo": build_happo,
    "hatrpo": build_hatrpo,
    "macpo": build_macpo,
    **{name: build_tasrp for name in ABLATION_FLAGS},
}


def build_algorithm(config: RunConfig, switches: TasrpSwitches | None = None) -> Algorithm:
    """The Algorithm for config.algorithm; KeyError naming the registered ones if missing.

    `switches`: for the TASRP family, the ablation switches as (traced) 0/1 values of a run
    batch's member (default: config.tasrp's flags); the other algorithms have none.
    """
    if config.algorithm in ABLATION_FLAGS and switches is not None:
        return build_tasrp(config, switches)
    try:
        builder = ALGORITHMS[config.algorithm]
    except KeyError:
        raise KeyError(
            f"algorithm {config.algorithm!r} has no implementation yet; "
            f"registered: {sorted(ALGORITHMS)}"
        ) from None
    return builder(config)
