//! The ROS 2 front-end end to end: a real `lore serve` on loopback taught Washington RGB-D crops, the
//! `lore-ros2 node` node as a child process talking DDS (ros2-client) with the test's own participant on a
//! random domain, and `lore-ros2 replay` over rosbag2 recordings written by the `rosbags` Python package in both
//! storages. Tests skip with a message when the data, python3 or rosbags are absent, unless
//! `LORE_REQUIRE_ROS=1`.

mod harness;

mod node;
mod replay;
