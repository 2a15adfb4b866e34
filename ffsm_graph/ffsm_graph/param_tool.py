"""``./ffsm param``: list, get, describe, set and dump the parameters of a running node (``ros2 param``
is not available as wheels).

    ./ffsm param list [NODE]                   parameter names (every node's, or one node's)
    ./ffsm param get NODE NAME                 its value, as ``ros2 param get`` prints it
    ./ffsm param describe NODE NAME            type, description, range, read-only
    ./ffsm param set NODE NAME VALUE           VALUE is YAML (``2.0e6``, ``[8.0, 8.0]``, ``circle``)
    ./ffsm param dump NODE                     every parameter as a ROS 2 params file

``NODE`` is the node's name with or without the leading slash (``ffsm_nmpc``, ``/ffsm_nmpc``).
``--domain`` / ``--discovery-range`` as for ``./ffsm topic``. A set that the node refuses (a
read-only parameter, a value out of range, a cross-check such as ``d_uf < d_sr``) prints the node's
reason and exits 1. On the controller, a live parameter is applied at its next step and the change
is published on ``/parameter_events``, which the recorder writes to the bag (``metrics.json``:
``parameter_changes``).
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Any

import yaml

__all__ = ['add_arguments', 'main', 'parse_value', 'value_text', 'describe_text']

_TYPE_NAMES = {1: 'boolean', 2: 'integer', 3: 'double', 4: 'string', 5: 'byte array', 6: 'boolean array',
               7: 'integer array', 8: 'double array', 9: 'string array'}
_GET_LABEL = {1: 'Boolean', 2: 'Integer', 3: 'Double', 4: 'String', 5: 'Byte array', 6: 'Boolean array',
              7: 'Integer array', 8: 'Double array', 9: 'String array'}
_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
           5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
           8: 'double_array_value', 9: 'string_array_value'}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ffsm_graph.topic_tool import verb_parsers

    def timeout(p):
        p.add_argument('--timeout', type=float, default=5.0, help='[s] wait for the node and its answer')
    sub = verb_parsers(parser, 'param_command', timeout)
    p = sub.add_parser('list', help='parameter names')
    p.add_argument('node', nargs='?', default=None)
    p = sub.add_parser('get', help="a parameter's value")
    p.add_argument('node')
    p.add_argument('name')
    p = sub.add_parser('describe', help="a parameter's type, description and constraints")
    p.add_argument('node')
    p.add_argument('name')
    p = sub.add_parser('set', help='set a parameter (the node validates it)')
    p.add_argument('node')
    p.add_argument('name')
    p.add_argument('value', help='YAML value: 1.5, 2e6, true, [8.0, 8.0], circle')
    p = sub.add_parser('dump', help='every parameter of a node as a ROS 2 params file (YAML)')
    p.add_argument('node')


# ------------------------------------------------------------------------------------- pure helpers

def parse_value(text: str, type_code: int | None = None) -> Any:
    """The Python value of a command-line VALUE (YAML), coerced to the declared type where that is
    lossless: an integer for a double parameter (``2000000`` -> 2e6), integers in a double array.
    ``.inf`` / ``inf`` are accepted for doubles. Raises ValueError for text that is no value."""
    try:
        v = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f'not a YAML value: {text!r} ({exc})') from None
    if isinstance(v, str) and type_code in (2, 3):      # YAML 1.1 reads 3e6 and inf as strings
        try:
            v = float(v) if type_code == 3 else int(v)
        except ValueError:
            pass
    if type_code == 3 and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if type_code == 8 and isinstance(v, list):
        v = [float(x) if isinstance(x, int) and not isinstance(x, bool) else x for x in v]
    if v is None or isinstance(v, dict):
        raise ValueError(f'not a parameter value: {text!r}')
    return v


def _plain(value_msg: Any) -> Any:
    name = _FIELDS.get(int(value_msg.type))
    if name is None:
        return None
    v = getattr(value_msg, name)
    if isinstance(v, (bool, int, float, str)):
        return v
    return [x.item() if hasattr(x, 'item') else x for x in v]


def value_text(value_msg: Any) -> str:
    """``ros2 param get``'s line: ``Double value is: 1000000.0``."""
    t = int(value_msg.type)
    if t == 0:
        return 'Parameter not set.'
    return f'{_GET_LABEL.get(t, "Unknown")} value is: {_plain(value_msg)}'


def _num(x: float) -> str:
    return str(x) if math.isfinite(x) else ('inf' if x > 0 else '-inf')


