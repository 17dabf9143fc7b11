"""Exceptions of the drive, estimator and experiment layer."""


class MheDriveError(Exception):
    """Base class of every error raised by :mod:`mhe_drive`."""


class ParameterError(MheDriveError, ValueError):
    """A physical or numerical parameter is invalid; the message names it."""


class ConfigError(MheDriveError, ValueError):
    """An experiment or motor file is invalid; the message names the key, value and allowed values."""


class LogFormatError(MheDriveError, ValueError):
    """A recorded log does not follow the documented format."""
