"""The package version (one place; pyproject.toml and run directories read it)."""

__version__ = "0.1.0"
