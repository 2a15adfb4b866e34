"""Parameters declared as data (type, default, description, range), validated in one place.

Pure module (no rclpy): the nodes declare their ROS parameters from these specs through
``ffsm_interfaces.rosparams.declare_and_get`` and the scenario loader validates scenario values
against the same specs, so a bad value gets the same error naming the parameter in both places.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import yaml

from ffsm_model.errors import ConfigError, closest_key

__all__ = ['ParamSpec', 'validate_value', 'validate_params', 'defaults', 'parameter_table', 'range_text',
           'parse_yaml_param', 'dump_yaml_param']

_TYPES = ('bool', 'int', 'float', 'str', 'float_list', 'str_list', 'int_list')


@dataclass(frozen=True)
class ParamSpec:
    """One parameter.

    Attributes:
        name: parameter name as declared on the node (``Np``, ``tau_max``).
        type: one of ``bool int float str float_list int_list str_list``.
        default: default value (lists as lists). ``None`` means "required".
        description: one sentence with the unit in brackets, e.g. ``'control period [s]'``.
        min, max: inclusive numeric range (applies to every element of a list); None = unbounded.
        choices: allowed values for ``str`` parameters.
        min_len, max_len: allowed list lengths.
        exclusive_min: if true, ``min`` itself is not allowed (``> min``).
        allow_inf: accept +-inf (e.g. an unbounded joint limit).
        live: may change while the node runs (``set_parameters``; applied between two steps).
            False (the default): read at start only, declared ``read_only`` on the node.
    """
    name: str
    type: str
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] | None = None
    min_len: int | None = None
    max_len: int | None = None
    exclusive_min: bool = False
    allow_inf: bool = False
    live: bool = False

    def __post_init__(self) -> None:
        if self.type not in _TYPES:
            raise ValueError(f'ParamSpec {self.name}: unknown type {self.type!r}')


def _check_number(spec: ParamSpec, v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(where, f'expected a number', v)
    if spec.type in ('int', 'int_list') and not float(v).is_integer():
        raise ConfigError(where, 'expected an integer', v)
    x = float(v)
    if math.isnan(x) or (math.isinf(x) and not spec.allow_inf):
        raise ConfigError(where, 'must be finite', v)
    if spec.min is not None:
        if spec.exclusive_min and not x > spec.min:
            raise ConfigError(where, f'must be > {spec.min}', v)
        if not spec.exclusive_min and x < spec.min:
            raise ConfigError(where, f'must be >= {spec.min}', v)
    if spec.max is not None and x > spec.max:
        raise ConfigError(where, f'must be <= {spec.max}', v)
    return x


def validate_value(spec: ParamSpec, value: Any, prefix: str = '') -> Any:
    """Return ``value`` converted to the spec's type, or raise ConfigError naming the parameter."""
    where = prefix + spec.name
    t = spec.type
    if value is None:
        raise ConfigError(where, 'is required')
    if t == 'bool':
        if not isinstance(value, bool):
            raise ConfigError(where, 'expected true or false', value)
        return value
    if t == 'str':
        if not isinstance(value, str):
            raise ConfigError(where, 'expected a string', value)
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(where, f'must be one of {", ".join(spec.choices)}', value)
        return value
    if t in ('int', 'float'):
        x = _check_number(spec, value, where)
        return int(x) if t == 'int' else x
    # lists
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ConfigError(where, 'expected a list', value)
    items = list(value)
    if spec.min_len is not None and len(items) < spec.min_len:
        raise ConfigError(where, f'needs at least {spec.min_len} element(s)', value)
    if spec.max_len is not None and len(items) > spec.max_len:
        raise ConfigError(where, f'takes at most {spec.max_len} element(s)', value)
    if t == 'str_list':
        for i, s in enumerate(items):
            if not isinstance(s, str):
                raise ConfigError(f'{where}[{i}]', 'expected a string', s)
            if spec.choices is not None and s not in spec.choices:
                raise ConfigError(f'{where}[{i}]', f'must be one of {", ".join(spec.choices)}', s)
        return items
    out = [_check_number(spec, v, f'{where}[{i}]') for i, v in enumerate(items)]
    return [int(x) for x in out] if t == 'int_list' else out


def validate_params(specs: Sequence[ParamSpec], values: dict[str, Any], prefix: str = '',
                    allow_unknown: bool = False) -> dict[str, Any]:
    """Validate a whole parameter dict against ``specs``; fill defaults; reject unknown keys."""
    by_name = {s.name: s for s in specs}
    if not allow_unknown:
        for key in values:
            if key not in by_name:
                raise ConfigError(prefix + str(key), f'unknown parameter{closest_key(key, by_name)}; known: '
                                  + ', '.join(sorted(by_name)))
    out = {}
    for s in specs:
        out[s.name] = validate_value(s, values.get(s.name, s.default), prefix)
    return out


# ---- structured values carried by a string parameter (ROS parameters hold no nested mappings)
# The leader's ``trajectory_yaml`` / ``dropouts_yaml`` and the obstacle node's ``obstacles_yaml``:
# written as compact JSON (which is YAML too) by the scenario tools, read back as YAML here, so a
# hand-typed ``-p "dropouts_yaml:='{windows: [[5, 7]]}'"`` works as well.

def parse_yaml_param(name: str, text: str) -> Any:
    """The value held by the YAML-string parameter ``name``; None for blank text.

    Raises ConfigError naming ``name`` if ``text`` is not valid YAML.
    """
    if not text.strip():
        return None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(name, f'not valid YAML: {exc}', text) from None


def dump_yaml_param(value: Any) -> str:
    """Inverse of :func:`parse_yaml_param`: the text of a YAML-string parameter (one-line JSON)."""
    return json.dumps(value, separators=(', ', ': '))


def defaults(specs: Sequence[ParamSpec]) -> dict[str, Any]:
    return {s.name: s.default for s in specs}


def range_text(s: ParamSpec, sep: str = ', ', choice_sep: str = '|', choice_prefix: str = '') -> str:
    """The spec's range as text: ``> 0, <= 1`` and the choices (``auto|poly``, after ``choice_prefix``)."""
    parts = []
    if s.min is not None:
        parts.append(f'{">" if s.exclusive_min else ">="} {s.min:g}')
    if s.max is not None:
        parts.append(f'<= {s.max:g}')
    if s.choices:
        parts.append(choice_prefix + choice_sep.join(s.choices))
    return sep.join(parts)


def parameter_table(specs: Sequence[ParamSpec]) -> str:
    """Plain-text table of the specs (``NODE --help``): name, type, default, range, live, description."""
    rows = [('parameter', 'type', 'default', 'range', 'live', 'description')]
    for s in specs:
        d = s.default
        default = 'required' if d is None else (str(list(d)) if isinstance(d, (list, tuple)) else str(d))
        if len(default) > 32:
            default = default[:29] + '...'
        rows.append((s.name, s.type, default, range_text(s), 'yes' if s.live else '', s.description))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    return '\n'.join('  '.join(c.ljust(w) for c, w in zip(r[:5], widths)) + '  ' + r[5] for r in rows)
