"""Console script ``ffsm_sim_node``: the stop signals first, then ``ffsm_sim.node`` (``ffsm_interfaces.entry``)."""
from __future__ import annotations

import sys

from ffsm_interfaces.entry import NodeEntry, run

NODE = NodeEntry('ffsm_sim.node', 'ffsm_sim_node',
                 'the FFSM simulator: RK4 plant, publishes the state and (lockstep) /clock',
                 ('ffsm_sim.params:SIM_SPECS', 'ffsm_interfaces.admission:PUBLISHER_SPECS'))


def main() -> int:
    return run(NODE)


if __name__ == '__main__':
    sys.exit(main())
