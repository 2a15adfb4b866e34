"""Exception types of ffsm-nmpc, shared by every pure core (no ROS imports)."""
from __future__ import annotations

__all__ = ['FfsmError', 'ConfigError']


class FfsmError(Exception):
    """Base class of every error raised on purpose by ffsm-nmpc."""


class ConfigError(FfsmError, ValueError):
    """An invalid parameter or scenario value.

    Attributes:
        name: dotted name of the offending parameter / scenario key (e.g. ``controller.Np``).
        value: the rejected value.
    """

    def __init__(self, name: str, message: str, value: object = None) -> None:
        self.name = name
        self.value = value
        super().__init__(f'{name}: {message}' + ('' if value is None else f' (got {value!r})'))
