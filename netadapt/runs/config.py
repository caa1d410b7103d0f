"""Run configuration: YAML (safe_load) into a frozen dataclass tree, validated once at load.

`load_config(path, overrides)` is the one entry point; `overrides` are `KEY=VALUE` strings, the same as the
CLI's `--set`, with values parsed as YAML scalars or lists. Unknown keys, wrong types and out-of-range values
are `ConfigError`s that name the key path and what is allowed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from netadapt.errors import ConfigError
from netadapt.latency.settings import DEFAULT_MEASUREMENT
from netadapt.schema import from_dict, to_dict

__all__ = [
    "TargetConfig",
    "ModelConfig",
    "DataConfig",
    "ResourceConfig",
    "TaskConfig",
    "RefineConfig",
    "TrainConfig",
    "PretrainConfig",
    "NetAdaptConfig",
    "ExecutorConfig",
    "RunConfig",
    "load_config",
    "config_from_dict",
    "apply_overrides",
    "dump_config",
]


@dataclass(frozen=True)
class ModelConfig:
    """`model:`; `options` holds the registered model's own keys (flattened into `model:` in YAML).

    `factory: "package.module:function"` builds a user model instead of a registered one: netadapt imports that
    module and calls `function(run_config)`, i.e. it runs that code. `name` is then only a label.
    """

    name: str = "fastdepth"
    widths: tuple[int, ...] | None = None
    checkpoint: str | None = None
    factory: str | None = None
    options: Any = field(default=None, metadata={"flatten": True})


@dataclass(frozen=True)
class DataConfig:
    """`data:` which data set, where it lives, and (synthetic) how many samples per split."""

    name: Literal["synthetic", "nyu"] = "synthetic"
    root: str | None = None
    train_samples: int = field(default=2000, metadata={"min": 1})
    val_samples: int = field(default=200, metadata={"min": 1})
    test_samples: int = field(default=200, metadata={"min": 1})
    seed: int = 0
    cache_dir: str | None = None
    workers: int = field(default=0, metadata={"min": 0})

    def __post_init__(self):
        if self.name == "nyu" and not self.root:
            raise ConfigError("data.root: required with data.name=nyu (the folder holding train/ and val/)")


def _check_backend(name: str) -> None:
    """Refuse a `resource.backend` no runtime is registered under, naming those that are; whether it can run
    here (openvino installed) is checked when something is timed."""
    from netadapt.plugins.runtimes import RUNTIMES

    if not isinstance(name, str):
        raise ConfigError(f"resource.backend: expected a runtime's name, got {name!r}")
    RUNTIMES.get(name)


@dataclass(frozen=True)
class TargetConfig:
    """One entry of `resource.targets`: a named oracle with its own budget. `table`, `backend`, `device` and
    `threads` default to the `resource:` keys of the same name."""

    name: str
    oracle: str
    budget: float | str
    table: str | None = None
    backend: str | None = None
    device: Literal["cpu", "cuda"] | None = None
    threads: int | None = field(default=None, metadata={"min": 1})

    def __post_init__(self):
        from netadapt.runs.budget import parse_budget

        if self.backend is not None:
            _check_backend(self.backend)
        try:
            parse_budget(self.budget)
        except ConfigError as err:
            raise ConfigError(str(err).replace("resource.budget", "budget")) from None


@dataclass(frozen=True)
class ResourceConfig:
    """`resource:` which oracle measures a network, and the budget to prune to."""

    oracle: str = "macs"
    table: str | None = None
    # The timing keys default to netadapt.latency.settings.DEFAULT_MEASUREMENT, their one definition.
    backend: str = DEFAULT_MEASUREMENT.backend  # a registered runtime (netadapt.plugins.runtimes)
    device: Literal["cpu", "cuda"] = DEFAULT_MEASUREMENT.device
    threads: int = field(default=DEFAULT_MEASUREMENT.threads, metadata={"min": 1})
    budget: float | str = 0.5
    warmup: int = field(default=DEFAULT_MEASUREMENT.warmup, metadata={"min": 0})
    repeats: int = field(default=DEFAULT_MEASUREMENT.repeats, metadata={"min": 1})
    # A table's timed calls per signature (build-lut, table: auto); null: `repeats`.
    table_repeats: int | None = field(default=None, metadata={"min": 1})
    confidence: float = 0.9
    min_rounds: int = field(default=5, metadata={"min": 2})
    max_rounds: int = field(default=12, metadata={"min": 2})
    round_calls: int = field(default=10, metadata={"min": 1})
    confirm: bool | Literal["stop"] = False  # stop: the table's stop measured, its steps not
    targets: tuple[TargetConfig, ...] = ()

    def __post_init__(self):
        from netadapt.latency.paired import CONFIDENCES
        from netadapt.runs.budget import parse_budget

        parse_budget(self.budget)  # raises ConfigError naming resource.budget
        _check_backend(self.backend)
        if self.confidence not in CONFIDENCES:
            raise ConfigError(f"resource.confidence: {self.confidence} is not one of "
                              f"{', '.join(str(c) for c in CONFIDENCES)} (the paired latency test's one-sided "
                              f"confidence)")
        if self.confirm and self.oracle == "latency":
            raise ConfigError("resource.confirm: the latency oracle confirms every proposal it fine-tunes already "
                              "(fresh paired rounds); confirm is for a table (oracle: lut) or a count (macs): set "
                              "it to false")
        if self.confirm == "stop" and (self.oracle != "lut" or self.targets):
            what = "a run with resource.targets (a budget per target)" if self.targets else f"oracle {self.oracle}"
            raise ConfigError(f"resource.confirm: stop measures a latency table's stop, and {what} has none to "
                              f"confirm: set it to true (each step measured) or false")
        if self.max_rounds < self.min_rounds:
            raise ConfigError(f"resource.max_rounds: {self.max_rounds} is below resource.min_rounds "
                              f"({self.min_rounds}); raise it")


@dataclass(frozen=True)
class TaskConfig:
    """`task:` what the network is trained and scored on; `metric` is the one NetAdapt maximises.

    `factory: "package.module:function"` builds a user task (`function(run_config) -> Task`) instead of a
    registered one; like `model.factory` it runs that code.
    """

    name: str = "depth"
    metric: str = "delta1"
    factory: str | None = None


@dataclass(frozen=True)
class TrainConfig:
    """A fine-tune: SGD with momentum on the task loss, for `steps` mini-batches (the paper's settings), or AdamW
    (`optimizer: adamw`, which trains a network from scratch faster here). `distill` > 0 adds that weight times
    the distance to a teacher's output (the parent network for a proposal, the reference for the long-term
    fine-tune): a sharper signal from few steps."""

    steps: int = field(default=600, metadata={"min": 0})
    batch_size: int = field(default=8, metadata={"min": 1})
    optimizer: Literal["sgd", "adamw"] = "sgd"
    lr: float = field(default=0.01, metadata={"min": 0, "min_exclusive": True})
    momentum: float = field(default=0.9, metadata={"min": 0, "max": 1})
    weight_decay: float = field(default=1e-4, metadata={"min": 0})
    schedule: Literal["constant", "cosine", "step"] = "cosine"
    step_every: int = field(default=1000, metadata={"min": 1})
    step_gamma: float = field(default=0.2, metadata={"min": 0, "min_exclusive": True, "max": 1})
    warmup_steps: int = field(default=0, metadata={"min": 0})
    channels_last: bool = True
    max_grad_norm: float | None = field(default=None, metadata={"min": 0, "min_exclusive": True})
    distill: float = field(default=0.0, metadata={"min": 0})


@dataclass(frozen=True)
class PretrainConfig(TrainConfig):
    """`pretrain:` training the reference network; `netadapt train` scores it on the test and val splits every
    `eval_every` steps (its learning curve) and keeps a state there to resume from."""

    eval_every: int | None = field(default=None, metadata={"min": 1})

    def __post_init__(self):
        if self.distill > 0:
            raise ConfigError(f"pretrain.distill: {self.distill}, but the reference network trains from scratch "
                              f"with no teacher to distil from; set it to 0 (distill is for netadapt.short_term "
                              f"and netadapt.long_term)")


@dataclass(frozen=True)
class RefineConfig:
    """`netadapt.refine:` successive halving of an iteration's proposals. The `top` best after the short-term
    fine-tune are fine-tuned again from the pruned parent, for `steps` steps in all (the short-term recipe, the
    same seed), and the best of those is kept: a score less biased toward the cuts that recover fastest. `top: 0`
    (the default) keeps the best short-term score, the paper's rule."""

    top: int = field(default=0, metadata={"min": 0})
    steps: int = field(default=100, metadata={"min": 1})


