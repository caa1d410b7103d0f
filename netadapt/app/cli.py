"""The `netadapt` command line. Errors are one line on stderr; exit 2 for bad input, 1 for a failed run, 3 for a
run that finished above its budget.

SIGINT and SIGTERM stop a command cleanly (exit 128 + the signal number: 130, 143); `netadapt run` then says
how to resume. `netadapt run` holds its run directory's lock (run.lock) while it runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path
from typing import Callable

from netadapt import __version__
from netadapt.errors import NetadaptError
from netadapt.interrupt import exit_code, handle_signals

__all__ = ["main", "build_parser", "BUDGET_NOT_MET"]

BUDGET_NOT_MET = 3  # `netadapt run` finished, wrote every output, but its network is above the budget


def _add_set(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key (dotted path, YAML value), e.g. --set model.encoder=resnet18")


def _cmd_profile(args: argparse.Namespace) -> int:
    from netadapt.app.profile import format_profile, profile_config, profile_error
    from netadapt.runs.config import load_config

    cfg = load_config(args.config, args.overrides)
    if args.checkpoint:
        from netadapt.app.reference import model_config_of_checkpoint

        cfg = model_config_of_checkpoint(cfg, args.checkpoint)  # its widths: a pruned network profiles as it is
    report = profile_config(cfg, oracle=args.oracle)
    if args.json:
        print(json.dumps(report))
    else:
        print(format_profile(report, title=f"{args.config}  ({cfg.model.name}, input {list(cfg.input_size)})"))
    note = (report.get("table_device") or {}).get("note")
    if note:
        print(f"netadapt: note: {note}", file=sys.stderr)
    if profile_error(report) is not None:  # weights and MACs printed; the resource could not be priced
        print(f"netadapt: error: {profile_error(report)}", file=sys.stderr)
        return NetadaptError.exit_code
    return 0


def _cmd_groups(args: argparse.Namespace) -> int:
    from netadapt.app.groups import format_groups, groups_of_config
    from netadapt.runs.config import load_config

    cfg = load_config(args.config, args.overrides)
    report = groups_of_config(cfg)
    if args.json:
        print(json.dumps(report.to_json()))
    else:
        print(format_groups(report, f"{args.config}  ({cfg.model.factory or cfg.model.name}, input "
                                    f"{list(cfg.input_size)})"))
    if report.refused is not None:
        print(f"netadapt: error: {report.refused}", file=sys.stderr)
        return NetadaptError.exit_code
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from netadapt.app.report import write_index, write_report
    from netadapt.errors import RunError

    path = Path(args.run_dir)
    if (path / "config.yaml").is_file():
        print(f"wrote {write_report(path, args.out)}")
    elif path.is_dir():
        print(f"wrote {write_index(path, args.out)}")
    else:
        raise RunError(f"{path}: no such run directory")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from netadapt.app.reference import train_reference
    from netadapt.runs.config import load_config

    cfg = load_config(args.config, args.overrides)
    out = args.out or f"runs/{cfg.name}/reference"
    summary = train_reference(cfg, out, resume=args.resume)
    scores = ", ".join(f"{name} {value:.3f}" for name, value in summary["val"].items())
    print(f"trained {summary['steps']} steps in {summary['seconds']:.0f} s ({summary['images_per_s']:.1f} img/s); "
          f"val {scores}")
    print(f"checkpoint: {out}/model.pt")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from netadapt.app.reference import evaluate_checkpoint
    from netadapt.runs.config import load_config

    cfg = load_config(args.config, args.overrides)
    metrics = evaluate_checkpoint(cfg, args.checkpoint, split=args.split, runtime=args.runtime)
    if args.json:
        print(json.dumps(metrics))
    else:
        where = f" under {metrics.pop('runtime')}" if "runtime" in metrics else ""
        print(f"{args.checkpoint} on the {args.split} split{where}:")
        for key, value in metrics.items():
            print(f"  {key:<7} {value:.4f}")
    return 0


def _shape_space(cfg):
    """The pruned shapes a table for `cfg` covers: by model.widths where the config rebuilds them, else by the
    model's channel groups (any model the engine can prune)."""
    import torch

    from netadapt.latency.shapes import config_space
    from netadapt.pruning.shapes import group_space
    from netadapt.runs.checkpoint import create_model

    space = config_space(cfg)
    if space is not None:
        return space
    model = create_model(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, checkpoint=None)))
    return group_space(model, torch.zeros(1, 3, *cfg.input_size))


