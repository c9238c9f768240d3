"""Typed, frozen run configuration; its canonical JSON is hashed into the run's identity.

Pure Python (no jax import) so that grid specs can be validated and queued quickly.
Defaults are the paper's Table 5 values (SPEC §4).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from tasrp.env.params import NOISE_MODES, SCENARIOS, TEAM_PROGRESS_MEASURES, EnvParams

ALGORITHM_NAMES = (
    "mappo",
    "happo",
    "hatrpo",
    "macpo",
    "tasrp",
    "tasrp-no-teacher",
    "tasrp-no-gate",
    "tasrp-no-residual",
    "tasrp-no-cost",
    "tasrp-no-gate-no-cost",
)
VALIDATION_SCENARIOS = ("random", "blocking", "gate")
# Evaluation protocols (docs/evaluation.md "Protocols"): the paper tables use `test` only,
# every shared setting is chosen on `validation`, whose episodes come from another stream.
TEST_PROTOCOL, VALIDATION_PROTOCOL = "test", "validation"
EVAL_PROTOCOLS = (TEST_PROTOCOL, VALIDATION_PROTOCOL)
COMPUTE_DTYPES = ("float32", "bfloat16")  # train.compute_dtype
# train.lr_schedule: Table 5's fixed rate, or skrl's KLAdaptiveLR as IsaacLab's skrl agent
# configs use it (docs/training.md "A KL-adaptive learning rate").
LR_SCHEDULES = ("fixed", "kl_adaptive")
_CONFIG_HASH = re.compile(r"[0-9a-f]{64}")


class ConfigError(ValueError):
    """A configuration value is unknown, mistyped or out of range.

    `key` is the dotted path of the offending field, `value` what was given and
    `allowed` a human-readable description of what is accepted.
    """

    def __init__(self, key: str, value: Any, allowed: str) -> None:
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}: {value!r} is not allowed; expected {allowed}")


@dataclass(frozen=True)
class TrainConfig:
    """Shared training hyper-parameters (Table 5); identical for every algorithm."""

    num_envs: int = 1024
    rollout_length: int = 24  # H
    num_minibatches: int = 8
    update_epochs: int = 4  # K
    total_env_steps: int = 409_600_000  # environment transitions: 400,000 steps x 1024 envs
    learning_rate: float = 2e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    entropy_coef: float = 0.0  # beta_H of Eq. 36: skrl PPO's entropy_loss_scale
    value_coef: float = 1.0  # eta_r (and eta_c) of Eq. 35: skrl PPO's value_loss_scale
    max_grad_norm: float = 0.5
    hidden_sizes: tuple[int, ...] = (256, 256)
    init_log_std: float = -0.7
    normalize_observations: bool = True
    normalize_values: bool = True
    curve_every_env_steps: int = 1_048_576  # training-curve cadence
    iterations_per_chunk: int = 0  # 0: chosen by the worker from the budget
    # Clamp of every actor's log-std (skrl GaussianMixin clip_log_std; docs/training.md).
    min_log_std: float = -20.0
    max_log_std: float = -0.1  # std <= e^-0.1 = 0.905 < 1, the half-width of the action range
    # The actor shared by both agents (MAPPO, the TASRP family) also reads the agent's one-hot
    # id, so that the two can act differently in the same situation (docs/training.md).
    actor_agent_id: bool = True
    # The dtype of the hidden layers' matmuls and activations; parameters, output heads,
    # losses and the optimiser stay float32 (docs/training.md "Precision").
    compute_dtype: str = "float32"
    # Table 5's rate held fixed, or adapted after each epoch to the epoch's mean KL (skrl's
    # KLAdaptiveLR: / 1.5 above 2 kl_threshold, x 1.5 below kl_threshold / 2, in [1e-6, 1e-2]).
    lr_schedule: str = "fixed"
    kl_threshold: float = 0.016  # IsaacLab's skrl PPO and MAPPO agent configs

    @property
    def steps_per_iteration(self) -> int:
        return self.num_envs * self.rollout_length

    @property
    def num_iterations(self) -> int:
        return max(1, self.total_env_steps // self.steps_per_iteration)


@dataclass(frozen=True)
class TasrpConfig:
    """TASRP's structure (sections 4.2-4.5, Table 5) and the ablation flags of Table 10."""

    residual_max: float = 0.22  # delta_max, Eq. 19
    alpha_max: float = 1.0  # Eq. 24
    obstacle_influence: float = 1.4  # d_inf^obs, Eq. 23
    boundary_influence: float = 0.35  # m_inf^bnd, Eq. 23
    risk_exponent: float = 1.4  # gamma_r, Eq. 23
    teacher_influence: float = 1.6  # d_inf^tea, Eq. 26
    teacher_max: float = 0.22  # |delta_tea| bound, Eq. 28
    blocking_weight: float = 1.0  # eta_b, Eq. 26 (the paper gives no value)
    aux_weight: float = 0.30  # lambda_aux, Eq. 29
    blocking_reward_gain: float = 0.35  # lambda_blk, Eq. 38
    progress_reward_gain: float = 0.20  # lambda_prog, Eq. 38
    blocking_threshold: float = 0.1  # tau_blk, Eq. 38 (the paper gives no value)
    cost_budget: float = 0.25  # C, Eq. 37
    lagrange_lr: float = 0.05  # beta, Eq. 37
    lagrange_max: float = 10.0
    lagrange_init: float = 0.0
    # Ablation switches (SPEC §4).
    use_teacher: bool = True
    use_explicit_risk: bool = True
    use_residual: bool = True
    use_cost: bool = True