@dataclass(frozen=True)
class NetAdaptConfig:
    """`netadapt:` the schedule, the width search, the selection rule and the two fine-tunes."""

    granularity: int = field(default=8, metadata={"min": 1})
    min_channels: int = field(default=8, metadata={"min": 1})
    min_keep: float = field(default=0.0, metadata={"min": 0, "max": 1})
    max_cut: float = field(default=1.0, metadata={"min": 0, "min_exclusive": True, "max": 1})
    initial_reduction: float = field(default=0.025, metadata={"min": 0, "min_exclusive": True, "max": 1})
    decay: float = field(default=0.96, metadata={"min": 0, "min_exclusive": True, "max": 1})
    max_iterations: int = field(default=60, metadata={"min": 1})
    selection: Literal["accuracy", "accuracy_per_resource"] = "accuracy"
    top_k: int | None = field(default=None, metadata={"min": 1})
    bn_batches: int = field(default=8, metadata={"min": 1})
    reestimate_bn: bool = False
    screen_recovery: bool = False
    explore: int = field(default=0, metadata={"min": 0})
    exclude: tuple[str, ...] = ()
    short_term: TrainConfig = field(default_factory=lambda: TrainConfig(steps=100, schedule="constant",
                                                                        lr=0.001))
    long_term: TrainConfig = field(default_factory=lambda: TrainConfig(steps=2000))
    refine: RefineConfig = field(default_factory=RefineConfig)
    uniform_baseline: tuple[float, ...] = field(default=(), metadata={"min": 0, "min_exclusive": True, "max": 1})
    compare_uniform: bool = False
    spread: bool = False

    def __post_init__(self):
        if self.refine.top == 1:
            raise ConfigError("netadapt.refine.top: 1 would fine-tune the short-term winner again and keep it "
                              "whatever it scores; set 2 or more to choose among the best, or 0 for none")
        if self.refine.top and self.refine.steps <= self.short_term.steps:
            raise ConfigError(f"netadapt.refine.steps: {self.refine.steps} is not more than "
                              f"netadapt.short_term.steps ({self.short_term.steps}); the refining fine-tune is "
                              f"the longer one: set more steps, or refine.top: 0")


