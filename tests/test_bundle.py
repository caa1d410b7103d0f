"""The measuring bundle: written here, measured by its script with only onnxruntime and numpy, imported back."""

import json
import subprocess
import sys

import pytest

from netadapt.errors import ConfigError
from netadapt.latency.build_lut import BuildOptions, import_measurements, model_template, reference_widths, write_bundle
from netadapt.latency.table import LatencyTable
from netadapt.oracles.lut import LutOracle
from netadapt.runs.config import config_from_dict

WIDTHS = [8, 16, 16, 16, 16, 16, 16, 16, 16, 16, 16, 16, 16, 16, 16, 16, 16, 16, 8]


@pytest.fixture(scope="module")
def measured_bundle(tmp_path_factory):
    cfg = config_from_dict({"name": "tiny", "input_size": [32, 32], "model": {"name": "fastdepth", "widths": WIDTHS}})
    opts = BuildOptions(threads=1, calibration_networks=8)
    folder = write_bundle(cfg, opts, tmp_path_factory.mktemp("bundle"))
    # a fake torch and netadapt that fail on import prove the script needs neither
    blocker = tmp_path_factory.mktemp("blocker")
    for name in ("torch", "netadapt"):
        (blocker / f"{name}.py").write_text(f"raise ImportError('{name} must not be needed on the device')\n")
    out = folder / "measured.csv"
    subprocess.run([sys.executable, str(folder / "measure.py"), "--threads", "1", "--out", str(out),
                    "--warmup", "1", "--repeats", "3", "--rounds", "1"],
                   check=True, capture_output=True, env={"PYTHONPATH": str(blocker), "PATH": "/usr/bin:/bin"})
    return cfg, folder, out


def test_bundle_holds_blocks_networks_manifest_and_script(measured_bundle):
    _, folder, _ = measured_bundle
    manifest = json.loads((folder / "manifest.json").read_text())
    kinds = {e["kind"] for e in manifest["entries"]}
    assert kinds == {"signature", "network"}
    assert all((folder / e["file"]).is_file() for e in manifest["entries"])
    assert (folder / "measure.py").is_file() and (folder / "README.txt").is_file()


def test_bundle_round_trip_gives_a_table_that_predicts_the_model(measured_bundle, tmp_path):
    cfg, folder, out = measured_bundle
    table, report = import_measurements(cfg, out, tmp_path / "tiny.csv")
    manifest = json.loads((folder / "manifest.json").read_text())
    assert len(table) == sum(e["kind"] == "signature" for e in manifest["entries"])
    assert report.networks == sum(e["kind"] == "network" for e in manifest["entries"])
    back = LatencyTable.read(tmp_path / "tiny.csv")
    assert back.meta.threads == 1 and back.meta.backend == "onnxruntime"
    assert "bundle" in back.meta.how
    oracle = LutOracle(back, (32, 32), model_template(cfg))
    assert oracle.predict_widths(reference_widths(cfg)) > 0


def test_import_of_a_file_without_the_header_is_an_error(tmp_path):
    cfg = config_from_dict({"input_size": [32, 32], "model": {"name": "fastdepth", "widths": WIDTHS}})
    bad = tmp_path / "bad.csv"
    bad.write_text("kind,file\n")
    with pytest.raises(ConfigError, match="header"):
        import_measurements(cfg, bad, tmp_path / "t.csv")


def test_bundle_times_signatures_on_the_kernel_clock_and_the_import_records_it(measured_bundle, tmp_path):
    cfg, _, out = measured_bundle
    assert json.loads(out.read_text().splitlines()[0][2:])["signature_clock"] == "kernel"
    table, _ = import_measurements(cfg, out, tmp_path / "tiny.csv")
    assert LatencyTable.read(tmp_path / "tiny.csv").meta.signature_clock == "kernel"
