"""docs/guide.md runs as written: its `file=` blocks are written to a fresh folder, the others run there in order."""

import os
import re
import sys

import pytest

GUIDE = os.path.join(os.path.dirname(__file__), "..", "docs", "guide.md")
BLOCK = re.compile(r"^```python( file=(\S+))?\n(.*?)^```$", re.S | re.M)


def guide_blocks():
    text = open(GUIDE, encoding="utf-8").read()
    return [(m.group(2), m.group(3)) for m in BLOCK.finditer(text)]


def test_the_guide_has_files_and_steps():
    blocks = guide_blocks()
    assert {name for name, _ in blocks if name} == {"mynet.py", "mytask.py", "mynet.yaml", "libnet.py", "libnet.yaml"}
    assert sum(1 for name, _ in blocks if not name) >= 4


@pytest.mark.slow  # over 10 s; run with -m slow
def test_the_guide_runs_from_an_empty_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    namespace: dict = {"__name__": "guide"}
    try:
        for index, (name, code) in enumerate(guide_blocks()):
            if name:
                (tmp_path / name).write_text(code, encoding="utf-8")
                continue
            try:
                exec(compile(code, f"docs/guide.md block {index}", "exec"), namespace)
            except Exception as err:  # name the block in the failure
                pytest.fail(f"docs/guide.md block {index} failed: {type(err).__name__}: {err}\n{code}")
    finally:
        for module in ("mynet", "mytask", "libnet"):
            sys.modules.pop(module, None)
    assert (tmp_path / "runs" / "mynet" / "final.onnx").is_file()
    assert (tmp_path / "runs" / "mynet-cli" / "channels.png").is_file()
    assert (tmp_path / "runs" / "libnet" / "final.onnx").is_file()
