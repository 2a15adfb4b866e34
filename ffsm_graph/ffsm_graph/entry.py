"""Console-script entry points of the graph's nodes: the stop signals first, then the node.

``ffsm_graph.stopsignal.install()`` runs before the node module (rclpy, numpy) is imported, so a
SIGINT / SIGTERM that arrives while the process is still starting is a clean stop (exit 0), as it
is at any later moment.

``NODE -h`` / ``NODE --help`` (before any ``--ros-args``) prints the node's usage and its parameter
table (type, default, range, whether it can change at run time) and exits 0 without starting it.
"""
from __future__ import annotations

import importlib
import sys

__all__ = ['sim', 'nmpc', 'leader', 'obstacles', 'recorder']


#: module -> (executable, what it does, "module:ATTR" of each parameter group)
_NODES = {
    'ffsm_sim.node': ('ffsm_sim_node', 'the FFSM simulator: RK4 plant, publishes the state and (lockstep) /clock',
                      ('ffsm_sim.params:SIM_SPECS', 'ffsm_graph.admission:PUBLISHER_SPECS')),
    'ffsm_nmpc_node.node': ('ffsm_nmpc_node', 'the NMPC controller: reference, obstacles, state in; torque out',
                            ('ffsm_nmpc_node.params:NODE_PARAMS', 'ffsm_graph.admission:PUBLISHER_SPECS')),
    'virtual_leader.node': ('virtual_leader_node', 'the virtual leader: reference pose and preview, '
                            'with injected dropouts (CF) and noise',
                            ('virtual_leader.params:LEADER_SPECS', 'ffsm_graph.admission:PUBLISHER_SPECS')),
    'obstacle_node.node': ('obstacle_node', 'the moving obstacles: states (PointCloud2) and markers',
                           ('obstacle_node.params:OBSTACLE_NODE_SPECS', 'ffsm_graph.admission:PUBLISHER_SPECS')),
}


def node_help(module: str) -> str:
    """The ``--help`` text of a node module (usage and parameter table)."""
    from ffsm_graph.paramspec import parameter_table
    exe, what, groups = _NODES[module]
    specs = []
    for g in groups:
        mod, attr = g.split(':')
        specs += list(getattr(importlib.import_module(mod), attr))
    return (f'usage: {exe} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] [-r __node:=NAME]]\n\n'
            f'{exe}: {what}.\n\n'
            'Parameters (a misspelt or unknown name stops the node with exit 2, naming it; "live" ones can\n'
            'be changed on the running node: ./ffsm param set NODE NAME VALUE):\n\n'
            f'{parameter_table(specs)}\n')


def _wants_help(argv: list[str]) -> bool:
    ours = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    return any(a in ('-h', '--help') for a in ours)


def _run(module: str) -> int:
    if module in _NODES and _wants_help(sys.argv[1:]):
        sys.stdout.write(node_help(module))
        return 0
    from ffsm_graph import stopsignal
    stopsignal.install()
    main = importlib.import_module(module).main
    if stopsignal.requested():
        return 0                      # stopped while importing
    return int(main() or 0)


def sim() -> int:
    return _run('ffsm_sim.node')


def nmpc() -> int:
    return _run('ffsm_nmpc_node.node')


def leader() -> int:
    return _run('virtual_leader.node')


def obstacles() -> int:
    return _run('obstacle_node.node')


def recorder() -> int:
    return _run('ffsm_graph.recorder')


if __name__ == '__main__':
    sys.exit(_run(sys.argv.pop(1)))
