"""The package's layering holds: import-linter's contracts (pyproject.toml) are kept, a forbidden import breaks
them with a message naming it, there is no import circle, and every subpackage says what lives in it."""

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import grimp

REPO = Path(__file__).resolve().parent.parent
LINT = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", LINT, str(root / "pyproject.toml"), "--no-cache"], cwd=root,
                          capture_output=True, text=True, timeout=300)


def test_every_import_contract_is_kept():
    proc = lint_imports(REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Contracts: 8 kept, 0 broken." in proc.stdout


def inject_import(tmp_path, module: str, anchor: str, statement: str) -> tuple[subprocess.CompletedProcess, int]:
    """lint-imports on a copy of the package with `statement` inserted before `anchor` in `module` (a path under
    netadapt/): its output and the line the import landed on."""
    shutil.copytree(REPO / "netadapt", tmp_path / "netadapt", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    path = tmp_path / "netadapt" / module
    path.write_text(path.read_text().replace(anchor, f"{statement}  # noqa\n" + anchor, 1))
    line = path.read_text().splitlines().index(f"{statement}  # noqa") + 1
    return lint_imports(tmp_path), line


def test_an_import_of_a_model_family_into_the_engine_breaks_a_contract_naming_it(tmp_path):
    proc, line = inject_import(tmp_path, "pruning/engine.py", "from netadapt.pruning.groups import",
                               "from netadapt.models.fastdepth import FastDepth")
    assert proc.returncode == 1
    assert "netadapt.pruning is not allowed to import netadapt.models:" in proc.stdout
    assert f"netadapt.pruning.engine -> netadapt.models.fastdepth (l.{line})" in proc.stdout


def test_an_import_of_a_concrete_oracle_into_the_engine_breaks_a_contract_naming_it(tmp_path):
    proc, line = inject_import(tmp_path, "pruning/engine.py", "from netadapt.pruning.groups import",
                               "from netadapt.oracles.latency import LatencyOracle")
    assert proc.returncode == 1
    assert "Contracts: 7 kept, 1 broken." in proc.stdout
    broken = proc.stdout.split("Broken contracts", 1)[1]
    assert "The pruning core sees oracles only through the oracle protocol and registry" in broken
    assert "netadapt.pruning is not allowed to import netadapt.oracles:" in proc.stdout
    assert f"netadapt.pruning.engine -> netadapt.oracles.latency (l.{line})" in proc.stdout


def test_an_import_of_a_model_family_into_latency_measurement_breaks_a_contract_naming_it(tmp_path):
    proc, line = inject_import(tmp_path, "latency/roofline.py", "from netadapt.latency.onnx_graph import",
                               "from netadapt.models.fastdepth import FastDepth")
    assert proc.returncode == 1
    assert "netadapt.latency is not allowed to import netadapt.models:" in proc.stdout
    assert f"netadapt.latency.roofline -> netadapt.models.fastdepth (l.{line})" in proc.stdout


def test_every_function_reads_in_one_screen_and_the_engine_stays_a_loop():
    long_functions, engine_lines = [], None
    for path in sorted((REPO / "netadapt").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 60:
                long_functions.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name}")
            if isinstance(node, ast.ClassDef) and node.name == "NetAdapt":
                engine_lines = node.end_lineno - node.lineno + 1
    assert long_functions == []  # at most 60 lines each: split a longer one into named steps
    assert engine_lines is not None and engine_lines < 300  # the loop; its steps live in collaborators


def test_the_measuring_layers_take_typed_sections_of_the_run_config_not_any():
    untyped = []
    for path in sorted(p for layer in ("latency", "oracles") for p in (REPO / "netadapt" / layer).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for arg in [*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs]:
                loose = arg.annotation is None or ast.unparse(arg.annotation) == "Any"
                if arg.arg in ("cfg", "config", "run_config", "setup") and loose:
                    untyped.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name}({arg.arg})")
    assert untyped == []


def test_no_module_of_the_package_is_in_an_import_circle():
    graph = grimp.build_graph("netadapt")
    circles = [(a, b) for a in graph.modules for b in graph.find_modules_directly_imported_by(a)
               if graph.chain_exists(importer=b, imported=a)]
    assert circles == []


def test_every_subpackage_is_a_package_that_says_what_lives_in_it():
    folders = {p.parent for p in (REPO / "netadapt").rglob("*.py") if "__pycache__" not in p.parts}
    for folder in sorted(folders):
        init = folder / "__init__.py"
        assert init.is_file(), f"{folder.relative_to(REPO)} has no __init__.py (import-linter skips namespace packages)"
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and len(doc) > 40, f"{init.relative_to(REPO)} has no docstring saying what lives there"


def test_the_architecture_page_names_every_module_and_only_modules_that_exist():
    page = (REPO / "docs" / "architecture.md").read_text()
    named = set(re.findall(r"`(netadapt/[\w/]+\.py)`", page))
    modules = {str(p.relative_to(REPO)) for p in (REPO / "netadapt").rglob("*.py") if p.name != "__init__.py"}
    modules.discard("netadapt/__main__.py")
    named.discard("netadapt/__init__.py")
    assert sorted(modules - named) == []
    assert sorted(named - modules) == []
