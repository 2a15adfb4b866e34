"""Where the shipped data files are: a source checkout or a colcon install (ament_index).

    share_dir()            the root of the data files
    data_path('scenarios') one of the folders below (a Path; ConfigError if it is not there)

| folder      | source checkout            | colcon install (``share/ffsm_graph/``)  |
|-------------|----------------------------|-----------------------------------------|
| scenarios   | ``ros2_ws/scenarios``      | ``scenarios``                           |
| params      | ``ros2_ws/params``         | ``params``                              |
| launch      | ``ffsm_graph/launch``      | ``launch`` (``ros2 launch ffsm_graph``) |
| urdf        | ``ffsm_graph/urdf``        | ``urdf``                                |
| foxglove    | ``ffsm_graph/foxglove``    | ``foxglove``                            |

A source checkout is recognised by ``ros2_ws/scenarios`` two folders above this package (also with
the editable install of ``./ffsm``). Otherwise the package is installed: the share directory comes
from ``ament_index_python`` (``get_package_share_directory('ffsm_graph')``, i.e. the sourced
workspace's AMENT_PREFIX_PATH), falling back to ``<prefix>/share/ffsm_graph`` derived from this
file's location (``<prefix>/lib/pythonX.Y/site-packages/ffsm_graph``) when the workspace is not
sourced. ``FFSM_SHARE_DIR`` overrides both (a directory laid out like the install's).
"""
from __future__ import annotations

import os
from pathlib import Path

from ffsm_model.errors import ConfigError

__all__ = ['PACKAGE', 'SOURCE_ROOT', 'FOLDERS', 'in_source_tree', 'share_dir', 'data_path']

PACKAGE = 'ffsm_graph'
_HERE = Path(__file__).resolve().parent
SOURCE_ROOT = _HERE.parents[1]
# folder -> its place in a source checkout (relative to the repository root)
FOLDERS: dict[str, str] = {
    'scenarios': 'ros2_ws/scenarios',
    'params': 'ros2_ws/params',
    'launch': 'ffsm_graph/launch',
    'urdf': 'ffsm_graph/urdf',
    'foxglove': 'ffsm_graph/foxglove',
}


def in_source_tree() -> bool:
    """True when this module runs from a checkout (``./ffsm``, tests), False in an install."""
    return (SOURCE_ROOT / FOLDERS['scenarios']).is_dir() and not os.environ.get('FFSM_SHARE_DIR')


def _installed_share(strict: bool = True) -> Path:
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:      # not a ROS environment: only the location fallback
        PackageNotFoundError = LookupError  # noqa: N806
        get_package_share_directory = None
    if get_package_share_directory is not None:
        try:
            return Path(get_package_share_directory(PACKAGE))
        except (PackageNotFoundError, ValueError, LookupError):
            pass
    # <prefix>/lib/pythonX.Y/site-packages/ffsm_graph -> <prefix>/share/ffsm_graph
    if len(_HERE.parents) > 3 and (_HERE.parents[3] / 'share' / PACKAGE).is_dir():
        return _HERE.parents[3] / 'share' / PACKAGE
    if not strict:
        return _HERE.parents[3] / 'share' / PACKAGE if len(_HERE.parents) > 3 else _HERE / 'share'
    raise ConfigError('share', f'{PACKAGE} is installed ({_HERE}) but its share directory is not found: '
                      f'source the workspace (install/setup.bash) or set FFSM_SHARE_DIR')


def share_dir(strict: bool = True) -> Path:
    """The root of the data files: the repository root (source) or ``share/ffsm_graph`` (install).
    ``strict=False``: the best guess instead of a ConfigError when an install's share is not found."""
    override = os.environ.get('FFSM_SHARE_DIR')
    if override:
        return Path(override)
    if in_source_tree():
        return SOURCE_ROOT
    return _installed_share(strict)


def data_path(folder: str, strict: bool = True) -> Path:
    """The directory of one kind of data file (``scenarios``, ``params``, ``launch``, ``urdf``,
    ``foxglove``), in the checkout or the install (``strict``: see :func:`share_dir`)."""
    if folder not in FOLDERS:
        raise ValueError(f'unknown data folder {folder!r}; one of {", ".join(FOLDERS)}')
    if os.environ.get('FFSM_SHARE_DIR') or not in_source_tree():
        return share_dir(strict) / folder
    return SOURCE_ROOT / FOLDERS[folder]
