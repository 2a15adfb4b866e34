"""``./ffsm`` bootstrap: creates the venv on first use, re-installs only when the pins change.

Runs a copy of the real script in a scratch tree whose "python3.11" is a fake that logs what it is
asked to do (no network, no real venv), so the stamp logic is exercised as the user meets it.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FAKE_PYTHON = r'''#!/usr/bin/env bash
echo "$(basename "$(dirname "$0")")/$(basename "$0") $*" >> "$FAKE_LOG"
case "$1" in
  -c) exit 0 ;;
  --version) echo "Python 3.11.99"; exit 0 ;;
  -m)
    case "$2" in
      venv) mkdir -p "$3/bin" && cp "$0" "$3/bin/python"; exit 0 ;;
      pip) if [ "${FAKE_PIP_FAIL:-0}" = 1 ] && [[ " $* " == *" -e "* ]]; then
             echo "Collecting broken"; echo "ERROR: no matching distribution"; exit 1
           fi
           echo "Collecting something"; exit 0 ;;
      ffsm_graph.cli) shift 2; echo "CLI $*"; exit 0 ;;
    esac ;;
esac
exit 0
'''


@pytest.fixture
def tree(tmp_path):
    shutil.copy(ROOT / 'ffsm', tmp_path / 'ffsm')
    (tmp_path / 'constraints.txt').write_text('numpy==1.0\n')
    (tmp_path / 'pyproject.toml').write_text('[project]\nname = "x"\n')
    fake = tmp_path / 'fakebin' / 'python3.11'
    fake.parent.mkdir()
    fake.write_text(FAKE_PYTHON)
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    return tmp_path


def _clean_env() -> dict[str, str]:
    """os.environ without the bootstrap's own variables (.ci/run sets them for the second interpreter)."""
    return {k: v for k, v in os.environ.items() if k not in ('FFSM_PYTHON', 'FFSM_VENV')}


def run(tree: Path, *args: str, **env) -> tuple[subprocess.CompletedProcess, list[str]]:
    log = tree / 'calls.log'
    log.write_text('')
    full_env = dict(_clean_env(), FFSM_PYTHON=str(tree / 'fakebin' / 'python3.11'), FAKE_LOG=str(log), **env)
    r = subprocess.run([str(tree / 'ffsm'), *args], env=full_env, capture_output=True, text=True, timeout=60)
    return r, log.read_text().splitlines()


def expected_stamp(tree: Path) -> str:
    data = (tree / 'constraints.txt').read_bytes() + (tree / 'pyproject.toml').read_bytes()
    return hashlib.sha256(data).hexdigest()


def test_install_only_when_pins_change(tree):
    stamp = tree / '.venv' / '.ffsm-install-stamp'
    # 1. first use: venv created, pinned install, stamp written, then the CLI runs
    r, calls = run(tree, 'topic', 'list')
    assert r.returncode == 0, r.stderr
    assert any(c.startswith('fakebin/python3.11 -m venv') for c in calls)
    assert any(' -m pip install ' in c and '-c ' + str(tree / 'constraints.txt') in c for c in calls)
    assert 'first use: creating' in r.stderr and 'venv ready' in r.stderr
    assert r.stdout.strip() == 'CLI topic list'
    assert stamp.read_text().strip() == expected_stamp(tree)

    # 2. pins unchanged: no pip, no venv, straight to the CLI
    r, calls = run(tree, 'test', '-q')
    assert r.returncode == 0 and r.stdout.strip() == 'CLI test -q'
    assert calls == ['bin/python -m ffsm_graph.cli test -q'] and r.stderr == ''

    # 3. pins changed and the install fails: clear error, stamp kept old so the next run retries
    old = stamp.read_text()
    (tree / 'constraints.txt').write_text('numpy==2.0\n')
    r, calls = run(tree, 'demo', FAKE_PIP_FAIL='1')
    assert r.returncode == 2
    assert 're-installing' in r.stderr and 'installation into' in r.stderr and 'no matching distribution' in r.stderr
    assert not any('ffsm_graph.cli' in c for c in calls)
    assert stamp.read_text() == old

    # 4. retry succeeds; the venv is reused (not re-created), the stamp follows the new pins
    r, calls = run(tree, 'demo')
    assert r.returncode == 0 and r.stdout.strip() == 'CLI demo'
    assert not any(' -m venv' in c for c in calls)
    assert any(' -m pip install ' in c for c in calls)
    assert stamp.read_text().strip() == expected_stamp(tree)