def _cmd_build_lut(args: argparse.Namespace) -> int:
    from netadapt.latency.build_lut import BuildOptions, build_table, import_measurements, write_bundle
    from netadapt.plugins.runtimes import get_runtime
    from netadapt.runs.config import load_config

    cfg = load_config(args.config, args.overrides)
    opts = BuildOptions.from_config(cfg, backend=args.backend, device=args.device, threads=args.threads)
    get_runtime(opts.backend)  # an unknown or uninstalled runtime is refused before anything is timed
    log = (lambda msg: None) if args.json else (lambda msg: print(msg, file=sys.stderr, flush=True))
    space = _shape_space(cfg)
    if args.bundle:
        folder = write_bundle(cfg, opts, args.bundle, space)
        print(f"wrote bundle {folder}: run 'python3 measure.py --threads {opts.threads}' there, then "
              f"'netadapt build-lut {args.config} --import measured.csv'")
        return 0
    if args.import_csv:
        table, report = import_measurements(cfg, args.import_csv, args.out, opts, space)
    else:
        table, report = build_table(cfg, opts, args.out, progress=log, space=space)
    log(f"table {report.table_path}: {report.signatures} signatures ({report.measured} measured, "
        f"{report.reused} reused), calibrated on {report.networks} networks "
        f"(fit MAPE {report.calibration.fit_mape or 0:.1%}) in {report.seconds:.0f} s")
    if not args.validate:
        if args.json:
            print(json.dumps({"table": report.table_path, "signatures": report.signatures,
                              "measured": report.measured, "seconds": round(report.seconds, 1)}))
        return 0
    from pathlib import Path

    from netadapt.io import write_json_atomic
    from netadapt.latency.fidelity import format_fidelity, plot_fidelity, result_to_json, validate_table

    result = validate_table(cfg, table, args.validate, opts, progress=log, space=space)
    stem = Path(report.table_path).with_suffix("")
    plot_fidelity(result, f"{stem}-fidelity.png", title=f"{cfg.name}: {opts.backend}, {opts.threads} threads")
    write_json_atomic(f"{stem}-fidelity.json", result_to_json(result))
    log(f"fidelity report: {stem}-fidelity.json, plot {stem}-fidelity.png")
    if args.json:
        print(json.dumps(result.summary()))
    else:
        print(format_fidelity(result))
    return 0


def _resume_command(args: argparse.Namespace, out: Path) -> str:
    argv = ["netadapt", "run", args.config, "--out", str(out), "--resume"]
    argv += [part for item in args.overrides for part in ("--set", item)]
    return " ".join(shlex.quote(part) for part in argv)


