"""Console script ``ffsm_recorder``: the stop signals first, then ``ffsm_recorder.recorder`` (``ffsm_interfaces.entry``)."""
from __future__ import annotations

import sys

from ffsm_interfaces.entry import NodeEntry, run

NODE = NodeEntry('ffsm_recorder.recorder', 'ffsm_recorder',
                 '',
                 ())


def main() -> int:
    return run(NODE)


if __name__ == '__main__':
    sys.exit(main())
