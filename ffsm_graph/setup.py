"""colcon / ament_python build of the ffsm_graph package (a full ROS 2 install builds it with colcon).

The repository root's pyproject.toml installs the same sources into the project venv; this file
exists so that `colcon build` in ros2_ws/ works as for any ROS 2 Python package.
"""
import glob
import os

from setuptools import find_packages, setup

package_name = 'ffsm_graph'
HERE = os.path.dirname(os.path.realpath(__file__))


def _files(pattern):
    """Files matching ``pattern`` (relative to this package folder, may leave it: ../ros2_ws/...)."""
    return sorted(os.path.relpath(f, HERE) for f in glob.glob(os.path.join(HERE, pattern)) if os.path.isfile(f))


def _tree(dest, src):
    """(share/<pkg>/<dest>/<sub>, [files]) for every folder under ``src`` (relative to this folder)."""
    out = []
    for dirpath, _, filenames in sorted(os.walk(os.path.join(HERE, src))):
        files = sorted(os.path.relpath(os.path.join(dirpath, f), HERE) for f in filenames
                       if not f.endswith(('.pyc', '~')))
        if files:
            sub = os.path.relpath(dirpath, os.path.join(HERE, src))
            out.append((os.path.normpath(os.path.join('share', package_name, dest, sub)), files))
    return out


# data files: ffsm_graph.share finds them under share/ffsm_graph/ in the install
DATA = (_tree('scenarios', '../ros2_ws/scenarios') + _tree('params', '../ros2_ws/params')
        + _tree('launch', 'launch') + _tree('urdf', 'urdf') + _tree('foxglove', 'foxglove'))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ] + DATA,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ffsm-nmpc maintainers',
    maintainer_email='maintainers@ffsm-nmpc.invalid',
    description='The graph of ffsm-nmpc: scenarios, launcher, ROS domains, golden runs, topic and parameter tools, campaigns, launch files, the ./ffsm CLI.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ffsm = ffsm_graph.cli:main',
        ],
    },
)
