"""Declare a node's ROS parameters from ``ParamSpec`` data and validate them (rclpy side).

    values = declare_and_get(node, SPECS, on_change=apply)   # ConfigError naming the bad parameter
    reject_unknown_overrides(node)                          # after the last declaration

Each parameter is declared with a real descriptor: its type (static typing), its description with
the unit, ``FloatingPointRange`` / ``IntegerRange`` for bounded numbers (so rclpy enforces them and
``ros2 param describe`` shows them), the rest of the constraint as text, and ``read_only`` unless the
spec is ``live``. Validation is ours (``ffsm_model.paramspec``), so the message is the same for a
bad ``-p`` override, a bad params file and a bad scenario. A live parameter changed at run time
(``set_parameters``, ``./ffsm param set``) is validated against its spec and handed to the node's
``on_change``, which may refuse it (cross-checks) by raising ``ConfigError``; the change is then
published on ``/parameter_events`` (rclpy), which the recorder writes to the bag.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Sequence

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ffsm_model.paramspec import ParamSpec, range_text, validate_value
from ffsm_model.errors import ConfigError

__all__ = ['declare_and_get', 'descriptor', 'reject_unknown_overrides', 'resolve_clock_mode',
           'NODE_BUILTIN_PARAMETERS']

_PTYPE = {
    'bool': ParameterType.PARAMETER_BOOL, 'int': ParameterType.PARAMETER_INTEGER,
    'float': ParameterType.PARAMETER_DOUBLE, 'str': ParameterType.PARAMETER_STRING,
    'float_list': ParameterType.PARAMETER_DOUBLE_ARRAY, 'int_list': ParameterType.PARAMETER_INTEGER_ARRAY,
    'str_list': ParameterType.PARAMETER_STRING_ARRAY,
}
_RTYPE = {
    'bool': Parameter.Type.BOOL, 'int': Parameter.Type.INTEGER, 'float': Parameter.Type.DOUBLE,
    'str': Parameter.Type.STRING, 'float_list': Parameter.Type.DOUBLE_ARRAY,
    'int_list': Parameter.Type.INTEGER_ARRAY, 'str_list': Parameter.Type.STRING_ARRAY,
}
_INT64 = 2 ** 63 - 1

#: parameters rclpy itself declares or reads on every node (not ours to reject)
NODE_BUILTIN_PARAMETERS = ('use_sim_time', 'start_type_description_service')


def _constraint_text(s: ParamSpec) -> str:
    parts = []
    rng = range_text(s, sep='; ', choice_sep=', ', choice_prefix='one of ')
    if rng:
        bounded = s.min is not None or s.max is not None
        parts.append(('each element ' if s.type.endswith('_list') and bounded else '') + rng)
    if s.min_len is not None or s.max_len is not None:
        parts.append(f'length {s.min_len or 0}..{s.max_len if s.max_len is not None else "any"}')
    parts.append('can change at run time (applied at the next step)' if s.live
                 else 'read at start only')
    return '; '.join(parts)


def descriptor(s: ParamSpec) -> ParameterDescriptor:
    """The ROS descriptor of a spec: static type, description, range, read-only unless live.

    Ranges go into ``floating_point_range`` / ``integer_range`` for scalar numbers with a bound
    (the other end open: +-inf, +-(2^63 - 1)); an exclusive minimum is enforced by our validation
    (the ROS ranges are closed) and stated in ``additional_constraints``.
    """
    d = ParameterDescriptor(name=s.name, type=_PTYPE[s.type], description=s.description,
                            additional_constraints=_constraint_text(s), read_only=not s.live,
                            dynamic_typing=False)
    if s.min is not None or s.max is not None:
        if s.type == 'float':
            d.floating_point_range = [FloatingPointRange(
                from_value=-math.inf if s.min is None else float(s.min),
                to_value=math.inf if s.max is None else float(s.max), step=0.0)]
        elif s.type == 'int':
            d.integer_range = [IntegerRange(
                from_value=-_INT64 if s.min is None else int(math.ceil(s.min)),
                to_value=_INT64 if s.max is None else int(math.floor(s.max)), step=1)]
    return d


def _widen_int_override(node: Node, s: ParamSpec) -> None:
    """``-p h:=1`` (an integer for a float parameter) is accepted as 1.0, as our validation does;
    with static typing rclpy would refuse the type (the override table is rclpy's own dict)."""
    ov = getattr(node, '_parameter_overrides', None)
    if not ov or s.name not in ov:
        return
    p = ov[s.name]
    if s.type == 'float' and p.type_ == Parameter.Type.INTEGER:
        ov[s.name] = Parameter(s.name, Parameter.Type.DOUBLE, float(p.value))
    elif s.type == 'float_list' and p.type_ == Parameter.Type.INTEGER_ARRAY:
        ov[s.name] = Parameter(s.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in p.value])


