"""Exception types of ffsm-nmpc, shared by every pure core (no ROS imports)."""
from __future__ import annotations

import difflib
from typing import Iterable

__all__ = ['FfsmError', 'ConfigError', 'closest_key']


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


def closest_key(key: object, known: Iterable[object]) -> str:
    """``' (did you mean X?)'`` for the name in ``known`` closest to ``key`` (difflib ratio >= 0.5),
    else ``''``: appended to an "unknown key" message."""
    near = difflib.get_close_matches(str(key), [str(k) for k in known], n=1, cutoff=0.5)
    return f' (did you mean {near[0]}?)' if near else ''