def _cmd_run(args: argparse.Namespace) -> int:
    from netadapt.app.run import format_summary, run_experiment
    from netadapt.io import WriteFailed
    from netadapt.runs.config import load_config
    from netadapt.runs.lock import RunLock

    cfg = load_config(args.config, args.overrides)
    out = Path(args.out or f"runs/{cfg.name}")
    created = not out.exists()
    lock = RunLock(out)
    try:
        with lock:
            if lock.taken_over is not None:
                print(f"netadapt: note: took over the lock of {lock.taken_over.describe()}, which is no longer "
                      f"running", file=sys.stderr)
            result = run_experiment(cfg, out, resume=args.resume, force=args.force)
    except KeyboardInterrupt as err:
        by = f" by {err.signal_name}" if hasattr(err, "signal_name") else ""
        if (out / "config.yaml").is_file():
            print(f"netadapt: interrupted{by}; the run stopped cleanly, resume it with: "
                  f"{_resume_command(args, out)}", file=sys.stderr)
        else:
            print(f"netadapt: interrupted{by} before the run started; nothing to resume", file=sys.stderr)
        return exit_code(err)
    except WriteFailed as err:
        raise WriteFailed(f"{err} (resume with: {_resume_command(args, out)})", err.errno) from None
    finally:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # refused before writing anything: leave no empty directory behind
    print(format_summary(result.summary, out))
    if result.summary.get("budget_met") is False:
        print(f"netadapt: the run finished above its budget ({result.summary['stop_reason']}); exit status "
              f"{BUDGET_NOT_MET}", file=sys.stderr)
        return BUDGET_NOT_MET
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from netadapt.app.plots import plot_run

    for path in plot_run(args.run_dir, args.what, args.out):
        print(path)
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from netadapt.app.export import export_checkpoint

    path = export_checkpoint(args.checkpoint, args.onnx)
    print(path)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="netadapt", description="Hardware-aware NetAdapt channel pruning.")
    parser.add_argument("--version", action="version", version=f"netadapt {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_run(sub)
    _add_plot(sub)
    _add_report(sub)
    _add_export(sub)
    _add_profile(sub)
    _add_groups(sub)
    _add_build_lut(sub)
    _add_train(sub)
    _add_eval(sub)
    return parser


def _add_run(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("run", help="prune the configured network with NetAdapt")
    p.add_argument("config", help="experiment YAML file")
    p.add_argument("--out", default=None, help="run directory (default: runs/NAME)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from where it stopped")
    p.add_argument("--force", action="store_true", help="start over in an existing run directory")
    _add_set(p)
    p.set_defaults(func=_cmd_run)


def _add_plot(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("plot", help="draw a run's channel profile and trajectory")
    p.add_argument("run_dir", help="run directory")
    p.add_argument("--what", default="all", choices=["channels", "trajectory", "examples", "all"])
    p.add_argument("--out", default=None, help="output PNG (with --what channels or trajectory)")
    p.set_defaults(func=_cmd_plot)


def _add_report(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("report", help="write a run's report.html (one self-contained page), or an index of the "
                                      "runs in a folder")
    p.add_argument("run_dir", help="a run directory, or a folder of them (then RUN_DIR/index.html)")
    p.add_argument("--out", default=None, help="output HTML file (default: RUN_DIR/report.html or index.html)")
    p.set_defaults(func=_cmd_report)


def _add_export(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("export", help="write a checkpoint as an ONNX model")
    p.add_argument("checkpoint", help="checkpoint file (final.pt, ...)")
    p.add_argument("--onnx", required=True, help="output .onnx path")
    p.set_defaults(func=_cmd_export)


def _add_profile(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("profile", help="per-layer weights and MACs of the configured model, and its resource")
    p.add_argument("config", help="experiment YAML file")
    _add_set(p)
    p.add_argument("--oracle", default=None, help="resource oracle to report (default: resource.oracle)")
    p.add_argument("--checkpoint", default=None,
                   help="profile this checkpoint's network (a run's final.pt: its pruned widths) instead")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=_cmd_profile)


def _add_groups(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("groups", help="the channel groups of the configured model: widths, coupled layers, "
                                      "what is excluded or fixed")
    p.add_argument("config", help="experiment YAML file")
    _add_set(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=_cmd_groups)


def _add_build_lut(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("build-lut", help="measure a latency lookup table for the configured model and runtime")
    p.add_argument("config", help="experiment YAML file")
    _add_set(p)
    p.add_argument("--backend", default=None, metavar="RUNTIME",
                   help="runtime to time under: onnxruntime, openvino, torch or a plugin's (default: "
                        "resource.backend)")
    p.add_argument("--device", choices=["cpu", "cuda"], default=None, help="default: resource.device")
    p.add_argument("--threads", type=int, default=None, help="intra-op threads (default: resource.threads)")
    p.add_argument("--out", default=None, help="table path latency_tables/NAME.csv (NAME.json is written beside)")
    p.add_argument("--validate", type=int, default=0, metavar="N",
                   help="then draw N random pruned shapes, measure and predict each, report fidelity")
    p.add_argument("--json", action="store_true", help="print one JSON object (the fidelity summary with --validate)")
    p.add_argument("--bundle", default=None, metavar="DIR",
                   help="write a measuring bundle (ONNX blocks + a script needing only onnxruntime and numpy)")
    p.add_argument("--import", dest="import_csv", default=None, metavar="CSV",
                   help="build the table from the CSV a bundle's measure.py wrote")
    p.set_defaults(func=_cmd_build_lut)


def _add_train(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("train", help="train the configured network with the pretrain settings")
    p.add_argument("config", help="experiment YAML file")
    _add_set(p)
    p.add_argument("--out", default=None, help="output folder (default: runs/NAME/reference)")
    p.add_argument("--resume", action="store_true",
                   help="continue the training in --out from its last saved state (needs pretrain.eval_every)")
    p.set_defaults(func=_cmd_train)


def _add_eval(sub: "argparse._SubParsersAction") -> None:
    p = sub.add_parser("eval", help="metrics of a checkpoint on the test split")
    p.add_argument("config", help="experiment YAML file (task and data)")
    _add_set(p)
    p.add_argument("--checkpoint", required=True,
                   help="checkpoint file (model.pt, final.pt, ...), or an exported network (final.onnx)")
    p.add_argument("--split", default="test", choices=["train", "val", "test"], help="split to evaluate")
    p.add_argument("--runtime", default=None, choices=["onnxruntime", "openvino", "torch"],
                   help="score an exported .onnx under this runtime (default for a .onnx: resource.backend, "
                        "or onnxruntime); torch: the .pt in PyTorch")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_eval)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        with handle_signals():
            return func(args)
    except NetadaptError as err:
        if args.debug:
            raise
        print(f"netadapt: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt as err:
        by = f" by {err.signal_name}" if hasattr(err, "signal_name") else ""
        print(f"netadapt: interrupted{by}", file=sys.stderr)
        return exit_code(err)


if __name__ == "__main__":
    sys.exit(main())