def describe_text(d: Any) -> str:
    """``ros2 param describe``'s block for a ``ParameterDescriptor``."""
    lines = [f'Parameter name: {d.name}', f'  Type: {_TYPE_NAMES.get(int(d.type), "not set")}']
    if d.description:
        lines.append(f'  Description: {d.description}')
    lines.append('  Constraints:')
    if d.read_only:
        lines.append('    Read only: true')
    if d.dynamic_typing:
        lines.append('    Dynamic typing: true')
    for r in d.floating_point_range:
        lines += [f'    Min value: {_num(r.from_value)}', f'    Max value: {_num(r.to_value)}']
        if r.step:
            lines.append(f'    Step: {r.step}')
    for r in d.integer_range:
        lines += [f'    Min value: {r.from_value}', f'    Max value: {r.to_value}']
        if r.step:
            lines.append(f'    Step: {r.step}')
    if d.additional_constraints:
        lines.append(f'    Additional constraints: {d.additional_constraints}')
    return '\n'.join(lines)


# ------------------------------------------------------------------------------------------ graph

class _Client:
    """Parameter-service client of one node, in the tool's own graph session."""

    def __init__(self, g: Any, node: str, timeout: float) -> None:
        from rclpy.parameter_client import AsyncParameterClient
        self.g = g
        self.name = node if node.startswith('/') else '/' + node
        self.timeout = timeout
        self.client = AsyncParameterClient(g.node, self.name)
        if not self.client.wait_for_services(timeout_sec=timeout):
            raise LookupError(f'node {self.name} not found (no parameter services) on ROS_DOMAIN_ID '
                              f'{g.domain} within {timeout:g} s')

    def call(self, future: Any) -> Any:
        self.g.rclpy.spin_until_future_complete(self.g.node, future, timeout_sec=self.timeout)
        if not future.done():
            raise LookupError(f'{self.name} did not answer within {self.timeout:g} s')
        return future.result()

    def names(self) -> list[str]:
        return sorted(self.call(self.client.list_parameters()).result.names)

    def describe(self, names: list[str]) -> list[Any]:
        return list(self.call(self.client.describe_parameters(names)).descriptors)

    def values(self, names: list[str]) -> list[Any]:
        return list(self.call(self.client.get_parameters(names)).values)


def _node_names(g: Any) -> list[str]:
    def snap():
        return sorted(f'{ns.rstrip("/")}/{n}' for n, ns in g.node.get_node_names_and_namespaces()
                      if n != g.me)
    return g.settle(snap, ready=lambda s: bool(s))


def _cmd_list(g: Any, args: Any) -> int:
    nodes = [args.node] if args.node else _node_names(g)
    for node in nodes:
        try:
            c = _Client(g, node, args.timeout)
        except LookupError:
            if args.node:
                raise
            continue
        print(f'{c.name}:')
        for name in c.names():
            print(f'  {name}')
    return 0


def _check_declared(c: _Client, name: str) -> Any:
    d = c.describe([name])
    if not d or int(d[0].type) == 0:
        raise LookupError(f'{c.name} has no parameter {name!r}')
    return d[0]


def _cmd_get(g: Any, args: Any) -> int:
    c = _Client(g, args.node, args.timeout)
    _check_declared(c, args.name)
    print(value_text(c.values([args.name])[0]))
    return 0


def _cmd_describe(g: Any, args: Any) -> int:
    c = _Client(g, args.node, args.timeout)
    print(describe_text(_check_declared(c, args.name)))
    return 0


def _cmd_set(g: Any, args: Any) -> int:
    from rclpy.parameter import Parameter
    c = _Client(g, args.node, args.timeout)
    d = _check_declared(c, args.name)
    value = parse_value(args.value, int(d.type))
    try:
        param = Parameter(args.name, value=value)
    except TypeError as exc:
        raise ValueError(f'{args.name}: {exc}') from None
    result = c.call(c.client.set_parameters([param])).results[0]
    if result.successful:
        print('Set parameter successful')
        return 0
    print(f'Setting parameter failed: {result.reason}', file=sys.stderr)
    return 1


def _cmd_dump(g: Any, args: Any) -> int:
    c = _Client(g, args.node, args.timeout)
    names = c.names()
    values = {n: _plain(v) for n, v in zip(names, c.values(names))}
    node = c.name.rsplit('/', 1)[-1]
    print(yaml.safe_dump({node: {'ros__parameters': values}}, sort_keys=True, default_flow_style=None).rstrip())
    return 0


def main(args: Any) -> int:
    verb = getattr(args, 'param_command', None)
    if verb is None:
        print('usage: ffsm param {list,get,describe,set,dump} ... (see ./ffsm param --help)', file=sys.stderr)
        return 2
    from ffsm_graph.topic_tool import _Graph
    if not hasattr(args, 'timeout'):
        args.timeout = 5.0
    g = _Graph(args)
    try:
        return {'list': _cmd_list, 'get': _cmd_get, 'describe': _cmd_describe, 'set': _cmd_set,
                'dump': _cmd_dump}[verb](g, args)
    except (LookupError, ValueError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        g.close()
