"""`netadapt report`: the page of a small real run, rendered in headless Chromium (skipped only without one)."""

import json
import re
import shutil
import subprocess

import pytest

from netadapt.app.cli import main
from netadapt.app.report import _num, format_resource

BROWSER = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)

RUN = """name: report-toy
input_size: [64, 64]
model:
  checkpoint: {checkpoint}
data: {{name: synthetic, train_samples: 32, val_samples: 8, test_samples: 8}}
resource: {{oracle: macs, budget: 0.85, repeats: 5, warmup: 1}}
netadapt:
  initial_reduction: 0.1
  decay: 1.0
  max_iterations: 3
  top_k: 2
  bn_batches: 1
  short_term: {{steps: 1, batch_size: 4}}
  long_term: {{steps: 1, batch_size: 4}}
  uniform_baseline: [0.8]
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, repo_root_module):
    folder = tmp_path_factory.mktemp("report")
    config = folder / "run.yaml"
    config.write_text(RUN.format(checkpoint=f"{repo_root_module}/experiments/references/fastdepth.pt"))
    assert main(["run", str(config), "--out", str(folder / "runs" / "toy")]) == 0
    return folder / "runs" / "toy"


@pytest.fixture(scope="module")
def repo_root_module():
    import os

    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _chromium(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([BROWSER, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr",
                           "--v=0", *args], capture_output=True, text=True, timeout=120)


def test_every_run_leaves_a_report_with_its_verdict_first(run_dir):
    page = (run_dir / "report.html").read_text(encoding="utf-8")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert page.index("Verdict") < page.index("Figures") < page.index("Iterations") < page.index("Environment")
    assert page.count("data:image/png;base64,") == 3  # trajectory, channels, examples: inline, no files
    assert "http://" not in page and "https://" not in page  # opens with no network
    assert ("Budget met." in page) == summary["budget_met"]


@pytest.mark.skipif(BROWSER is None, reason="no Chromium on this machine (apt-get install chromium)")
def test_the_report_renders_in_chromium_with_the_summarys_numbers(run_dir, tmp_path):
    result = _chromium("--dump-dom", (run_dir / "report.html").as_uri())
    assert result.returncode == 0, result.stderr[-2000:]
    assert ":CONSOLE" not in result.stderr, "the page logged to the console: " + result.stderr[-2000:]
    dom = result.stdout
    assert 'data-images="3 loaded, 0 broken"' in dom
    summary = json.loads((run_dir / "summary.json").read_text())
    shown = dict(re.findall(r'<span data-key="([^"]+)">([^<]*)</span>', dom))
    unit = summary["unit"]
    assert shown["resource_before"] == format_resource(summary["resource_before"], unit)
    assert shown["resource_after"] == format_resource(summary["resource_after"], unit)
    assert shown["budget"] == format_resource(summary["budget"], unit)
    assert shown["latency_before_ms"] == f"{summary['latency_before_ms']:.3f} ms"
    assert shown["latency_after_ms"] == f"{summary['latency_after_ms']:.3f} ms"
    for key, value in summary["test_after"].items():
        assert shown[f"test_after.{key}"] == _num(value)
        assert shown[f"test_before.{key}"] == _num(summary["test_before"][key])
    shot = tmp_path / "report.png"
    page = (run_dir / "report.html").as_uri()
    assert _chromium("--window-size=1200,2000", f"--screenshot={shot}", page).returncode == 0
    assert shot.stat().st_size > 10_000


def test_an_unfinished_run_gets_a_report_marked_as_such(run_dir, tmp_path):
    partial = tmp_path / "partial"
    shutil.copytree(run_dir, partial)
    for name in ("summary.json", "final.pt", "final.onnx", "examples.png"):
        (partial / name).unlink()
    assert main(["report", str(partial)]) == 0
    page = (partial / "report.html").read_text(encoding="utf-8")
    assert "Unfinished run:" in page and "examples.png: not drawn yet" in page


def test_a_folder_of_runs_gets_an_index(run_dir, capsys):
    assert main(["report", str(run_dir.parent)]) == 0
    index = (run_dir.parent / "index.html").read_text(encoding="utf-8")
    assert 'href="toy/report.html"' in index and "iterations" in index
    assert capsys.readouterr().out.strip().endswith("index.html")
