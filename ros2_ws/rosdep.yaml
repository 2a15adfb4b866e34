# rosdep keys of this workspace that rosdistro does not have (pip installs of the versions pinned in
# ../constraints.txt). Keys rosdistro has (python3-numpy, python3-rosbags-pip, mcap-ros2-support,
# casadi-pip, ...) are used as they are. To let rosdep resolve these:
#   echo "yaml file://$PWD/ros2_ws/rosdep.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-ffsm-nmpc.list
#   rosdep update && rosdep install --from-paths ros2_ws/src --ignore-src -y
# tests/test_manifests.py checks that every key a package.xml uses is a rosdistro key or defined here.
python3-osqp-pip:
  debian:
    pip:
      packages: [osqp]
  ubuntu:
    pip:
      packages: [osqp]
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-dask-pip:
  debian:
    pip:
      packages: [dask, distributed]
  ubuntu:
    pip:
      packages: [dask, distributed]
python3-foxglove-sdk-pip:
  debian:
    pip:
      packages: [foxglove-sdk]
  ubuntu:
    pip:
      packages: [foxglove-sdk]
python3-daqp-pip:
  debian:
    pip:
      packages: [daqp]
  ubuntu:
    pip:
      packages: [daqp]
python3-piqp-pip:
  debian:
    pip:
      packages: [piqp]
  ubuntu:
    pip:
      packages: [piqp]
python3-numba-pip:
  debian:
    pip:
      packages: [numba]
  ubuntu:
    pip:
      packages: [numba]
