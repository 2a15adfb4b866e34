"""colcon / ament_python build of the ffsm_eval package (a full ROS 2 install builds it with colcon).

The repository root's pyproject.toml installs the same sources into the project venv; this file
exists so that `colcon build` in ros2_ws/ works as for any ROS 2 Python package.
"""
from setuptools import find_packages, setup

package_name = 'ffsm_eval'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ffsm-nmpc maintainers',
    maintainer_email='maintainers@ffsm-nmpc.invalid',
    description='Evaluation of ffsm-nmpc runs (no rclpy): bag metrics, plots, report, campaign metrics, the pure closed loop, the avoidability check.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
    },
)