def _python_value(s: ParamSpec, value: Any) -> Any:
    if value is None:
        return [] if s.type.endswith('_list') and s.default is not None else s.default
    if s.type.endswith('_list') and not isinstance(value, list):
        value = list(value)
    if s.type == 'float' and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if s.type == 'float_list' and isinstance(value, list):
        value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    return value


def declare_and_get(node: Node, specs: Sequence[ParamSpec],
                    on_change: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Declare every spec on ``node`` and return the validated values, converted to Python types.

    Integers given for float parameters are accepted; every other type mismatch, out-of-range or
    non-finite value raises ``ConfigError`` whose message starts with the parameter name.

    ``on_change(values)`` receives the validated new values of live parameters set at run time
    (several at once for an atomic set); it raises ``ConfigError`` to refuse them. Without it, a
    live spec is refused at run time like a read-only one.
    """
    out: dict[str, Any] = {}
    for s in specs:
        desc = descriptor(s)
        default = s.default
        _widen_int_override(node, s)
        try:
            if default is None or (isinstance(default, (list, tuple)) and len(default) == 0):
                p = node.declare_parameter(s.name, _RTYPE[s.type], desc)
            else:
                p = node.declare_parameter(s.name, list(default) if isinstance(default, tuple) else default, desc)
        except (ParameterException, TypeError, ValueError) as exc:   # type mismatch of an override, etc.
            raise ConfigError(s.name, str(exc)) from exc
        out[s.name] = validate_value(s, _python_value(s, p.value))

    by_name = {s.name: s for s in specs}

    def _on_set(params: list[Parameter]) -> SetParametersResult:
        changes: dict[str, Any] = {}
        for p in params:
            s = by_name.get(p.name)
            if s is None:
                continue                                  # another group's parameter
            if not s.live or on_change is None:
                return SetParametersResult(successful=False,
                                           reason=f'{p.name}: read at start only; restart the node to change it')
            try:
                changes[p.name] = validate_value(s, _python_value(s, p.value))
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if changes:
            try:
                on_change(changes)
            except ConfigError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_on_set)
    return out


def reject_unknown_overrides(node: Node) -> None:
    """Raise ``ConfigError`` naming the first parameter override (params file, ``-p``, launch
    ``parameters``) that the node did not declare: a misspelt key is an error, not ignored.

    Call it after the node's last declaration. ``qos_overrides.*`` and rclpy's own parameters
    (``NODE_BUILTIN_PARAMETERS``) are allowed.
    """
    overrides = getattr(node, '_parameter_overrides', None) or {}
    for name in sorted(overrides):
        if name in NODE_BUILTIN_PARAMETERS or name.startswith('qos_overrides.') or node.has_parameter(name):
            continue
        known = sorted(n for n in node._parameters if n not in NODE_BUILTIN_PARAMETERS)
        raise ConfigError(name, f'unknown parameter of node {node.get_name()}; known: {", ".join(known)}')


def resolve_clock_mode(node: Node, mode: str) -> str:
    """``auto`` -> ``lockstep`` iff the node runs on sim time (``use_sim_time``), else ``realtime``;
    ``lockstep`` without sim time is a ConfigError naming ``mode``."""
    use_sim_time = bool(node.get_parameter('use_sim_time').value)
    if mode == 'auto':
        mode = 'lockstep' if use_sim_time else 'realtime'
    if mode == 'lockstep' and not use_sim_time:
        raise ConfigError('mode', 'lockstep needs use_sim_time:=true', mode)
    return mode