@dataclass(frozen=True)
class ExecutorConfig:
    """`executor:` where the proposals of an iteration are fine-tuned and evaluated.

    `sequential` (default) runs them one after another in this process. `ray` submits each as a Ray task:
    `address` null starts a local Ray instance, `auto` or `HOST:PORT` joins a cluster; `num_cpus`/`num_gpus` are
    the resources of one proposal (its torch thread count is `num_cpus`); a task that dies or runs past
    `timeout_s` is retried up to `max_retries` times, then recorded as a failed proposal.
    """

    name: str = "sequential"
    address: str | None = None
    num_cpus: int = field(default=1, metadata={"min": 1})
    num_gpus: float = field(default=0.0, metadata={"min": 0})
    timeout_s: float | None = field(default=None, metadata={"min": 0, "min_exclusive": True})
    max_retries: int = field(default=2, metadata={"min": 0})


@dataclass(frozen=True)
class RunConfig:
    """The whole run: one experiments/*.yaml file after overrides."""

    name: str = "run"
    seed: int = 0
    device: Literal["cpu", "cuda", "auto"] = "auto"
    input_size: tuple[int, int] = field(default=(224, 224), metadata={"min": 32})
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    resource: ResourceConfig = field(default_factory=ResourceConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    netadapt: NetAdaptConfig = field(default_factory=NetAdaptConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)


_MODEL_COMMON_KEYS = ("name", "widths", "checkpoint")
_FACTORY_MODEL_KEYS = ("name", "factory", "checkpoint")


def _model_from_dict(raw: Any) -> ModelConfig:
    from netadapt.plugins.models import get_model_spec

    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f"model: must be a mapping of keys, got {raw!r}")
    if raw.get("factory") is not None:
        return _factory_model_from_dict(raw)
    raw = {k: v for k, v in raw.items() if k != "factory"}  # `factory: null`, as a dumped config has it
    name = raw.get("name", ModelConfig.name)
    if not isinstance(name, str):
        raise ConfigError(f"model.name: must be a string, got {name!r}")
    spec = get_model_spec(name)
    option_keys = [f.name for f in dataclasses.fields(spec.options)]
    for key in raw:
        if key not in _MODEL_COMMON_KEYS and key not in option_keys:
            allowed = ", ".join([*_MODEL_COMMON_KEYS, *option_keys])
            raise ConfigError(f"model.{key}: unknown key (allowed under model for {name}: {allowed})")
    common = from_dict(ModelConfig, {k: raw[k] for k in ("widths", "checkpoint") if k in raw}, "model")
    options = from_dict(spec.options, {k: v for k, v in raw.items() if k in option_keys}, "model")
    return dataclasses.replace(common, name=name, options=options)


