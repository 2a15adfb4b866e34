"""Console script ``virtual_leader_node``: the stop signals first, then ``virtual_leader.node`` (``ffsm_interfaces.entry``)."""
from __future__ import annotations

import sys

from ffsm_interfaces.entry import NodeEntry, run

NODE = NodeEntry('virtual_leader.node', 'virtual_leader_node',
                 'the virtual leader: reference pose and preview, with injected dropouts (CF) and noise',
                 ('virtual_leader.params:LEADER_SPECS', 'ffsm_interfaces.admission:PUBLISHER_SPECS'))


def main() -> int:
    return run(NODE)


if __name__ == '__main__':
    sys.exit(main())
