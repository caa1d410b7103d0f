"""`netadapt groups`: the channel groups of the configured model, before a run."""

from __future__ import annotations

import torch

from netadapt.pruning.group_report import GroupReport, describe_groups
from netadapt.runs.checkpoint import create_model
from netadapt.runs.config import RunConfig

__all__ = ["groups_of_config", "format_groups"]


def groups_of_config(cfg: RunConfig) -> GroupReport:
    """The report for the model `cfg` builds, at its input size, with its netadapt.exclude."""
    model = create_model(cfg).eval()
    return describe_groups(model, torch.zeros(1, 3, *cfg.input_size), exclude=cfg.netadapt.exclude)


def format_groups(report: GroupReport, title: str) -> str:
    if report.refused is not None:
        return f"{title}\n  the analysis refused the model: {report.refused}"
    prunable = sum(g.status == "prunable" for g in report.groups)
    lines = [title, f"  {len(report.groups)} channel groups, {prunable} prunable", ""]
    lines.append(f"  {'group':<34}{'width':>6}  {'status':<10} layers (role)")
    for g in report.groups:
        layers = ", ".join(f"{layer.module} ({layer.role})" for layer in g.layers)
        step = f", widths in steps of {g.multiple_of}" if g.multiple_of > 1 else ""
        lines.append(f"  {g.name[:33]:<34}{g.width:>6}  {g.status:<10} {layers}{step}")
        if g.reason:
            lines.append(f"  {'':<34}{'':>6}  {'':<10} why: {g.reason}")
    return "\n".join(lines)
