"""The end of a run: the long-term fine-tune (resumable), the final network's export and widths manifest, its
latency timed end to end beside the reference, and what summary.json says of the run."""

from __future__ import annotations

import copy
from typing import Any, Callable, Protocol

import torch
from torch import nn

from netadapt.complexity import count_complexity
from netadapt.errors import ConfigError
from netadapt.latency.runtimes.deployed import RUNTIMES as DEPLOY_RUNTIMES
from netadapt.latency.runtimes.deployed import deployed_model
from netadapt.latency.runtimes.onnx import export_onnx_file
from netadapt.pruning.checkpointed import LONG_TERM_STATE, checkpointed_finetune
from netadapt.pruning.groups import group_widths
from netadapt.runs.checkpoint import read_checkpoint
from netadapt.runs.config import ResourceConfig, RunConfig
from netadapt.runs.rundir import RunDir

__all__ = ["NetworkTimer", "long_term_finetune", "export_final", "measured_latency", "deployed_test",
           "table_device_of", "summary_extras"]


class NetworkTimer(Protocol):
    """Times networks end to end on this machine (the `latency` oracle): `target` says where, in words."""

    target: str

    def measure_many(self, models: list[nn.Module]) -> list[Any]: ...


def long_term_finetune(rd: RunDir, reference: nn.Module, current: nn.Module, prune_history: list, cfg: RunConfig,
                       task: Any, device: torch.device, progress: bool, log: Callable[[str], None],
                       train: Callable[..., int] = checkpointed_finetune) -> None:
    """`current` long-term fine-tuned in place by `train` and saved as final.pt; a final.pt of the same prune
    history is loaded instead. Its state goes to checkpoints/ every CHECKPOINT_EVERY steps: a resumed run
    continues it."""
    long_term = cfg.netadapt.long_term
    final_path = rd.file("final.pt")
    if final_path.is_file() and read_checkpoint(final_path)["extra"].get("prune_history") == prune_history:
        current.load_state_dict(read_checkpoint(final_path)["state_dict"])
        return
    if long_term.steps > 0:
        log(f"long-term fine-tune ({long_term.steps} steps)")
    started = train(
        current, task, long_term, final_path, cfg.model, seed=cfg.seed + 1,
        extra={"prune_history": prune_history, "input_size": list(cfg.input_size)},
        state_path=rd.checkpoints / LONG_TERM_STATE, device=device, workers=cfg.data.workers,
        progress=progress, desc="long-term", teacher=reference)
    if started:
        log(f"long-term fine-tune continued from step {started}")


def export_final(rd: RunDir, reference: nn.Module, current: nn.Module, prune_history: list,
                 input_size: tuple[int, int], example: torch.Tensor, device: torch.device) -> None:
    """final.onnx, and widths.json: each group's width, the prune history and each layer's channels before and
    after (what rebuilds the network from final.pt)."""
    export_onnx_file(current.cpu(), tuple(input_size), rd.file("final.onnx"))
    current.to(device)
    widths = group_widths(current, example)
    before = count_complexity(reference, tuple(input_size)).layers
    after = {layer.name: layer for layer in count_complexity(current, tuple(input_size)).layers}
    layers = [{"name": b.name, "type": b.type, "depthwise": _is_depthwise(reference, b.name),
               "in_before": b.in_channels, "in_after": after[b.name].in_channels,
               "out_before": b.out_channels, "out_after": after[b.name].out_channels} for b in before]
    manifest = {"groups": widths, "prune_history": prune_history, "layers": layers}
    if getattr(current, "widths", None) is not None:
        manifest["model_widths"] = list(current.widths)
    rd.write_widths(manifest)


def _is_depthwise(model: nn.Module, name: str) -> bool:
    module = model.get_submodule(name)
    return getattr(module, "groups", 1) > 1 and module.groups == module.in_channels


def measured_latency(timer: NetworkTimer, reference: nn.Module, *others: nn.Module) -> list[float]:
    """Reference and the other networks timed end to end by `timer`, interleaved: their median ms."""
    models = [copy.deepcopy(m).cpu().eval() for m in (reference, *others)]
    return [timing.median_ms for timing in timer.measure_many(models)]


def deployed_test(rd: RunDir, task: Any, resource: ResourceConfig, final_test: dict) -> dict | None:
    """The final network's test metrics as deployed: final.onnx under the runtime it was timed in, beside
    PyTorch's, with the difference (None where the timing runtime runs no ONNX, e.g. torch)."""
    if resource.backend not in DEPLOY_RUNTIMES:
        return None
    model = deployed_model(rd.file("final.onnx"), resource.backend, resource.threads, resource.device)
    try:
        metrics = task.evaluate(model, "test", device="cpu")
    except ConfigError as error:  # data at another size than the export's input_size
        return {"runtime": model.runtime, "skipped": str(error)}
    return {"runtime": model.runtime, "metrics": metrics,
            "difference": {k: metrics[k] - final_test[k] for k in metrics if k in final_test}}


def summary_extras(oracle: Any, reference: nn.Module, current: nn.Module, deployed: dict | None,
                   budget_check: dict | None) -> dict:
    """The summary.json keys only some runs have: `test_after_deployed`, `table_device` (a table oracle's
    table against this machine), `budget_check` (resource.confirm's last check of the stop) and `targets`
    (resource.targets: each before, after and against its budget)."""
    extras: dict[str, Any] = {}
    if deployed is not None:
        extras["test_after_deployed"] = deployed
    table_device = table_device_of(oracle)
    if table_device is not None:
        extras["table_device"] = table_device
    if budget_check is not None:
        extras["budget_check"] = budget_check
    if hasattr(oracle, "summary"):
        extras["targets"] = oracle.summary(reference, current)
    return extras


def table_device_of(oracle: Any) -> dict | None:
    """A table oracle's table against this machine's device (netadapt.oracles.lut), or None."""
    report = getattr(oracle, "device_report", None)
    return report() if report is not None else None
