"""User code named in a config: `model.factory` / `task.factory` as `"package.module:function"`.

These two keys are the only place where a config runs code of its author's choosing: the module is imported and
the function called. Everything else a run reads (YAML, CSV, JSON, weights-only checkpoints) is data.
"""

from __future__ import annotations

import importlib
import re
from typing import Any, Callable

from netadapt.errors import ConfigError

__all__ = ["check_factory_spec", "import_factory"]

_SPEC = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")


def check_factory_spec(spec: str, key: str) -> None:
    """Refuse a malformed `package.module:function` string, naming the key."""
    if not isinstance(spec, str) or not _SPEC.match(spec):
        raise ConfigError(f"{key}: expected \"package.module:function\", got {spec!r}")


def import_factory(spec: str, key: str) -> Callable[..., Any]:
    """Import the callable `spec` names; a missing module or attribute is a ConfigError naming `key`."""
    check_factory_spec(spec, key)
    module_name, attr = spec.split(":", 1)
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as err:
        raise ConfigError(f"{key}: cannot import module {module_name!r} ({err}); is it installed or on PYTHONPATH?"
                          ) from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"{key}: module {module_name!r} has no attribute {attr!r}") from None
        obj = getattr(obj, part)
    if not callable(obj):
        raise ConfigError(f"{key}: {spec!r} is not callable")
    return obj
