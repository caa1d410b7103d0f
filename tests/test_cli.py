"""The `netadapt` command line: profile output and one-line errors with exit code 2."""

import json
import subprocess
import sys

import pytest

from netadapt.app.cli import main


def test_profile_json_has_the_documented_keys(repo_root, capsys):
    assert main(["profile", f"{repo_root}/experiments/fastdepth-paper-pruned.yaml", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) == {"total", "encoder", "decoder", "layers", "resource"}
    assert report["total"] == {"weights": 1343664, "macs": 366393384}
    assert report["encoder"]["macs"] + report["decoder"]["macs"] == report["total"]["macs"]
    assert set(report["layers"][0]) == {"name", "type", "in_channels", "out_channels", "weights", "macs"}
    assert report["resource"] == {"macs": 366393384.0, "unit": "MACs"}


def test_profile_oracle_option_picks_the_resource(repo_root, capsys):
    assert main(["profile", f"{repo_root}/experiments/fastdepth.yaml", "--json", "--oracle", "params"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["resource"] == {"params": float(report["total"]["weights"]), "unit": "weights"}


def test_profile_table(repo_root, capsys):
    assert main(["profile", f"{repo_root}/experiments/fastdepth.yaml"]) == 0
    out = capsys.readouterr().out
    assert "encoder.13.pw.conv" in out
    assert "total    weights    3.933 M   MACs  736.659 M" in out


def test_set_overrides_reach_the_model(repo_root, capsys):
    assert main(["profile", f"{repo_root}/experiments/fastdepth.yaml", "--json",
                 "--set", "model.encoder=resnet18", "--set", "model.skip=none", "--set", "model.checkpoint=null",
                 "--oracle", "macs"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["encoder"]["weights"] == pytest.approx(11.7e6, rel=0.01)


def test_profile_of_a_checkpoint_profiles_its_pruned_widths(repo_root, tmp_path, capsys):
    from netadapt import create_model, load_config
    from netadapt.runs.checkpoint import save_checkpoint

    cfg = load_config(f"{repo_root}/experiments/fastdepth-paper-pruned.yaml")
    save_checkpoint(tmp_path / "final.pt", create_model(cfg), cfg.model)
    assert main(["profile", f"{repo_root}/experiments/fastdepth.yaml", "--json", "--oracle", "macs",
                 "--checkpoint", str(tmp_path / "final.pt")]) == 0
    pruned = json.loads(capsys.readouterr().out)
    assert main(["profile", f"{repo_root}/experiments/fastdepth-paper-pruned.yaml", "--json", "--oracle", "macs"]) == 0
    assert pruned["total"] == json.loads(capsys.readouterr().out)["total"]
    assert pruned["total"]["macs"] < 0.6 * 736_659_000


def test_profile_names_the_target_a_table_prices(repo_root, capsys):
    assert main(["profile", f"{repo_root}/experiments/fastdepth-tx2.yaml", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["target"] == "tx2-gpu: tvm (estimated)"
    assert report["resource"] == {"lut": pytest.approx(8.9275, abs=1e-4), "unit": "ms"}
    assert main(["profile", f"{repo_root}/experiments/fastdepth-tx2.yaml"]) == 0
    assert "resource (lut, target tx2-gpu: tvm (estimated)): 8.928 ms" in capsys.readouterr().out


def test_the_shipped_upconv_table_prices_the_upconv_fastdepth(repo_root, capsys):
    assert main(["profile", f"{repo_root}/experiments/fastdepth.yaml", "--json", "--set", "model.decoder=upconv",
                 "--set", "model.checkpoint=null",
                 "--set", f"resource.table={repo_root}/latency_tables/fastdepth-upconv-ort-cpu-2t.csv"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["target"] == "cpu: onnxruntime 1.32.0, 2 threads, measured"
    assert 15.0 < report["resource"]["lut"] < 35.0  # the reference UpConv measured 24.5 ms in the table's validation


def test_profile_answers_with_weights_and_macs_where_the_table_cannot_price(repo_root, capsys):
    argv = ["profile", f"{repo_root}/experiments/fastdepth-quick.yaml", "--set", "model.checkpoint=null",
            "--set", "input_size=[128, 128]",
            "--set", f"resource.table={repo_root}/latency_tables/fastdepth-ort-cpu-2t.csv"]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert "total    weights    3.933 M   MACs" in captured.out
    assert "resource (lut): not priced (the reason is printed below)" in captured.out
    assert captured.err.count("\n") == 1 and "table built for input_size=[224, 224]" in captured.err
    assert "rebuild it with netadapt build-lut CONFIG on the target" in captured.err
    assert main(argv + ["--json"]) == 2
    report = json.loads(capsys.readouterr().out)
    assert report["total"]["weights"] == 3933088 and report["resource"]["lut"] is None
    assert "input_size" in report["resource"]["error"]


WIDTHS = "[16, 56, 88, 120, 144, 256, 408, 376, 272, 288, 296, 328, 480, 512, 200, 256, 120, 64, 16]"


@pytest.mark.parametrize("text,sets,message", [
    ("model:\n  name: segnet\n", [], "model.name: unknown model 'segnet' (registered: fastdepth, unet)"),
    ("model:\n  encoder: vgg\n", [], "model.encoder: unknown value 'vgg' (allowed: mobilenet, resnet18, resnet50)"),
    ("{}", ["model.decoder=bilinear"],
     "model.decoder: unknown value 'bilinear' (allowed: nnconv5, upconv, upproj, deconv5)"),
    ("modle: {}\n", [], "modle: unknown key (allowed under the top level: name, seed, device, input_size, model, "
                        "data, resource, task, pretrain, netadapt, executor)"),
    (f"model:\n  widths: {WIDTHS}\n", [],
     "model.widths: skip-add joins encoder block 1 to decoder block 4, so widths[1] and widths[17] must be equal, "
     "got 56 and 64"),
    ("model:\n  widths: [32, 64]\n", [],
     "model.widths: expected 19 widths (encoder blocks 0-13, then decoder blocks 1-5), got 2"),
])
def test_bad_input_is_one_line_and_exit_2(write_yaml, capsys, text, sets, message):
    path = write_yaml(text)
    argv = ["profile", path] + [a for s in sets for a in ("--set", s)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == f"netadapt: error: {path}: {message}\n"


def test_missing_config_file(capsys, tmp_path):
    assert main(["profile", str(tmp_path / "none.yaml")]) == 2
    assert capsys.readouterr().err == f"netadapt: error: {tmp_path / 'none.yaml'}: config file not found\n"


def test_malformed_yaml_file(write_yaml, capsys):
    path = write_yaml("model:\n  encoder: [mobilenet\n")
    assert main(["profile", path]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"netadapt: error: {path}: malformed YAML (") and err.count("\n") == 1


def test_console_script_exit_code_and_no_traceback(write_yaml):
    path = write_yaml("model:\n  encoder: vgg\n")
    proc = subprocess.run([sys.executable, "-m", "netadapt.app.cli", "profile", path], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


def test_debug_shows_the_traceback(write_yaml):
    path = write_yaml("model:\n  encoder: vgg\n")
    proc = subprocess.run([sys.executable, "-m", "netadapt.app.cli", "--debug", "profile", path],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "Traceback" in proc.stderr


@pytest.mark.parametrize("text,message", [
    ("resource: {budget: 1.5}\n", "resource.budget: 1.5 is not a fraction in (0, 1]; a budget above 1 would grow "
                                  "the network. For an absolute budget give the unit, e.g. '5 ms' or '0.37 GMACs'"),
    ("netadapt: {granularity: 0}\n", "netadapt.granularity: must be at least 1, got 0"),
    ("resource: {oracle: flops}\n", "resource.oracle: unknown oracle 'flops' (registered: latency, lut, macs, "
                                    "params)"),
])
def test_run_refuses_bad_configs_in_one_line(write_yaml, capsys, tmp_path, text, message):
    path = write_yaml(text)
    assert main(["run", path, "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err == f"netadapt: error: {path}: {message}\n"
    assert not (tmp_path / "run").exists()


def test_run_with_a_missing_table(write_yaml, capsys, tmp_path):
    path = write_yaml("resource: {oracle: lut, table: nowhere/table.csv}\n")
    assert main(["run", path, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("netadapt: error: ") and "nowhere/table.csv" in err and err.count("\n") == 1


def test_run_with_an_unreachable_budget(write_yaml, capsys, tmp_path):
    path = write_yaml("input_size: [64, 64]\nresource: {budget: 0.01}\npretrain: {steps: 0}\n"
                      "netadapt: {initial_reduction: 0.5, decay: 0.99}\n")
    assert main(["run", path, "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err.startswith(
        "netadapt: error: resource.budget: not reachable: the smallest network (every group at 8 channels) costs")


def test_a_run_above_its_budget_exits_3_and_says_so(write_yaml, capsys, tmp_path, monkeypatch):
    import netadapt.app.run
    from netadapt.app.cli import BUDGET_NOT_MET

    summary = {"oracle": "macs", "unit": "MACs", "resource_before": 100.0, "resource_after": 80.0, "budget": 75.0,
               "budget_met": False, "stop_reason": "netadapt.max_iterations (3) reached", "iterations": 3,
               "test_before": {"delta1": 0.8}, "test_after": {"delta1": 0.7}}

    class Result:
        pass

    result = Result()
    result.summary = summary
    monkeypatch.setattr(netadapt.app.run, "run_experiment", lambda *args, **kwargs: result)
    path = write_yaml("input_size: [64, 64]\n")
    assert main(["run", path, "--out", str(tmp_path / "run")]) == BUDGET_NOT_MET == 3
    captured = capsys.readouterr()
    assert "BUDGET NOT MET: netadapt.max_iterations (3) reached" in captured.out
    assert captured.err == ("netadapt: the run finished above its budget (netadapt.max_iterations (3) reached); "
                            "exit status 3\n")


def test_groups_lists_fastdepths_sixteen_groups_with_the_skip_pairs_coupled(repo_root, capsys):
    assert main(["groups", f"{repo_root}/experiments/fastdepth.yaml", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    groups = {g["name"]: g for g in report["groups"]}
    assert report["prunable"] == 16 and report["refused"] is None and len(groups) == 16
    skip = groups["encoder.1+decoder.4"]
    roles = {layer["module"]: layer["role"] for layer in skip["layers"]}
    # Both sides of the additive skip produce the group's channels; each side's consumers take them.
    assert roles["encoder.1.pw.conv"] == roles["decoder.4.conv.pw.conv"] == "produces"
    assert roles["encoder.2.dw.conv"] == roles["decoder.5.conv.dw.conv"] == "depthwise"
    assert roles["encoder.2.pw.conv"] == roles["decoder.5.conv.pw.conv"] == "consumes"
    assert skip["width"] == 64 and skip["status"] == "prunable"
    assert main(["groups", f"{repo_root}/experiments/fastdepth.yaml"]) == 0
    table = capsys.readouterr().out
    assert "16 channel groups, 16 prunable" in table and "encoder.1+decoder.4" in table


def test_groups_shows_what_exclude_leaves_out_and_refuses_a_pattern_that_names_nothing(repo_root, capsys):
    config = f"{repo_root}/experiments/fastdepth.yaml"
    assert main(["groups", config, "--json", "--set", "netadapt.exclude=[decoder.*]"]) == 0
    report = json.loads(capsys.readouterr().out)
    excluded = {g["name"]: g["reason"] for g in report["groups"] if g["status"] == "excluded"}
    # Every skip pair touches a decoder layer, and so does the encoder's last group (decoder.1 consumes it).
    assert excluded["encoder.1+decoder.4"] == "netadapt.exclude: 'decoder.*'"
    assert set(excluded) == {"encoder.1+decoder.4", "encoder.3+decoder.3", "encoder.5+decoder.2", "encoder.13",
                             "decoder.1", "decoder.5"}
    assert report["prunable"] == 10
    assert main(["groups", config, "--set", "netadapt.exclude=[head.*]"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("netadapt: error: netadapt.exclude: 'head.*' names no layer of the model;")
