#!/usr/bin/env python3
"""Re-layer the packages (issue 18): move modules between packages and rewrite every reference.

    python tools/relayer.py            # git mv the modules still at their old place, rewrite references
    python tools/relayer.py --rewrite  # only rewrite references (code merged after the move: run this)
    python tools/relayer.py --check    # exit 1 if any file still names an old module

``MOVES`` is the module map (old -> new). Re-running is safe: a module already moved is skipped and the
rewrite is idempotent. References rewritten in every tracked text file (.py, .md, .yaml, .toml, .cfg,
.json, .txt, launch files):

- ``from OLD_PKG.MOD import ...`` / ``import OLD_PKG.MOD`` / dotted ``OLD_PKG.MOD`` in code, strings
  (importlib names, monkeypatch targets, console_scripts ``OLD_PKG.MOD:func``) and docs;
- ``from OLD_PKG import MOD[, MOD2 as M2, ...]`` (split by destination package; names that did not
  move stay with OLD_PKG);
- source paths ``OLD_PKG/OLD_PKG/MOD.py``.

Symbol-level moves (a function or constant moved to another module, the old module re-exporting it
or not) are listed in ``SYMBOLS`` and rewritten in ``from MODULE import NAME`` lines only.
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (old package, module) -> new package (the module keeps its name unless NEW_NAMES says otherwise)
_M = {
    'ffsm_model': ['paramspec', 'model_params'],
    'ffsm_interfaces': ['topics', 'cdr', 'convert', 'rosparams', 'spin', 'admission', 'gidtake', 'stopsignal',
                        'entry', 'startgate'],
    'ffsm_recorder': ['recorder', 'bagtools', 'tf_tree', 'foxglove_bridge'],
    'ffsm_eval': ['evaluation', 'plots', 'report', 'campaign_metrics', 'avoidability'],
    'ffsm_bench': ['bench', 'machine', 'peer_ipopt', 'cmd_bench'],
}
MOVES: dict[tuple[str, str], str] = {('ffsm_graph', m): pkg for pkg, mods in _M.items() for m in mods}
MOVES[('ffsm_nmpc_node', 'closed_loop')] = 'ffsm_eval'
# modules that leave the packages for tests/ (imported there as a top-level module: ``import fuzz``)
TO_TESTS = {('ffsm_graph', 'fuzz')}

# symbol moves: (old module, name) -> new module (``from OLD import NAME`` lines are rewritten)
SYMBOLS: dict[tuple[str, str], str] = {
    **{('ffsm_nmpc_node.mpc', n): 'ffsm_interfaces.step_info'
       for n in ('STATUS_CODES', 'FALLBACK_CODES', 'MODE_CODES', 'PREDICTOR_CODES', 'step_info_labels')},
    ('ffsm_nmpc_node.predictor', 'PREDICTOR_CODES'): 'ffsm_interfaces.step_info',
    **{('ffsm_bench.peer_ipopt', n): 'ffsm_eval.symbolic'
       for n in ('SymbolicModel', 'ensure_casadi')},
    # one IK at rest, one true clearance (ffsm_model; the old places re-export them)
    ('ffsm_eval.closed_loop', 'initial_configuration'): 'ffsm_model.ik',
    ('ffsm_eval.closed_loop', 'true_clearance'): 'ffsm_model.clearance',
    ('ffsm_eval.campaign_metrics', 'body_clearances'): 'ffsm_model.clearance',
    ('ffsm_nmpc_node.node', 'decode_path_cdr'): 'ffsm_interfaces.cdr',
}

TEXT_SUFFIXES = {'.py', '.md', '.urdf', '.yaml', '.yml', '.toml', '.cfg', '.json', '.txt', '.xml', '.sh', ''}
SKIP_PARTS = {'.git', '.venv', 'build', 'install', 'log', '__pycache__', 'bags'}
SELF = Path(__file__).resolve()


def _git(*args: str) -> str:
    return subprocess.run(['git', *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout


def move_files() -> None:
    for (old, mod), new in MOVES.items():
        src = ROOT / old / old / f'{mod}.py'
        dst = ROOT / new / new / f'{mod}.py'
        if src.exists() and not dst.exists():
            dst.parent.mkdir(parents=True, exist_ok=True)
            _git('mv', str(src.relative_to(ROOT)), str(dst.relative_to(ROOT)))
            print(f'moved {src.relative_to(ROOT)} -> {dst.relative_to(ROOT)}')
    for old, mod in TO_TESTS:
        src = ROOT / old / old / f'{mod}.py'
        dst = ROOT / 'tests' / f'{mod}.py'
        if src.exists() and not dst.exists():
            _git('mv', str(src.relative_to(ROOT)), str(dst.relative_to(ROOT)))
            print(f'moved {src.relative_to(ROOT)} -> {dst.relative_to(ROOT)}')


def _from_import_sub(text: str) -> str:
    """``from OLD_PKG import a, b as c`` -> one line per destination package."""
    olds = sorted({o for o, _ in MOVES} | {o for o, _ in TO_TESTS})
    pat = re.compile(r'^(?P<ind>[ \t]*)from (?P<pkg>' + '|'.join(olds)
                     + r') import (?P<names>\([^)]*\)|[^\n#]*?)(?P<tail>[ \t]*(#[^\n]*)?)$', re.M)

    def repl(m: re.Match) -> str:
        pkg, names = m['pkg'], m['names'].strip()
        items = [s.strip() for s in names.strip('()').replace('\n', ' ').split(',') if s.strip()]
        groups: dict[str, list[str]] = {}
        lines_tests = []
        for it in items:
            base = it.split(' as ')[0].strip()
            if (pkg, base) in TO_TESTS:
                alias = it.split(' as ')[1].strip() if ' as ' in it else None
                lines_tests.append(f'import {base}' + (f' as {alias}' if alias and alias != base else ''))
                continue
            groups.setdefault(MOVES.get((pkg, base), pkg), []).append(it)
        if set(groups) <= {pkg} and not lines_tests:
            return m[0]
        out = [f'{m["ind"]}{ln}' for ln in lines_tests]
        for dest, its in groups.items():
            out.append(f'{m["ind"]}from {dest} import {", ".join(its)}')
        out[-1] += m['tail'] or ''
        return '\n'.join(out)
    return pat.sub(repl, text)


def rewrite_text(text: str) -> str:
    text = _from_import_sub(text)
    for (old, mod), new in MOVES.items():
        text = re.sub(rf'\b{old}/{old}/{mod}\.py\b', f'{new}/{new}/{mod}.py', text)
        text = re.sub(rf'(?<![\w/.]){old}\.{mod}\b', f'{new}.{mod}', text)
    for old, mod in TO_TESTS:
        text = re.sub(rf'\b{old}/{old}/{mod}\.py\b', f'tests/{mod}.py', text)
        text = re.sub(rf'(?<![\w/.])import {old}\.{mod}\b', f'import {mod}', text)
    for (mod, name), new in SYMBOLS.items():
        def repl(m: re.Match, name=name, new=new) -> str:
            items = [s.strip() for s in m['names'].strip('()').replace('\n', ' ').split(',') if s.strip()]
            keep = [i for i in items if i.split(' as ')[0].strip() != name]
            moved = [i for i in items if i.split(' as ')[0].strip() == name]
            if not moved:
                return m[0]
            out = ([f'{m["ind"]}from {mod} import {", ".join(keep)}'] if keep else [])
            out.append(f'{m["ind"]}from {new} import {", ".join(moved)}')
            return '\n'.join(out)
        text = re.sub(rf'^(?P<ind>[ \t]*)from {re.escape(mod)} import (?P<names>\([^)]*\)|[^\n#]*)$',
                      repl, text, flags=re.M)
    return text


def files() -> list[Path]:
    out = []
    for rel in _git('ls-files').splitlines():
        p = ROOT / rel
        if p.resolve() == SELF or set(Path(rel).parts) & SKIP_PARTS or p.is_symlink() or not p.is_file():
            continue
        if p.suffix in TEXT_SUFFIXES or rel.endswith('.launch.py') or p.name == 'ffsm':
            out.append(p)
    return out


def rewrite(check: bool = False) -> int:
    changed = 0
    for p in files():
        try:
            text = p.read_text()
        except UnicodeDecodeError:
            continue
        new = rewrite_text(text)
        if new != text:
            changed += 1
            if check:
                print(f'{p.relative_to(ROOT)}: names a moved module')
            else:
                p.write_text(new)
                print(f'rewrote {p.relative_to(ROOT)}')
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rewrite', action='store_true', help='only rewrite references (no git mv)')
    ap.add_argument('--check', action='store_true', help='exit 1 if a file still names an old module')
    a = ap.parse_args(argv)
    if a.check:
        return 1 if rewrite(check=True) else 0
    if not a.rewrite:
        move_files()
    rewrite()
    return 0


if __name__ == '__main__':
    sys.exit(main())
