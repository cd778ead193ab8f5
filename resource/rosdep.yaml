# rosdep rule for the one key of package.xml that rosdistro's rosdep/python.yaml does not have
# (mcap, a test dependency; python3-numba, python3-rosbags-pip and mcap-ros2-support come from
# rosdistro). Use with
#   echo "yaml file://$PWD/resource/rosdep.yaml" | \
#     sudo tee /etc/ros/rosdep/sources.list.d/50-trackdyn-odom.list && rosdep update
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
