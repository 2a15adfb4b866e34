"""``./ffsm bag info DIR`` and ``./ffsm bag reindex DIR [--no-backup]`` (see ffsm_recorder.bagtools)."""
from __future__ import annotations

import argparse
import sys

__all__ = ['add_arguments', 'main']


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest='bag_command', metavar='{info,reindex}')
    p = sub.add_parser('info', help='summary in the shape of `ros2 bag info`')
    p.add_argument('bag', help='bag directory')
    p.add_argument('--verbose', '-v', action='store_true',
                   help='also the chunk compression, offered QoS and the recorder counts (not in ros2 bag info)')
    p = sub.add_parser('reindex', help='recover every complete chunk of a bag whose recorder was killed')
    p.add_argument('bag', help='bag directory')
    p.add_argument('--no-backup', action='store_true', help='delete the original file(s) instead of keeping *.bak')


def main(args: argparse.Namespace) -> int:
    from ffsm_recorder.bagtools import BagError, bag_info, format_info, format_reindex, reindex
    cmd = getattr(args, 'bag_command', None)
    if cmd is None:
        print('ffsm bag: choose a sub-command: info DIR | reindex DIR', file=sys.stderr)
        return 2
    try:
        if cmd == 'info':
            print(format_info(bag_info(args.bag), verbose=args.verbose))
            return 0
        report = reindex(args.bag, backup=not args.no_backup)
        print(format_reindex(report))
        print(format_info(bag_info(args.bag), verbose=True))
        return 0
    except BagError as exc:
        print(f'ffsm bag {cmd}: error: {exc}', file=sys.stderr)
        return 1
