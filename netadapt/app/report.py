"""`netadapt report`: one self-contained HTML page per run (figures inline, no network), and an index of runs.

The page puts the verdict first (resource before and after against the budget, measured latency, the task
metrics, iterations and time), then the figures, what each iteration chose and what it passed over (the winner's
margin over the runner-up; screened-out, unconfirmed and failed proposals marked), the baselines, the environment
and the run's warnings. It reads only the run directory, so it works for a run still going or stopped: what is
there so far, marked unfinished. Every number on the page carries a `data-key` naming where it came from
(`summary.json` keys), which the browser test compares.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

from netadapt.errors import RunError
from netadapt.io import write_bytes_atomic
from netadapt.pruning.spread import is_spread
from netadapt.runs.rundir import read_rows

__all__ = ["write_report", "write_index", "render_report", "verdict_line", "format_resource"]

FIGURES = (("trajectory.png", "Trajectory: the held-out metric against the resource, per iteration"),
           ("channels.png", "Channel profile: each layer's width before and after"),
           ("examples.png", "Example predictions: reference and pruned network"))

_STYLE = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:2rem auto;max-width:64rem;color:#1a202c;
line-height:1.45;padding:0 1rem}
h1{font-size:1.6rem;margin-bottom:.2rem}h2{font-size:1.2rem;margin-top:2rem;border-bottom:1px solid #e2e8f0}
table{border-collapse:collapse;font-size:.9rem;margin:.5rem 0}td,th{padding:.25rem .6rem;border-bottom:1px solid
#edf2f7;text-align:right}th{background:#f7fafc}td.l,th.l{text-align:left}.ok{color:#276749;font-weight:600}
.bad{color:#c53030;font-weight:600}.muted{color:#718096}.banner{padding:.6rem 1rem;border-radius:.4rem;
margin:1rem 0}.banner.bad{background:#fff5f5;border:1px solid #feb2b2}.banner.ok{background:#f0fff4;border:1px
solid #9ae6b4}.banner.warn{background:#fffaf0;border:1px solid #fbd38d;color:#7b341e}figure{margin:1rem 0}
img{max-width:100%;border:1px solid #e2e8f0}figcaption{font-size:.85rem;color:#4a5568}
tr.screened_out td,tr.unconfirmed td{color:#a0aec0}tr.failed td{color:#c53030}tr.chosen td{font-weight:600}
details{margin:.3rem 0}
"""

# Marks the page loaded when every image has decoded to a non-empty picture (read by the browser test).
_SCRIPT = """
window.addEventListener('load', function () {
  var images = Array.prototype.slice.call(document.images);
  var bad = images.filter(function (i) { return !(i.complete && i.naturalWidth > 0); });
  document.body.setAttribute('data-images', images.length + ' loaded, ' + bad.length + ' broken');
});
"""


def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise RunError(f"{path}: not readable as JSON ({err}); restore it or delete it") from None


