# rosdep rules for the keys of package.xml that rosdistro's rosdep/python.yaml does not have
# (python3-numba has rules only up to Ubuntu 20.04; rosbags and mcap have none). Use with
#   echo "yaml file://$PWD/rosdep/trackdyn_odom.yaml" | \
#     sudo tee /etc/ros/rosdep/sources.list.d/50-trackdyn-odom.list && rosdep update
python3-numba-pip:
  debian:
    pip:
      packages: [numba]
  ubuntu:
    pip:
      packages: [numba]
python3-rosbags-pip:
  debian:
    pip:
      packages: [rosbags]
  ubuntu:
    pip:
      packages: [rosbags]
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-mcap-ros2-support-pip:
  debian:
    pip:
      packages: [mcap-ros2-support]
  ubuntu:
    pip:
      packages: [mcap-ros2-support]
