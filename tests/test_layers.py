"""One direction of imports (issue 18): every project import points down the layer order.

    level 0  ffsm_model                         pure: model, geometry, errors, paramspec, IK, clearance
    level 1  ffsm_interfaces                    the ROS contract: topics/QoS, cdr, convert, step_info, ...
    level 2  ffsm_sim, ffsm_nmpc_node, virtual_leader, obstacle_node, ffsm_recorder
    level 3  ffsm_eval                          evaluation, plots, report, closed loop (no rclpy)
    level 4  ffsm_graph                         scenarios, launcher, golden, tools, CLI, campaign
    level 5  ffsm_bench                         bench, machine, IPOPT peer

A module may import its own package and packages of a strictly lower level; packages of one level
do not import each other. Every import counts, at module level or inside a function (an import
inside a function is for laziness only, never to dodge a cycle). The one exception is the CLI's
sub-command table (``ffsm_graph.cli.COMMANDS``): it names ``ffsm_bench.cmd_bench`` by string and
reports "not installed" when it is missing, a plugin, not an import (``PLUGINS``).

Also: each package.xml declares (exec_depend) every project package its modules import, and only
packages of a lower level; ffsm_model and ffsm_eval never import rclpy.
"""
from __future__ import annotations

import ast
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LEVELS = {
    'ffsm_model': 0,
    'ffsm_interfaces': 1,
    'ffsm_sim': 2, 'ffsm_nmpc_node': 2, 'virtual_leader': 2, 'obstacle_node': 2, 'ffsm_recorder': 2,
    'ffsm_eval': 3,
    'ffsm_graph': 4,
    'ffsm_bench': 5,
}
PLUGINS = {('ffsm_graph', 'ffsm_bench.cmd_bench')}
NO_RCLPY = ('ffsm_model', 'ffsm_eval')


def _files(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg / pkg).glob('*.py'))


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) of every absolute import in ``path``, function-level ones included;
    ``from PKG import NAME`` yields ``PKG.NAME`` (NAME may be a module)."""
    out = []
    for n in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(n, ast.Import):
            out += [(n.lineno, a.name) for a in n.names]
        elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
            out += [(n.lineno, f'{n.module}.{a.name}') for a in n.names]
    return out


def project_imports(pkg: str) -> dict[str, list[str]]:
    """imported project package -> ['file:line', ...] for the modules of ``pkg``."""
    out: dict[str, list[str]] = {}
    for f in _files(pkg):
        for line, mod in imports(f):
            top = mod.split('.')[0]
            if top in LEVELS and top != pkg:
                out.setdefault(top, []).append(f'{f.relative_to(ROOT)}:{line}')
    return out


def test_every_package_with_a_manifest_has_a_level():
    found = {p.parent.name for p in ROOT.glob('*/package.xml')}
    assert found == set(LEVELS), (sorted(found - set(LEVELS)), sorted(set(LEVELS) - found))
    linked = {p.name for p in (ROOT / 'ros2_ws' / 'src').iterdir()}
    assert linked == set(LEVELS)


@pytest.mark.parametrize('pkg', sorted(LEVELS))
def test_imports_point_down(pkg):
    bad = [f'{where}: {pkg} (level {LEVELS[pkg]}) imports {dep} (level {LEVELS[dep]})'
           for dep, wheres in project_imports(pkg).items() if LEVELS[dep] >= LEVELS[pkg] for where in wheres]
    assert not bad, '\n'.join(bad)


@pytest.mark.parametrize('pkg', sorted(LEVELS))
def test_package_xml_declares_project_imports(pkg):
    root = ET.parse(ROOT / pkg / 'package.xml').getroot()
    declared = {e.text.strip() for tag in ('exec_depend', 'depend') for e in root.iter(tag)}
    declared_project = declared & set(LEVELS)
    imported = set(project_imports(pkg))
    assert imported <= declared_project, f'{pkg}/package.xml lacks {sorted(imported - declared_project)}'
    up = {d for d in declared_project if LEVELS[d] >= LEVELS[pkg]}
    assert not up, f'{pkg}/package.xml depends on {sorted(up)}: not below it'


@pytest.mark.parametrize('pkg', NO_RCLPY)
def test_pure_packages_never_import_rclpy(pkg):
    bad = [f'{f.relative_to(ROOT)}:{line}' for f in _files(pkg) for line, mod in imports(f)
           if mod.split('.')[0] == 'rclpy']
    assert not bad, bad


def test_cli_plugins_are_the_only_string_arrows_up():
    from ffsm_graph import cli
    up = {('ffsm_graph', m) for m, _ in cli.COMMANDS.values() if m and LEVELS[m.split('.')[0]] > LEVELS['ffsm_graph']}
    assert up == PLUGINS


def test_console_scripts_live_in_their_package():
    """A node package's executable runs code of that package (or below), never of a package above."""
    import re
    for setup in ROOT.glob('*/setup.py'):
        pkg = setup.parent.name
        for target in re.findall(r"'[A-Za-z0-9_]+\s*=\s*([A-Za-z0-9_]+)\.[A-Za-z0-9_.]+:[A-Za-z0-9_]+'",
                                 setup.read_text()):
            assert LEVELS[target] <= LEVELS[pkg], (setup, target)


def test_readme_repository_map_matches_the_tree():
    """The README's repository map lists exactly the folders with a package.xml as packages, and
    every folder it names exists."""
    import re
    text = (ROOT / 'README.md').read_text()
    section = text[text.index('## Repository map'):]
    section = section[:section.index('\n## ', 4)]
    rows = re.findall(r'^\| `([^`/]+)/` \| (.*) \|$', section, re.M)
    assert rows
    for folder, _ in rows:
        assert (ROOT / folder).is_dir(), f'README names {folder}/, which is not in the tree'
    listed = {f for f, what in rows if what.startswith('package')}
    assert listed == set(LEVELS), (sorted(listed ^ set(LEVELS)))
    for f, what in rows:
        if f in LEVELS:
            assert f'(level {LEVELS[f]}' in what, (f, what)


def test_every_package_has_a_page_and_the_doc_links_resolve():
    import re
    pages = (ROOT / 'docs' / 'packages.md').read_text()
    for pkg in LEVELS:
        assert f'`{pkg}`' in pages, f'docs/packages.md does not list {pkg}'
    for doc in [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]:
        for target in re.findall(r'\]\(([^)#:]+\.md)(?:#[^)]*)?\)', doc.read_text()):
            assert (doc.parent / target).is_file(), f'{doc.relative_to(ROOT)} links {target}, which is missing'
