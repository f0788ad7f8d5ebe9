"""The thin ROS 2 layer on top of the ROS-free core: node, messages, recording, replay."""
