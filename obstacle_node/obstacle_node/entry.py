"""Console script ``obstacle_node``: the stop signals first, then ``obstacle_node.node`` (``ffsm_interfaces.entry``)."""
from __future__ import annotations

import sys

from ffsm_interfaces.entry import NodeEntry, run

NODE = NodeEntry('obstacle_node.node', 'obstacle_node',
                 'the moving obstacles: states (PointCloud2) and markers',
                 ('obstacle_node.params:OBSTACLE_NODE_SPECS', 'ffsm_interfaces.admission:PUBLISHER_SPECS'))


def main() -> int:
    return run(NODE)


if __name__ == '__main__':
    sys.exit(main())
