"""Per-run ROS_DOMAIN_ID allocation: one exclusive lock file per domain id, shared machine-wide.

DDS traffic is shared by every process on the machine, so every graph run (the launcher) and every
test that creates DDS participants (the ``ros_domain`` fixture of tests/conftest.py) holds a lease on
its own domain id for as long as it uses it::

    with acquire_domain() as lease:          # lease.id is an int in [lo, hi]
        os.environ['ROS_DOMAIN_ID'] = str(lease.id)

A lease is an ``fcntl.flock(LOCK_EX)`` on ``<lock dir>/<id>.lock`` (default ``/tmp/ffsm-domains``,
override with ``FFSM_DOMAIN_LOCK_DIR``). The kernel drops the lock when the holding process dies, so
a crashed run never blocks an id. Ids are tried least-recently-released first (the lock file's mtime
is touched on release): a participant killed with SIGKILL stays in its peers' discovery caches until
its lease expires, so re-using a just-released id is the last resort.

The pool is ``FFSM_DOMAIN_RANGE`` (``lo-hi``, inclusive), default ``20-99``. Fast DDS maps domain d
to UDP ports 7400 + 250 d + ..., valid for d <= 232; ids 0 (everyone's default) and the 100-199 range
(manual experiments) are kept out of the default pool.

Discovery speed (``dds_env``): Fast DDS re-announces a participant every 3 s by default, and a
participant that starts after another one only matches it at that peer's next announcement, so a
node joining a running graph waited up to 3 s. Our processes get a Fast DDS default profile with a
0.5 s announcement period and a 4 s lease (a node killed with SIGKILL leaves the graph within 4 s
instead of 20 s), unless the user set FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE
or FFSM_DDS_PROFILE=0.

Pure standard library: importable without rclpy.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import random
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ffsm_model.errors import ConfigError

__all__ = ['DEFAULT_RANGE', 'DomainLease', 'acquire_domain', 'domain_range', 'lock_dir', 'NoFreeDomain',
           'dds_env', 'FASTDDS_PROFILE']

DEFAULT_RANGE = (20, 99)
MAX_DOMAIN_ID = 232


class NoFreeDomain(RuntimeError):
    """Every id of the pool is locked (or busy) right now."""


def lock_dir() -> Path:
    """Directory of the per-id lock files (created world-writable, sticky, on first use)."""
    path = Path(os.environ.get('FFSM_DOMAIN_LOCK_DIR', '/tmp/ffsm-domains'))
    if not path.is_dir():
        path.mkdir(parents=True, exist_ok=True)
        try:
            os.chmod(path, 0o1777)
        except OSError:
            pass
    return path


def domain_range(text: str | None = None) -> tuple[int, int]:
    """Parse ``lo-hi`` (default: ``FFSM_DOMAIN_RANGE`` or 20-99) into an inclusive pair."""
    text = os.environ.get('FFSM_DOMAIN_RANGE') if text is None else text
    if not text:
        return DEFAULT_RANGE
    try:
        lo_s, hi_s = text.split('-')
        lo, hi = int(lo_s), int(hi_s)
    except ValueError:
        raise ConfigError('FFSM_DOMAIN_RANGE', 'expected "lo-hi" with integers', text) from None
    if not 0 <= lo <= hi <= MAX_DOMAIN_ID:
        raise ConfigError('FFSM_DOMAIN_RANGE', f'need 0 <= lo <= hi <= {MAX_DOMAIN_ID}', text)
    return lo, hi


@dataclass
class DomainLease:
    """An exclusive hold on one domain id; release() (or leaving the ``with`` block) frees it."""
    id: int
    path: Path
    _fd: int | None = field(default=None, repr=False)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.utime(self.path)       # least-recently-released ids are preferred by the next acquire
        except OSError:
            pass
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __del__(self) -> None:   # best effort; the kernel frees the lock at exit anyway
        try:
            self.release()
        except Exception:
            pass


def try_lock(domain_id: int) -> DomainLease | None:
    """Lock ``domain_id`` without waiting; None if someone (this process included) holds it."""
    path = lock_dir() / f'{domain_id}.lock'
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    os.ftruncate(fd, 0)
    os.write(fd, f'{os.getpid()}\n'.encode())
    return DomainLease(domain_id, path, fd)


def _last_release(domain_id: int, directory: Path) -> float:
    try:
        return (directory / f'{domain_id}.lock').stat().st_mtime
    except FileNotFoundError:
        return 0.0


def acquire_domain(id_range: tuple[int, int] | None = None,
                   is_free: Callable[[int], bool] | None = None,
                   timeout: float = 10.0) -> DomainLease:
    """Lease a free domain id of ``id_range`` (default ``domain_range()``).

    Parameters
    ----------
    id_range : (lo, hi) inclusive pool.
    is_free : optional extra check, called with a locked id (e.g. "no participant is on it yet");
        an id that fails it is released and skipped.
    timeout : [s] keep retrying this long when every id is held, then raise NoFreeDomain.
    """
    lo, hi = domain_range() if id_range is None else id_range
    directory = lock_dir()
    deadline = time.monotonic() + timeout
    busy: set[int] = set()
    while True:
        ids = list(range(lo, hi + 1))
        random.shuffle(ids)                       # ties (never used) broken at random
        ids.sort(key=lambda d: (d in busy, _last_release(d, directory)))
        for domain_id in ids:
            lease = try_lock(domain_id)
            if lease is None:
                continue
            if is_free is not None and not is_free(domain_id):
                busy.add(domain_id)
                lease._fd, fd = None, lease._fd     # release without touching the mtime
                fcntl.flock(fd, fcntl.LOCK_UN)
                os.close(fd)
                continue
            return lease
        if time.monotonic() > deadline:
            raise NoFreeDomain(f'no free ROS_DOMAIN_ID in {lo}-{hi} (lock files in {directory}); '
                               'set FFSM_DOMAIN_RANGE or pass a domain explicitly')
        time.sleep(0.2)


FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by ffsm_graph.domains: faster discovery of late joiners, shorter lease of dead participants -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="ffsm_default_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>4</sec><nanosec>0</nanosec></leaseDuration>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""
_PROFILE_VARS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def dds_env(environ: dict[str, str] | None = None) -> dict[str, str]:
    """Environment variables that give a process our Fast DDS discovery profile (see the module
    docstring); empty if ``environ`` (default os.environ) already names a profile file."""
    environ = os.environ if environ is None else environ
    if any(environ.get(k) for k in _PROFILE_VARS) or environ.get('FFSM_DDS_PROFILE', '1') == '0':
        return {}
    directory = Path(tempfile.gettempdir()) / f'ffsm-{os.getuid()}'
    directory.mkdir(mode=0o700, exist_ok=True)
    digest = hashlib.sha256(FASTDDS_PROFILE.encode()).hexdigest()[:12]
    path = directory / f'fastdds-profile-{digest}.xml'
    if not path.exists():
        tmp = directory / f'.{path.name}.{os.getpid()}'
        tmp.write_text(FASTDDS_PROFILE)
        os.replace(tmp, path)
    return {'FASTRTPS_DEFAULT_PROFILES_FILE': str(path)}
