"""colcon / ament_python build of the obstacle_node package (a full ROS 2 install builds it with colcon).

The repository root's pyproject.toml installs the same sources into the project venv; this file
exists so that `colcon build` in ros2_ws/ works as for any ROS 2 Python package.
"""
from setuptools import find_packages, setup

package_name = 'obstacle_node'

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
    description='Moving obstacle node: scripted spheres with position, velocity and radius.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'obstacle_node = obstacle_node.entry:main'
        ],
    },
)
