"""One registry class behind every plugin kind (models, tasks, oracles, executors), with entry points."""

from __future__ import annotations

from importlib import metadata
from typing import Generic, TypeVar

from netadapt.errors import ConfigError

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(Generic[T]):
    """Named plugins of one kind. Third-party packages add theirs through the `group` entry points, which are
    imported the first time the registry is read."""

    def __init__(self, kind: str, key: str, group: str):
        self.kind = kind  # "model", used in messages
        self.key = key  # "model.name", the config key that names one
        self.group = group  # "netadapt.models"
        self._items: dict[str, T] = {}
        self._entry_points_loaded = False

    def add(self, name: str, item: T, replace: bool = False) -> None:
        if name in self._items and not replace and self._items[name] != item:
            raise ValueError(f"{self.kind} {name!r} is already registered")
        self._items[name] = item

    def _load_entry_points(self) -> None:
        if not self._entry_points_loaded:
            self._entry_points_loaded = True
            for ep in metadata.entry_points(group=self.group):
                ep.load()

    def names(self) -> list[str]:
        self._load_entry_points()
        return sorted(self._items)

    def get(self, name: str) -> T:
        self._load_entry_points()
        if name not in self._items:
            raise ConfigError(f"{self.key}: unknown {self.kind} {name!r} (registered: {', '.join(self.names())})")
        return self._items[name]
