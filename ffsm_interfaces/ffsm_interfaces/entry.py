"""How a node's console script starts: the stop signals first, then the node.

Each package's ``entry.py`` names its node module, executable and parameter groups and calls
:func:`run` (``ffsm_sim.entry``, ``ffsm_nmpc_node.entry``, ``virtual_leader.entry``,
``obstacle_node.entry``, ``ffsm_recorder.entry``); the node module is imported by name, after the
signals are set up, which is the point of this module (not a way around an import cycle: the
name is always of the calling package).

``ffsm_interfaces.stopsignal.install()`` runs before the node module (rclpy, numpy) is imported, so a
SIGINT / SIGTERM that arrives while the process is still starting is a clean stop (exit 0), as it
is at any later moment.

``NODE -h`` / ``NODE --help`` (before any ``--ros-args``) prints the node's usage and its parameter
table (type, default, range, whether it can change at run time) and exits 0 without starting it.
"""
from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass

__all__ = ['NodeEntry', 'node_help', 'run', 'split_ros_args']


@dataclass(frozen=True)
class NodeEntry:
    """One node executable: its module (with ``main()``), name, what it does, and the
    ``"module:ATTR"`` of each of its parameter groups (``--help`` prints them)."""
    module: str
    executable: str
    what: str
    groups: tuple[str, ...] = ()


def node_help(node: NodeEntry) -> str:
    """The ``--help`` text of a node (usage and parameter table)."""
    from ffsm_model.paramspec import parameter_table
    specs = []
    for g in node.groups:
        mod, attr = g.split(':')
        specs += list(getattr(importlib.import_module(mod), attr))
    exe = node.executable
    return (f'usage: {exe} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] [-r __node:=NAME]]\n\n'
            f'{exe}: {node.what}.\n\n'
            'Parameters (a misspelt or unknown name stops the node with exit 2, naming it; "live" ones can\n'
            'be changed on the running node: ./ffsm param set NODE NAME VALUE):\n\n'
            f'{parameter_table(specs)}\n')


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """``(ours, ros)``: the program's own arguments and the ROS ones from ``--ros-args`` on."""
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        return argv[:i], argv[i:]
    return argv, []


def _wants_help(argv: list[str]) -> bool:
    return any(a in ('-h', '--help') for a in split_ros_args(argv)[0])


def run(node: NodeEntry) -> int:
    """Start ``node``: ``--help`` prints its parameters; otherwise the stop signals are installed,
    then its module is imported and its ``main()`` run (exit code)."""
    if node.groups and _wants_help(sys.argv[1:]):
        sys.stdout.write(node_help(node))
        return 0
    from ffsm_interfaces import stopsignal
    stopsignal.install()
    main = importlib.import_module(node.module).main
    if stopsignal.requested():
        return 0                      # stopped while importing
    return int(main() or 0)
