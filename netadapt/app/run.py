"""`netadapt run`: build the model, task and oracle a config names, prune with NetAdapt, draw the figures."""

from __future__ import annotations

from pathlib import Path

from netadapt.app.plots import plot_run
from netadapt.app.report import format_resource, write_report
from netadapt.oracles import create_oracle
from netadapt.pruning.engine import NetAdapt, NetAdaptResult
from netadapt.runs.checkpoint import create_model
from netadapt.runs.config import RunConfig
from netadapt.tasks import create_task

__all__ = ["run_experiment", "format_summary"]


def run_experiment(cfg: RunConfig, out_dir: str | Path, resume: bool = False, force: bool = False,
                   progress: bool = True) -> NetAdaptResult:
    model = create_model(cfg)
    engine = NetAdapt(model, create_task(cfg), create_oracle(cfg), cfg, progress=progress)
    result = engine.run(out_dir, resume=resume, force=force)
    plot_run(out_dir, "all")
    write_report(out_dir)
    return result


_fmt = format_resource  # the end screen and the report write a resource the same way


def format_summary(summary: dict, out_dir: str | Path) -> str:
    """The one-screen summary printed at the end of a run."""
    unit = summary["unit"]
    before, after = summary["resource_before"], summary["resource_after"]
    target = f", target {summary['target']}" if summary.get("target") else ""
    lines = [
        f"NetAdapt finished after {summary['iterations']} iterations ({summary['oracle']} oracle{target})",
        f"  resource   {_fmt(before, unit):>16} -> {_fmt(after, unit):>16}   ({before / max(after, 1e-12):.2f}x, "
        f"budget {_fmt(summary['budget'], unit)})",
    ]
    for t in summary.get("targets") or []:
        lines.append(f"    {t['name']:<10} {_fmt(t['before'], t['unit']):>14} -> {_fmt(t['after'], t['unit']):>14}   "
                     f"budget {_fmt(t['budget'], t['unit'])}: {'met' if t['met'] else 'NOT met'}"
                     + (f"  ({t['target']})" if t.get("target") else ""))
    if summary.get("budget_met") is False:
        lines.append(f"  BUDGET NOT MET: {summary.get('stop_reason', 'the run stopped above its budget')}")
    if summary.get("latency_before_ms") is not None:
        lb, la = summary["latency_before_ms"], summary["latency_after_ms"]
        where = summary.get("latency_measured_on") or "this machine"
        lines.append(f"  latency    {lb:>13.2f} ms -> {la:>13.2f} ms   ({lb / la:.2f}x, measured end to end on "
                     f"{where})")
    lines.append("  test split metrics (before -> after):")
    for key, value in summary["test_before"].items():
        lines.append(f"    {key:<8} {value:>8.4f} -> {summary['test_after'][key]:>8.4f}")
    deployed = summary.get("test_after_deployed")
    if deployed is not None and "skipped" in deployed:
        lines.append(f"    final.onnx under {deployed['runtime']} not scored: {deployed['skipped']}")
    elif deployed is not None:
        metric = summary["metric"]
        lines.append(f"    {metric} of final.onnx under {deployed['runtime']}: {deployed['metrics'][metric]:.4f} "
                     f"({deployed['difference'][metric]:+.5f} against PyTorch's)")
    ship = summary.get("ship")
    if ship is not None:
        lines.append(f"  {ship['sentence']}")
    device = summary.get("table_device")
    if device is not None and device.get("same_device") is False:
        lines.append(f"  the latency table was measured on another device ({device['measured_on']}): "
                     f"summary.json has the note")
    lines.append(f"  outputs in {out_dir}: final.pt, final.onnx, widths.json, channels.png, trajectory.png, "
                 f"report.html")
    return "\n".join(lines)
