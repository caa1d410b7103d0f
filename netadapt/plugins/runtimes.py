"""Runtimes a latency is measured under (`resource.backend`): `onnxruntime` (default), `openvino`, `torch`.

A runtime times whole networks (interleaved in rounds, medians), gives a paired comparison its block timer,
and times the one-layer models of a latency table. The measured oracle, `netadapt build-lut` and the fidelity
report go through this interface only; third-party runtimes come in through the `netadapt.runtimes`
entry-point group.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol

from torch import nn

from netadapt.plugins.registry import Registry

__all__ = ["Runtime", "register_runtime", "get_runtime", "list_runtimes"]

ENTRY_POINT_GROUP = "netadapt.runtimes"


class Runtime(Protocol):
    """One inference runtime on this machine, batch 1, float32 inputs.

    `clocks`: the clocks its signatures can be timed on, "wall" always; "kernel" where the runtime reports
    per-node times (the sum of a run's kernels, layout reorders excluded). `available()` is None when the
    runtime can be used here, else one line saying what to install.
    """

    name: str
    clocks: tuple[str, ...]

    def available(self) -> str | None: ...

    def version(self) -> str: ...

    def time_networks(self, models: list[nn.Module], input_size: tuple[int, int], threads: int, device: str,
                      warmup: int, repeats: int, rounds: int) -> list[Any]: ...

    def network_samples(self, models: list[nn.Module], input_size: tuple[int, int], threads: int, device: str,
                        warmup: int, repeats: int, rounds: int) -> list[list[list[float]]]: ...

    def block_timer(self, model: nn.Module, input_size: tuple[int, int], threads: int, device: str,
                    warmup: int) -> Callable[[int], float]: ...

    def time_signatures(self, signatures: list[Any], threads: int, device: str, warmup: int, repeats: int,
                        rounds: int, clock: str) -> list[Any]: ...


RUNTIMES: Registry[Runtime] = Registry("runtime", "resource.backend", ENTRY_POINT_GROUP)


def register_runtime(runtime: Runtime) -> Runtime:
    """Register `runtime` under its `name` (for `resource.backend` and `build-lut --backend`)."""
    RUNTIMES.add(runtime.name, runtime)
    return runtime


def list_runtimes() -> list[str]:
    return RUNTIMES.names()


def get_runtime(name: str) -> Runtime:
    """The runtime `name`, refused with the install hint when it cannot run here."""
    runtime = RUNTIMES.get(name)
    missing = runtime.available()
    if missing is not None:
        from netadapt.errors import ConfigError

        raise ConfigError(f"resource.backend: {name}: {missing}")
    return runtime
