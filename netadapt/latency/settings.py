"""The typed sections the measuring layers read of a run's configuration, and the timing defaults.

`MeasurementSettings` holds how a network is timed on this machine (runtime, device, threads, warm-up and timed
calls); its defaults are the only ones: `resource:` (netadapt.runs.config), build-lut's options and the
measured oracle take theirs from `DEFAULT_MEASUREMENT`. The protocols name the attributes latency/ reads of a
run config (a `RunConfig` satisfies each), so this layer needs nothing from the layers above it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Protocol

__all__ = ["MeasurementSettings", "DEFAULT_MEASUREMENT", "TimingSection", "ModelSection", "GridSection",
           "ModelSetup", "TableSetup"]


@dataclass(frozen=True)
class MeasurementSettings:
    """How a network or a layer is timed: a registered runtime on a device with a thread count, `warmup` untimed
    calls, then `repeats` timed ones."""

    backend: str = "onnxruntime"
    device: str = "cpu"
    threads: int = 2
    warmup: int = 10
    repeats: int = 60

    @classmethod
    def of(cls, section: object) -> "MeasurementSettings":
        """The timing keys of `section` (a `resource:` section); a key it lacks keeps its default."""
        return cls(**{f.name: getattr(section, f.name) for f in fields(cls) if hasattr(section, f.name)})


DEFAULT_MEASUREMENT = MeasurementSettings()


class TimingSection(Protocol):
    """The timing keys of a `resource:` section."""

    @property
    def backend(self) -> str: ...

    @property
    def device(self) -> str: ...

    @property
    def threads(self) -> int: ...

    @property
    def warmup(self) -> int: ...

    @property
    def repeats(self) -> int: ...


class ModelSection(Protocol):
    """A `model:` section: a registered model's name and options (or a factory), and its widths."""

    @property
    def name(self) -> str: ...

    @property
    def widths(self) -> tuple[int, ...] | None: ...

    @property
    def checkpoint(self) -> str | None: ...

    @property
    def factory(self) -> str | None: ...

    @property
    def options(self) -> Any: ...


class GridSection(Protocol):
    """The channel grid pruning moves on (`netadapt.granularity`)."""

    @property
    def granularity(self) -> int: ...


class ModelSetup(Protocol):
    """The configured model at its input size: what a shape space, a table's name and its metadata read."""

    @property
    def name(self) -> str: ...

    @property
    def seed(self) -> int: ...

    @property
    def input_size(self) -> tuple[int, int]: ...

    @property
    def model(self) -> ModelSection: ...


class TableSetup(ModelSetup, Protocol):
    """What building a table for the configured model reads: the model and size, the timing keys and the grid."""

    @property
    def resource(self) -> TimingSection: ...

    @property
    def netadapt(self) -> GridSection: ...
