"""The docs match the code: every config key is in the config reference, every CLI command in the CLI one."""

import dataclasses
import os
import typing

from netadapt.app.cli import build_parser
from netadapt.models import get_model_spec, list_models
from netadapt.runs.config import PretrainConfig, RunConfig, TrainConfig

DOCS = os.path.join(os.path.dirname(__file__), "..", "docs")


def _keys(cls, prefix=""):
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name == "options":
            continue
        if dataclasses.is_dataclass(hints[f.name]):
            if issubclass(hints[f.name], TrainConfig):
                continue  # the three fine-tune sections share one table of keys
            yield from _keys(hints[f.name], f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}"


def test_every_config_key_is_documented():
    text = open(os.path.join(DOCS, "config.md"), encoding="utf-8").read()
    keys = list(_keys(RunConfig))
    keys += [f"model.{f.name}" for name in list_models() for f in dataclasses.fields(get_model_spec(name).options)]
    keys += [f.name for f in dataclasses.fields(PretrainConfig)]  # TrainConfig's keys and pretrain's own
    missing = [k for k in keys if f"`{k}`" not in text]
    assert not missing, f"undocumented config keys: {missing}"


def test_every_cli_command_is_documented():
    text = open(os.path.join(DOCS, "cli.md"), encoding="utf-8").read()
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    missing = [name for name in sub.choices if f"`netadapt {name}" not in text]
    assert not missing, f"undocumented commands: {missing}"


def _pages(*more):
    """docs/*.md and README.md, and any `more` pages named from the repository root."""
    import glob

    root = os.path.join(DOCS, "..")
    return glob.glob(os.path.join(DOCS, "*.md")) + [os.path.join(root, p) for p in ("README.md", *more)]


def test_every_import_in_the_docs_resolves(monkeypatch):
    import importlib
    import re

    pages = _pages()
    pattern = re.compile(r"^\s*from (netadapt[\w.]*|bench_\w+) import ([\w, ]+)$", re.MULTILINE)
    monkeypatch.syspath_prepend(os.path.join(DOCS, "..", "benchmarks"))
    broken = []
    for page in pages:
        for module, names in pattern.findall(open(page, encoding="utf-8").read()):
            loaded = importlib.import_module(module)
            broken += [f"{os.path.basename(page)}: from {module} import {n.strip()}"
                       for n in names.split(",") if not hasattr(loaded, n.strip())]
    assert not broken, f"imports in the docs that no longer resolve: {broken}"


def _anchors(path):
    """The anchors a markdown renderer gives a page's headings: lower case, punctuation dropped, spaces to hyphens,
    a repeated heading numbered."""
    import re

    text = re.sub(r"```.*?```", "", open(path, encoding="utf-8").read(), flags=re.S)
    found, seen = set(), {}
    for heading in re.findall(r"^#+ (.+)$", text, re.MULTILINE):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        found.add(f"{slug}-{seen[slug]}" if slug in seen else slug)
        seen[slug] = seen.get(slug, 0) + 1
    return found


def test_every_link_in_the_docs_resolves():
    import re

    broken = []
    for page in _pages(os.path.join("benchmarks", "README.md")):
        for target in re.findall(r"\]\(([^)\s]+)\)", open(page, encoding="utf-8").read()):
            if re.match(r"[a-z]+:", target):
                continue  # a web address
            name, _, anchor = target.partition("#")
            dest = os.path.normpath(os.path.join(os.path.dirname(page), name)) if name else page
            if not os.path.exists(dest):
                broken.append(f"{os.path.basename(page)}: {target} (no such file)")
            elif anchor and dest.endswith(".md") and anchor not in _anchors(dest):
                broken.append(f"{os.path.basename(page)}: {target} (no such heading)")
    assert not broken, f"links in the docs that lead nowhere: {broken}"
