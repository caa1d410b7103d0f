"""Every script in benchmarks/ (and benchmarks/studies/) runs with the installed package and nothing else on the
path: `--help` exits 0, from a folder outside the repository, with PYTHONPATH cleared.

The default test runs each script's `--help` as `python SCRIPT --help` would (its own folder first on sys.path,
`__name__ == "__main__"`), all in one child process, so torch is imported once; the slow one starts a process per
script."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
SCRIPTS = sorted(BENCHMARKS.glob("*.py"))
STUDIES = sorted((BENCHMARKS / "studies").glob("*.py"))

# Runs each script given on its command line as `python SCRIPT --help` would, in this one process; prints
# {script: [exit code, whether it printed a usage line, the tail of its output]} as JSON.
DRIVER = r"""
import contextlib, io, json, runpy, sys, traceback

results = {}
for script in sys.argv[1:]:
    out = io.StringIO()
    sys.argv = [script, "--help"]
    sys.path.insert(0, script.rsplit("/", 1)[0])
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            runpy.run_path(script, run_name="__main__")
        code = "no exit: --help did not end the script"
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else str(exc.code))
    except BaseException:
        code = traceback.format_exc(limit=-3)
    finally:
        sys.path.pop(0)
    text = out.getvalue()
    results[script] = [code, "usage:" in text, text[-600:]]
print(json.dumps(results))
"""


def clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSTARTUP", "PYTHONHOME")}
    return {**env, "PYTHONWARNINGS": "ignore", "MPLBACKEND": "Agg"}


@pytest.fixture(scope="module")
def helped(tmp_path_factory) -> dict[str, list]:
    folder = tmp_path_factory.mktemp("outside-the-repository")
    proc = subprocess.run([sys.executable, "-c", DRIVER, *map(str, SCRIPTS + STUDIES)], cwd=folder, env=clean_env(),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_there_are_benchmarks_and_studies_to_check():
    assert len(SCRIPTS) >= 10 and len(STUDIES) >= 10
    assert not (BENCHMARKS / "__init__.py").exists()  # scripts, not a package another script could import


@pytest.mark.parametrize("script", SCRIPTS + STUDIES, ids=lambda p: str(p.relative_to(BENCHMARKS)))
def test_help_exits_zero_with_the_installed_package_alone(helped, script):
    code, usage, output = helped[str(script)]
    assert code == 0, output
    assert usage, output


@pytest.mark.slow
def test_help_exits_zero_as_its_own_process(tmp_path):
    def help_of(script: Path) -> tuple[Path, int, str]:
        proc = subprocess.run([sys.executable, str(script), "--help"], cwd=tmp_path, env=clean_env(),
                              capture_output=True, text=True, timeout=300)
        return script, proc.returncode, proc.stdout + proc.stderr

    with ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2)) as pool:
        answers = pool.map(help_of, SCRIPTS + STUDIES)
        failed = [(str(s.relative_to(BENCHMARKS)), rc, out[-400:]) for s, rc, out in answers if rc != 0]
    assert not failed


def test_the_ship_bracket_reads_each_uniform_network_at_its_latency_ratio_to_the_final_within_a_sitting():
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_ship_bracket", BENCHMARKS / "bench_ship_bracket.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    # reference, final, uniform, second: in every sitting the uniform network runs 5% faster than the final and the
    # second 5% slower, while whole sittings run at 6 to 12 ms
    ms = [[20.0, 10.0, 9.5, 10.5], [12.0, 6.0, 5.7, 6.3], [24.0, 12.0, 11.4, 12.6]]
    row = bench.reading({"netadapt_test": 0.80, "ms": ms,
                         "uniform": [{"scale": 0.70, "test": 0.78}, {"scale": 0.74, "test": 0.79}]})
    assert row["uniform_over_final"] == pytest.approx(0.95) and row["second_over_final"] == pytest.approx(1.05)
    assert row["bracketed"] and row["uniform_at_final_latency"] == pytest.approx(0.785)
    assert row["netadapt_minus_uniform"] == pytest.approx(0.015)
    assert row["speedup"] == pytest.approx(2.0)


def test_the_ship_bracket_names_the_groups_where_the_uniform_curve_jumps():
    import importlib.util

    import torch
    from toys import TinyEncoderDecoder

    from netadapt.pruning.uniform import uniformly_pruned

    spec = importlib.util.spec_from_file_location("bench_ship_bracket", BENCHMARKS / "bench_ship_bracket.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    example = torch.zeros(1, 3, 16, 16)
    reference = TinyEncoderDecoder(width=16)  # groups of 16 (enc1 with the head's input) and 32 channels
    first, near, past = (uniformly_pruned(reference, example, f, 8, 8) for f in (0.8, 0.78, 0.7))
    assert bench.cliff(first, near, example) == ""  # 16 and 24 channels both times
    assert bench.cliff(first, past, example) == "enc1.0+dec1.0 16 -> 8"