def test_kernels_recompile_once_when_their_sources_change(tree):
    """A changed numba kernel source (a pull, a branch) recompiles the venv's cache once, before the
    CLI runs (a controller compiling for ~30 s at its first start can miss the graph's discovery);
    no re-install."""
    r, _ = run(tree, 'topic', 'list')                       # first use: install + compile
    assert r.returncode == 0 and 'compiling the controller' in r.stderr
    kernels = tree / 'ffsm_nmpc_node' / 'ffsm_nmpc_node' / 'kernels.py'
    kernels.parent.mkdir(parents=True)
    kernels.write_text('# a changed kernel\n')
    r, calls = run(tree, 'demo')
    assert r.returncode == 0 and r.stdout.strip() == 'CLI demo'
    assert 'sources changed' in r.stderr and 'compiling the controller' in r.stderr
    assert any(c.startswith('bin/python -c ') for c in calls)
    assert not any(' -m pip ' in c or ' -m venv' in c for c in calls)
    r, calls = run(tree, 'demo')                            # compiled: straight to the CLI
    assert calls == ['bin/python -m ffsm_graph.cli demo'] and r.stderr == ''


def _script_stamp(tree: Path) -> str:
    """The script's own stamp() function, run on ``tree`` (each install round costs ~5 s)."""
    body = subprocess.run(['sed', '-n', '/^stamp()/,/^}/p', str(tree / 'ffsm')], capture_output=True,
                          text=True, check=True).stdout
    assert body.startswith('stamp()')
    return subprocess.run(['bash', '-c', f'ROOT={tree}\n{body}\nstamp'], capture_output=True, text=True,
                          check=True).stdout.strip()


def test_stamp_covers_constraints_and_pyproject(tree):
    first = _script_stamp(tree)
    assert first == expected_stamp(tree)
    (tree / 'pyproject.toml').write_text('[project]\nname = "y"\n')
    second = _script_stamp(tree)
    assert second != first and second == expected_stamp(tree)
    (tree / 'constraints.txt').write_text('numpy==3.0\n')
    assert _script_stamp(tree) not in (first, second)


def test_needs_python_311_or_312(tree, tmp_path):
    wrong = tmp_path / 'py39'
    wrong.write_text('#!/usr/bin/env bash\nexit 1\n')      # fails the 3.11 / 3.12 version check
    wrong.chmod(0o755)
    tools = tmp_path / 'tools'                                # a PATH without any python
    tools.mkdir()
    for name in ('bash', 'env', 'cat', 'sha256sum', 'cut', 'dirname', 'grep', 'sleep', 'tail'):
        found = shutil.which(name)
        if found:
            (tools / name).symlink_to(found)
    env = dict(_clean_env(), FFSM_PYTHON=str(wrong), PATH=str(tools))
    r = subprocess.run([str(tree / 'ffsm'), 'demo'], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert 'Python 3.11 or 3.12 is required' in r.stderr and 'FFSM_PYTHON' in r.stderr
    assert not (tree / '.venv').exists()


def _real_python(minor: int) -> str | None:
    """A python3.<minor> that runs (a pyenv shim of an inactive version does not), else None."""
    import glob
    cands = [shutil.which(f'python3.{minor}')] + sorted(glob.glob(os.path.expanduser(
        f'~/.pyenv/versions/3.{minor}.*/bin/python3.{minor}')))
    for c in cands:
        if c and subprocess.run([c, '-c', 'pass'], capture_output=True).returncode == 0:
            return c
    return None


@pytest.mark.parametrize('minor', [11, 12])
def test_version_check_accepts_real_311_and_312(minor):
    """The script's own version check, run by a real interpreter of each supported version."""
    py = _real_python(minor)
    if py is None:
        pytest.skip(f'no runnable python3.{minor} here')
    check = subprocess.run(['sed', '-n', "s/^VERSION_CHECK='\\(.*\\)'$/\\1/p", str(ROOT / 'ffsm')],
                           capture_output=True, text=True, check=True).stdout.strip()
    assert 'sys.version_info' in check
    assert subprocess.run([py, '-c', check]).returncode == 0
    # and one outside the range is refused by the same check
    assert subprocess.run([py, '-c', check.replace('(3, 11), (3, 12)', '(2, 7),')]).returncode == 1


def test_python_of_the_venv_must_match_ffsm_python(tree, tmp_path):
    """An existing venv of one version and FFSM_PYTHON of another: a clear error, nothing touched."""
    def fake(path: Path, version: str) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text('#!/usr/bin/env bash\nif [ "$1" = -c ]; then echo %s; exit 0; fi\nexit 0\n' % version)
        path.chmod(0o755)
    fake(tree / '.venv' / 'bin' / 'python', '3.11')
    fake(tmp_path / 'py312' / 'python3.12', '3.12')
    env = dict(_clean_env(), FFSM_PYTHON=str(tmp_path / 'py312' / 'python3.12'))
    r = subprocess.run([str(tree / 'ffsm'), 'demo'], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert 'Python 3.11 venv but FFSM_PYTHON is Python 3.12' in r.stderr and 'FFSM_VENV=.venv-py312' in r.stderr


def test_ffsm_venv_selects_another_venv(tree):
    r, calls = run(tree, 'topic', 'list', FFSM_VENV='.venv-py312')
    assert r.returncode == 0, r.stderr
    assert (tree / '.venv-py312' / '.ffsm-install-stamp').read_text().strip() == expected_stamp(tree)
    assert not (tree / '.venv').exists()
    assert r.stdout.strip() == 'CLI topic list'
