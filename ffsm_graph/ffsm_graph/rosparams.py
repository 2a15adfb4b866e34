"""Declare a node's ROS parameters from ``ParamSpec`` data and validate them (rclpy side).

    values = declare_and_get(node, SPECS)      # raises ConfigError naming the bad parameter

Each parameter is declared with its description and range text, so ``ros2 param describe`` (on a
full install) shows them; validation is ours (``ffsm_graph.paramspec``) so the message is the same
for a bad ``-p`` override, a bad params file and a bad scenario. A set-parameters callback rejects
run-time changes (parameters are read once at start; the nodes are restarted to change them).
"""
from __future__ import annotations

from typing import Any, Sequence

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ffsm_graph.paramspec import ParamSpec, validate_value
from ffsm_model.errors import ConfigError

__all__ = ['declare_and_get', 'resolve_clock_mode']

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


def _constraint_text(s: ParamSpec) -> str:
    parts = []
    if s.min is not None:
        parts.append(f'{">" if s.exclusive_min else ">="} {s.min}')
    if s.max is not None:
        parts.append(f'<= {s.max}')
    if s.choices:
        parts.append('one of ' + ', '.join(s.choices))
    return ' and '.join(parts)


def declare_and_get(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on ``node`` and return the validated values, converted to Python types.

    Integers given for float parameters are accepted; every other type mismatch, out-of-range or
    non-finite value raises ``ConfigError`` whose message starts with the parameter name.
    """
    out: dict[str, Any] = {}
    for s in specs:
        desc = ParameterDescriptor(name=s.name, type=_PTYPE[s.type], description=s.description,
                                   additional_constraints=_constraint_text(s), dynamic_typing=True)
        default = s.default
        try:
            if default is None or (isinstance(default, (list, tuple)) and len(default) == 0):
                desc.dynamic_typing = False
                p = node.declare_parameter(s.name, _RTYPE[s.type], desc)
            else:
                p = node.declare_parameter(s.name, list(default) if isinstance(default, tuple) else default, desc)
        except (ParameterException, TypeError, ValueError) as exc:   # type mismatch of an override, etc.
            raise ConfigError(s.name, str(exc)) from exc
        value = p.value
        if value is None:
            value = [] if s.type.endswith('_list') and default is not None else default
        if s.type.endswith('_list') and value is not None and not isinstance(value, list):
            value = list(value)
        if s.type == 'float' and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if s.type == 'float_list' and isinstance(value, list):
            value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
        out[s.name] = validate_value(s, value)

    names = {s.name for s in specs}

    def _reject_changes(params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name in names:
                return SetParametersResult(successful=False,
                                           reason=f'{p.name}: read at start only; restart the node to change it')
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_reject_changes)
    return out


def resolve_clock_mode(node: Node, mode: str) -> str:
    """``auto`` -> ``lockstep`` iff the node runs on sim time (``use_sim_time``), else ``realtime``;
    ``lockstep`` without sim time is a ConfigError naming ``mode``."""
    use_sim_time = bool(node.get_parameter('use_sim_time').value)
    if mode == 'auto':
        mode = 'lockstep' if use_sim_time else 'realtime'
    if mode == 'lockstep' and not use_sim_time:
        raise ConfigError('mode', 'lockstep needs use_sim_time:=true', mode)
    return mode
