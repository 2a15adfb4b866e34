"""Console-script entry points of the graph's nodes: the stop signals first, then the node.

``ffsm_graph.stopsignal.install()`` runs before the node module (rclpy, numpy) is imported, so a
SIGINT / SIGTERM that arrives while the process is still starting is a clean stop (exit 0), as it
is at any later moment.
"""
from __future__ import annotations

import importlib
import sys

__all__ = ['sim', 'nmpc', 'leader', 'obstacles', 'recorder']


def _run(module: str) -> int:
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