@dataclass(frozen=True)
class TrustRegionConfig:
    """HATRPO / MACPO step parameters (SPEC §4)."""

    max_kl: float = 0.01
    cg_iterations: int = 10
    cg_damping: float = 0.1
    line_search_steps: int = 10
    line_search_decay: float = 0.8
    cost_budget: float = 0.25  # MACPO: budget on EpCost, the batch's mean episode cost


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation protocol (section 5.2, SPEC §6)."""

    scenarios: tuple[str, ...] = VALIDATION_SCENARIOS
    rounds: int = 10
    instances: int = 512
    seed: int = 2026_1214  # no training run uses this stream
    protocol: str = TEST_PROTOCOL  # validation: episodes disjoint from the test ones


ABLATION_FLAGS: dict[str, dict[str, bool]] = {
    "tasrp": {},
    "tasrp-no-teacher": {"use_teacher": False},
    "tasrp-no-gate": {"use_explicit_risk": False},
    "tasrp-no-residual": {"use_residual": False, "use_teacher": False},
    "tasrp-no-cost": {"use_cost": False},
    "tasrp-no-gate-no-cost": {"use_explicit_risk": False, "use_cost": False},
}
# kl_adaptive is built for the algorithms whose epochs are `ppo.ppo_update`'s.
KL_ADAPTIVE_ALGORITHMS = ("mappo", *ABLATION_FLAGS)


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines one run: its canonical JSON hash is the run identity."""

    algorithm: str = "tasrp"
    seed: int = 0
    env: EnvParams = field(default_factory=EnvParams)
    train: TrainConfig = field(default_factory=TrainConfig)
    tasrp: TasrpConfig = field(default_factory=TasrpConfig)
    trust_region: TrustRegionConfig = field(default_factory=TrustRegionConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHM_NAMES:
            raise ConfigError("algorithm", self.algorithm, f"one of {list(ALGORITHM_NAMES)}")
        expected = {**dataclasses.asdict(TasrpConfig()), **ABLATION_FLAGS.get(self.algorithm, {})}
        if self.algorithm in ABLATION_FLAGS:
            for flag in ("use_teacher", "use_explicit_risk", "use_residual", "use_cost"):
                if getattr(self.tasrp, flag) != expected[flag]:
                    raise ConfigError(
                        f"tasrp.{flag}",
                        getattr(self.tasrp, flag),
                        f"{expected[flag]} for {self.algorithm!r} (flags follow the name)",
                    )

    @property
    def scenario(self) -> str:
        return self.env.scenario

    @property
    def noise(self) -> str:
        return self.env.noise

    def to_dict(self) -> dict[str, Any]:
        """Every field, less those of FIELDS_OMITTED_AT_DEFAULT at their default."""
        data = _jsonable(dataclasses.asdict(self))
        for (section, name), default in FIELDS_OMITTED_AT_DEFAULT.items():
            if data[section][name] == default:
                del data[section][name]
        return data

    def canonical_json(self) -> str:
        return _canonical(self.to_dict())

    def config_hash(self) -> str:
        """sha256 of the canonical JSON: the run's identity in the database."""
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()


def is_config_hash(value: object) -> bool:
    """Whether `value` has the form of `RunConfig.config_hash()` (64 lowercase hex digits): the
    only form allowed to name a folder (a checkpoint or artifact folder is `<root>/<hash>`)."""
    return isinstance(value, str) and _CONFIG_HASH.fullmatch(value) is not None


# Fields a compiled training program takes as traced values (docs/training.md "Run batches"):
# configs that differ only in these (and in the evaluation settings) train as one batch.
TRACED_ENV_FIELDS = (
    "noise",
    "noise_position_std",
    "noise_velocity_std",
    "noise_angvel_std",
    "noise_boundary_std",
)
TASRP_SWITCHES = ("use_teacher", "use_explicit_risk", "use_residual", "use_cost")


def untraced_env(env: EnvParams) -> EnvParams:
    """`env` with its traced fields (`TRACED_ENV_FIELDS`) at their defaults: clean
    observations at the default noise stds (a run's own stds travel as a traced value)."""
    default_env = EnvParams()
    return dataclasses.replace(
        env, **{name: getattr(default_env, name) for name in TRACED_ENV_FIELDS}
    )


def batch_config(config: RunConfig) -> RunConfig:
    """`config` with every traced field normalised: seed 0, the default evaluation, clean
    observations at the default noise stds (`untraced_env`), and for the TASRP family the
    name `tasrp` with every switch on. Configs with equal batch configs train as one
    vmapped program."""
    env = untraced_env(config.env)
    algorithm, tasrp = config.algorithm, config.tasrp
    if algorithm in ABLATION_FLAGS:
        algorithm = "tasrp"
        tasrp = dataclasses.replace(tasrp, **{name: True for name in TASRP_SWITCHES})
    return dataclasses.replace(
        config, algorithm=algorithm, seed=0, env=env, tasrp=tasrp, eval=EvalConfig()
    )


def batch_key(config: RunConfig) -> str:
    """The config hash of `batch_config(config)`: two runs may share a batch iff their batch
    keys are equal."""
    return batch_config(config).config_hash()


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def make_run_config(
    algorithm: str = "tasrp",
    scenario: str = "mixed",
    noise: str = "clean",
    seed: int = 0,
    **sections: dict[str, Any],
) -> RunConfig:
    """Build a validated RunConfig from plain values (as read from a grid spec).

    `sections` maps a section name (`env`, `train`, `tasrp`, `trust_region`, `eval`) to
    field overrides. Raises ConfigError naming the dotted key on any bad key, type or value.
    """
    if scenario not in SCENARIOS:
        raise ConfigError("scenario", scenario, f"one of {list(SCENARIOS)}")
    if noise not in NOISE_MODES:
        raise ConfigError("noise", noise, f"one of {list(NOISE_MODES)}")
    if algorithm not in ALGORITHM_NAMES:
        raise ConfigError("algorithm", algorithm, f"one of {list(ALGORITHM_NAMES)}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
        raise ConfigError("seed", seed, "an integer in [0, 2**31)")
    classes = {
        "env": EnvParams,
        "train": TrainConfig,
        "tasrp": TasrpConfig,
        "trust_region": TrustRegionConfig,
        "eval": EvalConfig,
    }
    built: dict[str, Any] = {}
    for name, overrides in sections.items():
        if name not in classes:
            raise ConfigError(name, overrides, f"a section among {sorted(classes)}")
        if not isinstance(overrides, dict):
            raise ConfigError(name, overrides, "a mapping of field: value")
        built[name] = overrides
    env_over = dict(built.pop("env", {}))
    for key in ("scenario", "noise"):
        if key in env_over:
            raise ConfigError(f"env.{key}", env_over[key], f"the grid axis `{key}`, not env.{key}")
    env_over.update(scenario=scenario, noise=noise)
    tasrp_over = {**ABLATION_FLAGS.get(algorithm, {}), **built.pop("tasrp", {})}
    kwargs = {
        "env": _build_section("env", EnvParams, env_over),
        "tasrp": _build_section("tasrp", TasrpConfig, tasrp_over),
    }
    for name, overrides in built.items():
        kwargs[name] = _build_section(name, classes[name], overrides)
    config = RunConfig(algorithm=algorithm, seed=seed, **kwargs)
    validate_ranges(config)
    return config


def config_from_dict(data: dict[str, Any]) -> RunConfig:
    """Rebuild a RunConfig from its `to_dict()` form (the JSON stored with a run)."""
    names = ("env", "train", "tasrp", "trust_region", "eval")
    sections = {name: dict(data[name]) for name in names}
    scenario = sections["env"].pop("scenario")
    noise = sections["env"].pop("noise")
    return make_run_config(data["algorithm"], scenario, noise, data["seed"], **sections)


# Fields added after runs were recorded, each with the value that does what those runs did:
# a recorded config without one is read with that value (`config_from_json(recorded=True)`).
FIELDS_ADDED_AS_BEFORE: dict[tuple[str, str], Any] = {
    ("env", "failure_forfeits_progress"): False,
    ("train", "actor_agent_id"): False,
}


# Fields added after runs were recorded whose default does what those runs did: left out of the
# canonical JSON at that default, so every recorded run keeps its identity.
FIELDS_OMITTED_AT_DEFAULT: dict[tuple[str, str], Any] = {
    ("train", "compute_dtype"): "float32",
    ("env", "team_progress_measure"): "nearest",
    ("train", "lr_schedule"): "fixed",
    ("train", "kl_threshold"): 0.016,
}


def _canonical(data: dict[str, Any]) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"))


def config_from_json(text: str, *, recorded: bool = False) -> RunConfig:
    """Rebuild a RunConfig from its canonical JSON; the hash must round-trip. With
    `recorded` (reading a finished run, not training one) the JSON may also lack fields of
    FIELDS_ADDED_AS_BEFORE: they are read at their listed value, whatever today's default,
    so the config does what the run did (its hash is then not the stored one)."""
    data = json.loads(text)
    absent = [(s, n) for s, n in FIELDS_ADDED_AS_BEFORE if n not in data[s]] if recorded else []
    for section, name in absent:
        data[section][name] = FIELDS_ADDED_AS_BEFORE[(section, name)]
    config = config_from_dict(data)
    expected = config.to_dict()
    for section, name in absent:
        del expected[section][name]
    if _canonical(expected) != text:
        raise ValueError(
            "stored config JSON does not round-trip through this version of RunConfig "
            "(fields were added, removed or renamed since it was queued)"
        )
    return config


def _build_section(section: str, cls: type, overrides: dict[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    values = {}
    for key, value in overrides.items():
        if key not in names:
            raise ConfigError(f"{section}.{key}", value, f"a field among {sorted(names)}")
        values[key] = _coerce(f"{section}.{key}", hints[key], value)
    try:
        return cls(**values)
    except ConfigError:
        raise
    except ValueError as err:
        raise ConfigError(section, overrides, str(err)) from None


def _coerce(key: str, hint: Any, value: Any) -> Any:
    """Check `value` against the field's type; tuples come from YAML lists."""
    origin = typing.get_origin(hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, value, "true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, value, "an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, value, "a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(key, value, "a string")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(key, value, "a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(key, args[0], v) for v in value)
        if len(value) != len(args):
            raise ConfigError(key, value, f"a list of {len(args)} values")
        return tuple(_coerce(key, a, v) for a, v in zip(args, value, strict=True))
    if isinstance(hint, types.UnionType):
        raise ConfigError(key, value, f"{hint}")
    return value


# Bounds that catch typos and absurd budgets before anything is queued.
_RANGES: dict[str, tuple[float, float]] = {
    "train.num_envs": (1, 1_048_576),
    "train.rollout_length": (1, 4096),
    "train.num_minibatches": (1, 4096),
    "train.update_epochs": (1, 100),
    "train.total_env_steps": (1, 100_000_000_000),
    "train.learning_rate": (1e-8, 1.0),
    "train.gamma": (0.0, 1.0),
    "train.gae_lambda": (0.0, 1.0),
    "train.clip_eps": (1e-4, 1.0),
    "train.entropy_coef": (0.0, 1.0),
    "train.max_grad_norm": (1e-6, 1e6),
    "train.curve_every_env_steps": (1, 100_000_000_000),
    "train.iterations_per_chunk": (0, 10_000_000),
    "train.value_coef": (0.0, 100.0),
    "train.min_log_std": (-20.0, 2.0),
    "train.max_log_std": (-20.0, 2.0),
    "train.kl_threshold": (1e-6, 1.0),
    "eval.rounds": (1, 1000),
    "eval.instances": (1, 1_048_576),
    "eval.seed": (0, 2**31 - 1),
    "env.episode_actions": (1, 100_000),
    "env.cost_shaping_weight": (0.0, 1000.0),
    "env.reward_progress": (0.0, 1000.0),
    "env.reward_proximity": (0.0, 100.0),
    "env.reward_proximity_length": (1e-3, 100.0),
    "env.reward_capture": (0.0, 100.0),
    "env.reward_separation": (0.0, 100.0),
    "env.reward_crash": (0.0, 1000.0),
    "env.reward_body_rate": (0.0, 1.0),
    "env.reward_thrust": (0.0, 100.0),
    "env.gate_uav_start_clearance": (0.0, 6.0),
    "env.max_body_rate": (1.0, 10_000.0),
    "tasrp.aux_weight": (0.0, 1000.0),
    "tasrp.cost_budget": (0.0, 1e6),
    "trust_region.max_kl": (1e-8, 10.0),
}
# Network shape: layers per MLP and units per layer (the paper's are 2 x 256, Table 5).
HIDDEN_LAYERS_RANGE = (1, 16)
HIDDEN_WIDTH_RANGE = (1, 16_384)


def validate_ranges(config: RunConfig) -> None:
    """Reject out-of-range numbers and inconsistent shapes with the dotted key."""
    flat = {}
    for section in ("train", "eval", "env", "tasrp", "trust_region"):
        for key, value in dataclasses.asdict(getattr(config, section)).items():
            flat[f"{section}.{key}"] = value
    for key, (low, high) in _RANGES.items():
        value = flat[key]
        if not low <= value <= high:
            raise ConfigError(key, value, f"a value in [{low}, {high}]")
    train = config.train
    batch = train.num_envs * train.rollout_length
    if batch % train.num_minibatches:
        raise ConfigError(
            "train.num_minibatches",
            train.num_minibatches,
            f"a divisor of num_envs * rollout_length = {batch}",
        )
    if train.total_env_steps < batch:
        raise ConfigError(
            "train.total_env_steps", train.total_env_steps, f"at least one iteration ({batch})"
        )
    if train.min_log_std >= train.max_log_std:
        raise ConfigError(
            "train.max_log_std",
            train.max_log_std,
            f"more than train.min_log_std = {train.min_log_std}",
        )
    if not train.min_log_std <= train.init_log_std <= train.max_log_std:
        raise ConfigError(
            "train.init_log_std",
            train.init_log_std,
            f"a value in [train.min_log_std, train.max_log_std] = "
            f"[{train.min_log_std}, {train.max_log_std}]",
        )
    layers, widths = HIDDEN_LAYERS_RANGE, HIDDEN_WIDTH_RANGE
    if not layers[0] <= len(train.hidden_sizes) <= layers[1] or not all(
        widths[0] <= h <= widths[1] for h in train.hidden_sizes
    ):
        raise ConfigError(
            "train.hidden_sizes",
            list(train.hidden_sizes),
            f"{layers[0]} to {layers[1]} layer widths, each in [{widths[0]}, {widths[1]}]",
        )
    if config.env.team_progress_measure not in TEAM_PROGRESS_MEASURES:
        raise ConfigError(
            "env.team_progress_measure",
            config.env.team_progress_measure,
            f"one of {list(TEAM_PROGRESS_MEASURES)}",
        )
    if train.lr_schedule not in LR_SCHEDULES:
        raise ConfigError("train.lr_schedule", train.lr_schedule, f"one of {list(LR_SCHEDULES)}")
    if train.lr_schedule != "fixed" and config.algorithm not in KL_ADAPTIVE_ALGORITHMS:
        raise ConfigError(
            "train.lr_schedule",
            train.lr_schedule,
            f"fixed for {config.algorithm} (kl_adaptive: {', '.join(KL_ADAPTIVE_ALGORITHMS)})",
        )
    if train.compute_dtype not in COMPUTE_DTYPES:
        raise ConfigError(
            "train.compute_dtype", train.compute_dtype, f"one of {list(COMPUTE_DTYPES)}"
        )
    if config.eval.protocol not in EVAL_PROTOCOLS:
        raise ConfigError("eval.protocol", config.eval.protocol, f"one of {list(EVAL_PROTOCOLS)}")
    unknown = [s for s in config.eval.scenarios if s not in VALIDATION_SCENARIOS]
    if unknown or len(set(config.eval.scenarios)) != len(config.eval.scenarios):
        raise ConfigError(
            "eval.scenarios",
            list(config.eval.scenarios),
            f"distinct values of {list(VALIDATION_SCENARIOS)}",
        )
