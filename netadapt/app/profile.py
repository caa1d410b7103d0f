"""`netadapt profile`: the per-layer complexity table and the configured oracle's resource, as text or JSON."""

from __future__ import annotations

from typing import Any

from netadapt.complexity import count_complexity
from netadapt.errors import NetadaptError
from netadapt.oracles import create_oracle, oracle_target
from netadapt.runs.checkpoint import create_model

__all__ = ["profile_config", "profile_error", "format_profile"]


def profile_config(cfg: Any, oracle: str | None = None) -> dict:
    """The JSON object of DESIGN.md: total, encoder, decoder, layers, and resource from the chosen oracle."""
    model = create_model(cfg)
    report = count_complexity(model, tuple(cfg.input_size)).to_json()
    name = oracle or ("targets" if cfg.resource.targets else cfg.resource.oracle)
    try:
        chosen = create_oracle(cfg, oracle)
        if hasattr(chosen, "bind"):
            chosen.bind(model)  # resource.targets: the budgets against this model
        report["resource"] = {chosen.name: chosen.resource(model), "unit": chosen.unit}
    except NetadaptError as err:  # weights and MACs stand; the oracle says what it lacks and how to fix it
        report["resource"] = {name: None, "unit": None, "error": str(err)}
        return report
    target = oracle_target(chosen)
    if target is not None:
        report["target"] = target
    device = getattr(chosen, "device_report", None)
    if device is not None:
        report["table_device"] = device()
    if hasattr(chosen, "summary"):  # resource.targets: the model priced on every target
        report["targets"] = [{k: t[k] for k in ("name", "oracle", "unit", "target", "before", "budget")}
                             for t in chosen.summary(model, model)]
    return report


def profile_error(report: dict) -> str | None:
    """Why the chosen oracle could not price the model (one line naming the fix), or None when it did."""
    return report["resource"].get("error")


def _si(value: float) -> str:
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(value) >= scale:
            return f"{value / scale:.3f} {suffix}"
    return f"{value:.4g}"


def format_profile(report: dict, title: str = "") -> str:
    """A human-readable table of the report."""
    rows = [("layer", "type", "in", "out", "weights", "MACs")]
    for layer in report["layers"]:
        rows.append((layer["name"], layer["type"], str(layer["in_channels"]), str(layer["out_channels"]),
                     f"{layer['weights']:,}", f"{layer['macs']:,}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [title] if title else []
    for n, row in enumerate(rows):
        lines.append("  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))))
        if n == 0:
            lines.append("-" * len(lines[-1]))
    lines.append("")
    for part in ("encoder", "decoder", "total"):
        if part in report:
            lines.append(f"{part:<8} weights {_si(report[part]['weights']):>10}   MACs {_si(report[part]['macs']):>10}")
    resource = report["resource"]
    name = next(k for k in resource if k not in ("unit", "error"))
    if resource.get("error"):
        lines.append(f"resource ({name}): not priced (the reason is printed below)")
        return "\n".join(lines)
    target = f", target {report['target']}" if report.get("target") else ""
    lines.append(f"resource ({name}{target}): {_si(resource[name])} {resource['unit']}")
    device = report.get("table_device")
    if device is not None:
        lines.append(f"table measured on {device['measured_on']}"
                     + (" (another device than this machine: see the note below)" if device["same_device"] is False
                        else ""))
    for t in report.get("targets") or []:
        where = f" ({t['target']})" if t.get("target") else ""
        lines.append(f"  target {t['name']}{where}: {_si(t['before'])} {t['unit']}, budget {_si(t['budget'])} "
                     f"{t['unit']}")
    return "\n".join(lines)