def _factory_model_from_dict(raw: dict) -> ModelConfig:
    """`model.factory` set: a user model, whose own options live in the user's code, not in `model:`."""
    from netadapt.plugins.factory import check_factory_spec

    raw = {k: v for k, v in raw.items() if v is not None or k in _FACTORY_MODEL_KEYS}  # `widths: null` when dumped
    for key in raw:
        if key not in _FACTORY_MODEL_KEYS:
            raise ConfigError(f"model.{key}: unknown key with model.factory (allowed: {', '.join(_FACTORY_MODEL_KEYS)};"
                              " the factory's own settings belong in its code)")
    cfg = from_dict(ModelConfig, {k: raw[k] for k in ("factory", "checkpoint") if k in raw}, "model")
    check_factory_spec(cfg.factory, "model.factory")
    name = raw.get("name") or cfg.factory.rsplit(":", 1)[-1]
    if not isinstance(name, str):
        raise ConfigError(f"model.name: must be a string, got {name!r}")
    return dataclasses.replace(cfg, name=name)


def config_from_dict(raw: Any, source: str = "config") -> RunConfig:
    """Validate a plain dict (as from YAML) into a RunConfig; missing keys take their defaults.

        >>> cfg = netadapt.config_from_dict({"input_size": [64, 64], "resource": {"oracle": "macs"}})
    """
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of keys, got {type(raw).__name__}")
    rest = {k: v for k, v in raw.items() if k != "model"}
    cfg = from_dict(RunConfig, rest)
    cfg = dataclasses.replace(cfg, model=_model_from_dict(raw.get("model")))
    _check_cross_keys(cfg)
    return cfg


