"""Console script ``ffsm_nmpc_node``: the stop signals first, then ``ffsm_nmpc_node.node`` (``ffsm_interfaces.entry``)."""
from __future__ import annotations

import sys

from ffsm_interfaces.entry import NodeEntry, run

NODE = NodeEntry('ffsm_nmpc_node.node', 'ffsm_nmpc_node',
                 'the NMPC controller: reference, obstacles, state in; torque out',
                 ('ffsm_nmpc_node.params:NODE_PARAMS', 'ffsm_interfaces.admission:PUBLISHER_SPECS'))


def main() -> int:
    return run(NODE)


if __name__ == '__main__':
    sys.exit(main())
