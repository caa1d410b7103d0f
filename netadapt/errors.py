"""Errors netadapt raises on purpose: each names the bad thing and how to fix it."""

__all__ = ["NetadaptError", "ConfigError", "ModelError", "DataError", "RunError"]


class NetadaptError(Exception):
    """Base class; the CLI prints these as one line. exit_code 2 means bad input."""

    exit_code = 2


class ConfigError(NetadaptError):
    """A config file, key or value that is missing, unknown or out of range."""


class ModelError(NetadaptError):
    """A model name, shape or checkpoint that does not fit."""


class DataError(NetadaptError):
    """A data set root, split or file that is missing or malformed."""


class RunError(NetadaptError):
    """A run that failed for a reason other than bad input."""

    exit_code = 1