def _num(value: Any, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        if abs(value) >= 1e5:
            return f"{value:.4g}"
        return f"{value:.{digits}f}"
    return html.escape(str(value))


def format_resource(value: float | None, unit: str) -> str:
    """A resource in its unit with an SI prefix (ms stay ms): '736.659 MMACs', '4.009 ms'."""
    if value is None:
        return "-"
    for scale, prefix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(value) >= scale and unit != "ms":
            return f"{value / scale:.3f} {prefix}{unit}"
    return f"{value:.3f} {unit}"


def _span(key: str, text: str) -> str:
    return f'<span data-key="{html.escape(key)}">{text}</span>'


def _image(path: Path, caption: str) -> str:
    if not path.is_file():
        return f'<p class="muted">{html.escape(path.name)}: not drawn yet</p>'
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def verdict_line(run_dir: Path) -> str:
    """One line: the run's name, resource before -> after against the budget (or how far it got), the metric."""
    run_dir = Path(run_dir)
    summary = _read_json(run_dir / "summary.json")
    history = read_rows(run_dir / "history.csv")
    if summary is None:
        state = f"unfinished, {len(history)} iterations so far"
        if history:
            state += f", resource {_num(float(history[-1]['resource']), 3)}"
        return state
    unit = summary["unit"]
    before, after = summary["resource_before"], summary["resource_after"]
    met = summary.get("budget_met", after <= summary["budget"])
    metric = summary["metric"]
    return (f"{format_resource(before, unit)} -> {format_resource(after, unit)} ({before / max(after, 1e-12):.2f}x, "
            f"budget {'met' if met else 'NOT met'}), {metric} {summary['test_before'][metric]:.4f} -> "
            f"{summary['test_after'][metric]:.4f}, {summary['iterations']} iterations")


def _verdict(summary: dict | None, history: list[dict]) -> str:
    if summary is None:
        last = history[-1] if history else None
        so_far = (f"{len(history)} iterations so far; resource now {_num(float(last['resource']), 4)}"
                  if last else "no iteration finished yet")
        return (f'<div class="banner warn" data-key="finished">Unfinished run: {so_far}. '
                f"The verdict appears when the run ends (resume it with netadapt run ... --resume).</div>")
    unit, metric = summary["unit"], summary["metric"]
    met = summary.get("budget_met", summary["resource_after"] <= summary["budget"])
    banner = ('<div class="banner ok" data-key="budget_met">Budget met.</div>' if met else
              f'<div class="banner bad" data-key="budget_met">Budget NOT met: '
              f'{html.escape(str(summary.get("stop_reason", "the run ended above its budget")))}.</div>')
    before, after = summary["resource_before"], summary["resource_after"]
    target = summary.get("target") or ("counted" if unit != "ms" else "target not recorded")
    rows = [("resource (" + html.escape(summary["oracle"]) + " oracle, " + html.escape(target) + ")",
             _span("resource_before", format_resource(before, unit)),
             _span("resource_after", format_resource(after, unit)),
             f"{before / max(after, 1e-12):.2f}x; budget {_span('budget', format_resource(summary['budget'], unit))}")]
    if summary.get("latency_before_ms") is not None:
        lb, la = summary["latency_before_ms"], summary["latency_after_ms"]
        where = html.escape(summary.get("latency_measured_on") or "this machine")
        rows.append((f"latency, measured end to end ({where})", _span("latency_before_ms", f"{lb:.3f} ms"),
                     _span("latency_after_ms", f"{la:.3f} ms"), f"{lb / la:.2f}x"))
    for key, value in summary["test_before"].items():
        after_value = summary["test_after"].get(key)
        lead = "<b>" if key == metric else ""
        rows.append((f"{lead}test {html.escape(key)}{'</b>' if lead else ''}",
                     _span(f"test_before.{key}", _num(value)), _span(f"test_after.{key}", _num(after_value)),
                     _num(after_value - value if after_value is not None else None, 4)))
    deployed = summary.get("test_after_deployed")
    if deployed is not None and "skipped" in deployed:
        rows.append((f"test {html.escape(metric)} as deployed under {html.escape(deployed['runtime'])}", "", "",
                     f"not scored: {html.escape(deployed['skipped'])}"))
    elif deployed is not None:
        value = deployed["metrics"].get(metric)
        rows.append((f"<b>test {html.escape(metric)}</b> as deployed: final.onnx under "
                     f"{html.escape(deployed['runtime'])}", "",
                     _span(f"test_after_deployed.{metric}", _num(value)),
                     f"{_num(deployed['difference'].get(metric), 5)} against PyTorch's"))
    body = "".join(f'<tr><td class="l">{a}</td><td>{b}</td><td>{c}</td><td class="l">{d}</td></tr>'
                   for a, b, c, d in rows)
    return (banner + '<table><tr><th class="l"></th><th>before</th><th>after</th><th class="l">change</th></tr>'
            + body + "</table>" + _ship(summary.get("ship")))


def _ship(ship: dict | None) -> str:
    """netadapt.compare_uniform: which network to ship, NetAdapt's or uniform scaling's at its latency."""
    if ship is None:
        return ""
    kind = "ok" if ship["better"] == "netadapt" and ship.get("equal_latency", True) else "warn"
    sentence = ship["sentence"][0].upper() + ship["sentence"][1:]
    return f'<div class="banner {kind}" data-key="ship.better">{html.escape(sentence)}.</div>'


def _iterations(history: list[dict], proposals: list[dict], metric: str) -> str:
    if not history:
        return '<p class="muted">No iteration has finished yet.</p>'
    by_iteration: dict[int, list[dict]] = {}
    for row in proposals:
        by_iteration.setdefault(int(row["iteration"]), []).append(row)
    lines = ['<table><tr><th>iter</th><th class="l">chosen</th><th>resource</th><th>val ' + html.escape(metric)
             + '</th><th class="l">runner-up</th><th>margin</th><th>proposals</th><th>screened out</th>'
             "<th>failed</th><th>seconds</th></tr>"]
    for row in history:
        i = int(row["iteration"])
        rows = by_iteration.get(i, [])
        # With netadapt.refine the pick was made among the refined proposals, on their longer fine-tune's score.
        stage = "refined" if any(r["status"] == "refined" for r in rows) else "done"
        done = sorted((r for r in rows if r["status"] == stage and r.get("score") is not None),
                      key=lambda r: float(r["score"]), reverse=True)
        runner = next((r for r in done if not (r["group"] == row["group"] and int(r["width"]) == int(row["width"]))),
                      None)
        margin = float(row["score"]) - float(runner["score"]) if runner is not None else None
        runner_text = html.escape(_cut(runner["group"], runner["width"])) if runner is not None else "-"
        count = {s: sum(r["status"] == s for r in rows) for s in ("screened_out", "failed", "unconfirmed")}
        lines.append(
            f'<tr title="iteration {i}: {html.escape(_cut(row["group"], row["width"]))}">'
            f'<td>{i}</td><td class="l">{html.escape(_cut(row["group"], row["width"]))}</td>'
            f'<td>{_num(float(row["resource"]), 4)}</td><td>{_num(row.get(f"val_{metric}"))}</td>'
            f'<td class="l">{runner_text}</td>'
            f"<td>{_num(margin)}</td><td>{len(rows)}</td><td>{count['screened_out'] + count['unconfirmed']}</td>"
            f"<td>{count['failed']}</td><td>{_num(row.get('seconds'), 1)}</td></tr>")
    lines.append("</table>")
    details = []
    for i, rows in sorted(by_iteration.items()):
        cells = "".join(
            f'<tr class="{html.escape(str(r["status"]))}"><td class="l">{html.escape(str(r["group"]))}</td>'
            f'<td>{r["width"]}</td><td>{_num(r.get("resource"), 4)}</td><td class="l">{html.escape(str(r["status"]))}'
            f'</td><td>{_num(r.get("screen_score"))}</td><td>{_num(r.get("score"))}</td>'
            f'<td class="l">{html.escape(str(r.get("error") or ""))[:120]}</td></tr>'
            for r in sorted(rows, key=lambda r: -(float(r["score"]) if r.get("score") is not None else -9e9)))
        details.append(f"<details><summary>iteration {i}: {len(rows)} proposals</summary><table><tr>"
                       '<th class="l">group</th><th>width</th><th>resource</th><th class="l">status</th>'
                       '<th>screen score</th><th>score</th><th class="l">error</th></tr>' + cells
                       + "</table></details>")
    return "".join(lines) + "".join(details)


def _baselines(summary: dict | None, metric: str) -> str:
    rows = (summary or {}).get("uniform_baseline") or []
    if not rows:
        return '<p class="muted">The run has no uniform baselines (netadapt.uniform_baseline).</p>'
    cells = "".join(f"<tr><td>{_num(r.get('scale'), 2)}</td><td>{_num(r.get('resource'), 4)}</td>"
                    f"<td>{_num(r.get(f'val_{metric}'))}</td></tr>" for r in rows)
    return ("<p>Every layer shrunk by the same factor, given one short-term fine-tune, scored on val (the "
            "trajectory draws them on the same axes).</p><table><tr><th>scale</th><th>resource</th>"
            f"<th>val {html.escape(metric)}</th></tr>{cells}</table>")


def _environment(run_dir: Path) -> str:
    env = _read_json(run_dir / "env.json") or {}
    shown = {k: (v.get("description", v) if isinstance(v, dict) else v) for k, v in env.items()}
    rows = "".join(f'<tr><td class="l">{html.escape(str(k))}</td><td class="l">{html.escape(str(v))}</td></tr>'
                   for k, v in shown.items())
    table_note = ""
    config = run_dir / "config.yaml"
    if config.is_file():
        import yaml

        cfg = yaml.safe_load(config.read_text(encoding="utf-8")) or {}
        table = (cfg.get("resource") or {}).get("table")
        if table:
            fidelity = _read_json(Path(str(table)).with_name(Path(str(table)).stem + "-fidelity.json"))
            table_note = f"<p>Latency table: <code>{html.escape(str(table))}</code>"
            if fidelity:
                summary = fidelity.get("summary", fidelity)
                keys = [k for k in ("mape", "within_10pct", "spearman") if k in summary]
                table_note += " (fidelity: " + ", ".join(f"{k} {_num(summary[k], 3)}" for k in keys) + ")"
            table_note += "</p>"
    summary = _read_json(run_dir / "summary.json") or {}
    device = summary.get("table_device")
    if device is not None:
        same = {True: "this machine", False: "another device than this machine", None: "its own target"}
        table_note += (f'<p data-key="table_device">The table was measured on '
                       f'{html.escape(str(device["measured_on"]))}: {same[device.get("same_device")]} '
                       f'(this machine: {html.escape(str(device["this_machine"]))}).'
                       + (f" {html.escape(device['origin'])}." if device.get("origin") else "") + "</p>")
    return f"<table>{rows}</table>{table_note}"


def _warnings(summary: dict | None, proposals: list[dict]) -> str:
    items = []
    if summary is None:
        items.append("the run is unfinished")
    elif summary.get("budget_met") is False:
        items.append(f"budget not met: {summary.get('stop_reason', '')}")
    note = ((summary or {}).get("table_device") or {}).get("note")
    if note:
        items.append(note)
    failed = [r for r in proposals if r["status"] == "failed"]
    if failed:
        items.append(f"{len(failed)} proposals failed (first: {failed[0]['group']}: {failed[0].get('error', '')})")
    unconfirmed = sum(r["status"] == "unconfirmed" for r in proposals)
    if unconfirmed:
        items.append(f"{unconfirmed} proposals' savings were not confirmed by measurement (resource.confirm)")
    if summary is not None and summary.get("latency_before_ms") and summary.get("resource_before"):
        if summary.get("unit") == "ms":
            predicted = summary["resource_before"] / max(summary["resource_after"], 1e-12)
            measured = summary["latency_before_ms"] / summary["latency_after_ms"]
            if abs(measured / predicted - 1) > 0.15:
                items.append(f"the measured speedup ({measured:.2f}x) differs from the oracle's ({predicted:.2f}x) "
                             "by more than 15%: noisy timing, or a table that does not describe this machine")
    if not items:
        return '<p class="muted">None.</p>'
    return "<ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in items) + "</ul>"


def render_report(run_dir: str | Path) -> str:
    """The report page of `run_dir`, as HTML text."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise RunError(f"{run_dir}: not a run directory (no config.yaml); give the folder netadapt run wrote")
    summary = _read_json(run_dir / "summary.json")
    history = read_rows(run_dir / "history.csv")
    proposals = read_rows(run_dir / "proposals.csv")
    metric = summary["metric"] if summary else next(
        (k[4:] for k in (history[0] if history else {}) if k.startswith("val_")), "metric")
    wall = sum(float(r.get("seconds") or 0) for r in history)
    title = html.escape(run_dir.name)
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>netadapt run {title}</title>"
             f"<style>{_STYLE}</style><script>{_SCRIPT}</script></head><body>",
             f"<h1>netadapt run: {title}</h1>",
             f"<p class='muted'>{html.escape(verdict_line(run_dir))}; {wall / 60:.1f} min in the "
             f"iterations</p>",
             "<h2>Verdict</h2>", _verdict(summary, history),
             "<h2>Figures</h2>", "".join(_image(run_dir / name, caption) for name, caption in FIGURES),
             "<h2>Iterations: what each chose and what it passed over</h2>", _iterations(history, proposals, metric),
             "<h2>Baselines</h2>", _baselines(summary, metric),
             "<h2>Environment</h2>", _environment(run_dir),
             "<h2>Warnings</h2>", _warnings(summary, proposals),
             "</body></html>"]
    return "\n".join(parts)


def write_report(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Write `run_dir`'s report (default RUN_DIR/report.html) atomically and return its path."""
    path = Path(out) if out else Path(run_dir) / "report.html"
    write_bytes_atomic(path, render_report(run_dir).encode("utf-8"))
    return path


def write_index(folder: str | Path, out: str | Path | None = None) -> Path:
    """An index page of every run directly under `folder`: its verdict line, linking its report (written now)."""
    folder = Path(folder)
    runs = sorted(p for p in folder.iterdir() if (p / "config.yaml").is_file()) if folder.is_dir() else []
    if not runs:
        raise RunError(f"{folder}: no run directories in it (folders with a config.yaml); give a run directory "
                       "or a folder of them")
    items = []
    for run in runs:
        write_report(run)
        items.append(f'<li><a href="{html.escape(run.name)}/report.html">{html.escape(run.name)}</a>: '
                     f"{html.escape(verdict_line(run))}</li>")
    page = (f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>netadapt runs in "
            f"{html.escape(folder.name)}</title><style>{_STYLE}</style></head><body><h1>Runs in "
            f"{html.escape(str(folder))}</h1><ul>{''.join(items)}</ul></body></html>")
    path = Path(out) if out else folder / "index.html"
    write_bytes_atomic(path, page.encode("utf-8"))
    return path


def _cut(group: str, width) -> str:
    """An iteration's cut in words: 'encoder.4 -> 208', or for a spread step 'every group (spread step)'."""
    return "every group (spread step)" if is_spread(str(group)) else f"{group} -> {width}"
