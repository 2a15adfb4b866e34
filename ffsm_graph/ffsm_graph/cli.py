"""``./ffsm``: the user's single entry point.

Each sub-command lives in its own module and registers its arguments through a
``add_arguments(parser)`` / ``main(args) -> int`` pair, imported lazily so that
``./ffsm topic`` does not pay for matplotlib and ``./ffsm eval`` does not import rclpy.
"""
from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# sub-command -> (module, one-line help). Looked up by name: 'bench' is a plugin from the package above
# this one (ffsm_bench, optional: "not implemented" without it), not an import (tests/test_layers.py).
COMMANDS: dict[str, tuple[str, str]] = {
    'demo': ('ffsm_graph.cmd_demo', 'run the paper scenario in lockstep, record, evaluate, print the figures'),
    'test': ('', 'run the test suite (pytest; extra arguments are passed to pytest)'),
    'run': ('ffsm_graph.cmd_run', 'run a scenario YAML with the recorder, then evaluate the bag'),
    'eval': ('ffsm_graph.cmd_eval', 'evaluate a recorded bag: metrics table, JSON, plots, report'),
    'bag': ('ffsm_graph.cmd_bag', 'bag tools: info, reindex'),
    'topic': ('ffsm_graph.topic_tool', 'inspect a live ROS 2 graph: list, info, echo, hz'),
    'param': ('ffsm_graph.param_tool', "a running node's parameters: list, get, describe, set, dump"),
    'campaign': ('ffsm_graph.campaign', 'scenario campaigns: draw, run (pure or graph, parallel, Dask), '
                 'measure safety, tracking and CF over many scenarios; report'),
    'bench': ('ffsm_bench.cmd_bench', 'benchmarks: controller step, plant, graph, IPOPT peer'),
    'golden': ('ffsm_graph.golden', 'golden runs: update (re-record on purpose) or check (re-run and compare)'),
}


def _run_tests(extra: list[str]) -> int:
    from ffsm_graph import share
    if not share.in_source_tree():
        print('ffsm test: the test suite runs from a checkout (./ffsm test there); this ffsm is installed '
              f'({Path(__file__).parent})', file=sys.stderr)
        return 2
    cmd = [sys.executable, '-m', 'pytest', *extra]
    print('ffsm: ' + ' '.join(cmd), file=sys.stderr, flush=True)
    return subprocess.call(cmd, cwd=ROOT)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog='ffsm', description='ffsm-nmpc: NMPC of a free-floating satellite manipulator on ROS 2 Jazzy')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    if argv and argv[0] == 'test':
        return _run_tests(argv[1:])
    modules = {}
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if not module_name:
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            module = None
        modules[name] = module
        if module is not None and hasattr(module, 'add_arguments'):
            module.add_arguments(p)
    args, rest = parser.parse_known_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    module = modules.get(args.command)
    if module is None:
        print(f'ffsm {args.command}: not implemented yet in this checkout (see the open issues).',
              file=sys.stderr)
        return 3
    if rest:
        parser.error(f'unrecognized arguments: {" ".join(rest)}')
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    return int(module.main(args) or 0)


if __name__ == '__main__':
    sys.exit(main())