def _check_cross_keys(cfg: RunConfig) -> None:
    # The registries, not the plugins: importing netadapt registers the built-in ones before any config is read.
    from netadapt.plugins.executors import list_executors
    from netadapt.plugins.factory import check_factory_spec
    from netadapt.plugins.models import get_model_spec
    from netadapt.plugins.oracles import list_oracles
    from netadapt.plugins.tasks import get_task_spec

    if cfg.model.factory is None:
        spec = get_model_spec(cfg.model.name)
        if spec.check is not None:
            spec.check(cfg.model.options, cfg.model.widths, cfg.input_size)
    if cfg.task.factory is not None:
        check_factory_spec(cfg.task.factory, "task.factory")
    else:
        _check_task_metric(cfg, get_task_spec(cfg.task.name))
    oracles = [o for o in list_oracles() if o != "targets"]  # "targets" is what resource.targets makes
    if cfg.resource.oracle not in oracles and not (cfg.resource.oracle == "targets" and cfg.resource.targets):
        raise ConfigError(
            f"resource.oracle: unknown oracle {cfg.resource.oracle!r} (registered: {', '.join(oracles)})"
        )
    _check_targets(cfg.resource.targets, list_oracles())
    if cfg.executor.name not in list_executors():
        raise ConfigError(
            f"executor.name: unknown executor {cfg.executor.name!r} (registered: {', '.join(list_executors())})"
        )


def _check_targets(targets: tuple[TargetConfig, ...], oracles: list[str]) -> None:
    """resource.targets: unique names, known oracles (not another target list), a table for each lut."""
    seen = set()
    for i, t in enumerate(targets):
        where = f"resource.targets[{i}]"
        if not t.name or not t.name.replace("_", "").replace("-", "").isalnum():
            raise ConfigError(f"{where}.name: {t.name!r} must be a word (letters, digits, - or _): it names the "
                              f"target's columns in history.csv")
        if t.name in seen:
            raise ConfigError(f"{where}.name: {t.name!r} is used twice; give each target its own name")
        seen.add(t.name)
        if t.oracle not in oracles or t.oracle == "targets":
            allowed = ", ".join(o for o in oracles if o != "targets")
            raise ConfigError(f"{where}.oracle: unknown oracle {t.oracle!r} (registered: {allowed})")
        if t.oracle == "lut" and not t.table:
            raise ConfigError(f"{where}.table: target {t.name!r} uses the lut oracle and needs its table "
                              f"(latency_tables/NAME.csv)")


def _check_task_metric(cfg: RunConfig, spec_task) -> None:
    if cfg.task.metric not in spec_task.metrics:
        raise ConfigError(f"task.metric: unknown metric {cfg.task.metric!r} for task {cfg.task.name} "
                          f"(allowed: {', '.join(spec_task.metrics)})")


def apply_overrides(raw: dict, overrides: list[str] | None) -> dict:
    """Apply `KEY=VALUE` overrides (dotted keys, YAML-parsed values) to a raw config dict, in order."""
    out = dict(raw or {})
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. --set model.encoder=resnet18")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ConfigError(f"--set {item!r}: the key must be a dotted path such as model.encoder")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as err:
            raise ConfigError(f"--set {key}: value {text!r} is not valid YAML ({_yaml_reason(err)})") from None
        node = out
        parts = key.split(".")
        for depth, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = {}
            elif not isinstance(child, dict):
                raise ConfigError(f"--set {key}: {'.'.join(parts[: depth + 1])} is not a section")
            node[part] = dict(child)
            node = node[part]
        node[parts[-1]] = value
    return out


def _yaml_reason(err: yaml.YAMLError) -> str:
    mark = getattr(err, "problem_mark", None)
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    if mark is not None:
        return f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    return problem


def read_yaml(path: str | Path) -> Any:
    """safe_load a YAML file; a missing file or malformed YAML is a ConfigError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: malformed YAML ({_yaml_reason(err)})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None


def load_config(path: str | Path, overrides: list[str] | None = None) -> RunConfig:
    """Load, override and validate an experiments/*.yaml file.

        >>> cfg = netadapt.load_config("experiments/fastdepth-quick.yaml", ["resource.budget=0.5"])
        >>> cfg.resource.budget, cfg.input_size
        (0.5, (128, 128))
    """
    raw = read_yaml(path)
    if raw is not None and not isinstance(raw, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of keys, got {type(raw).__name__}")
    try:
        return config_from_dict(apply_overrides(raw or {}, overrides), str(path))
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def dump_config(cfg: RunConfig) -> str:
    """The resolved config as YAML; loading it back gives an equal RunConfig."""
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)
