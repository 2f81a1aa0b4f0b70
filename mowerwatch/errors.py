"""Flat error classes. Library errors are wrapped into these at the boundary; only the CLI
catches them, prints ``ERROR: <message>`` on one line and exits non-zero."""


class MowerwatchError(Exception):
    """Base class of every error mowerwatch raises on purpose."""


class LogReadError(MowerwatchError):
    """The input is missing, not a log, truncated or corrupt."""


class ProfileError(MowerwatchError):
    """A profile is unknown, malformed, or its topics/fields are not in the log."""


class ConfigError(MowerwatchError):
    """A calibration/config file is missing, malformed, or lacks needed values."""


class CalibrationError(MowerwatchError):
    """Calibration could not fit a parameter (e.g. no usable standing/driving segment)."""


class SimulationError(MowerwatchError):
    """A simulator scenario or parameter is invalid."""


class OutputError(MowerwatchError):
    """An output path is refused (it is an input, a directory, taken by another process) or
    cannot be written (full disk, read-only, permission)."""
