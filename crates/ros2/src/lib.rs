//! ROS 2 front-end: a node (on the pure-Rust `ros2-client`, RustDDS underneath) that classifies the boxes
//! of a detector with lore over gRPC and publishes lore's answers as `vision_msgs/Detection2DArray`, runs
//! teaching and observation sessions from ROS services, and the same pipeline over rosbag2 recordings
//! (`lore-ros2 replay`). docs/ros2.md gives the topics, message conventions and services.

pub mod bag;
pub mod convert;
pub mod msgs;
pub mod node;
pub mod pipeline;
pub mod replay;
pub mod sync;

/// The input and output topics and how they are matched, shared by the node and the replay.
#[derive(clap::Args, Debug, Clone)]
pub struct Topics {
    /// Colour image (sensor_msgs/Image: rgb8, bgr8, rgba8, bgra8 or mono8).
    #[arg(
        long,
        env = "LORE_ROS_COLOR_TOPIC",
        default_value = "/camera/color/image_raw"
    )]
    pub color_topic: String,
    /// Depth image registered to the colour one (sensor_msgs/Image: 16UC1 millimetres or 32FC1 metres).
    #[arg(
        long,
        env = "LORE_ROS_DEPTH_TOPIC",
        default_value = "/camera/aligned_depth_to_color/image_raw"
    )]
    pub depth_topic: String,
    /// Boxes to classify (vision_msgs/Detection2DArray).
    #[arg(long, env = "LORE_ROS_DETECTIONS_TOPIC", default_value = "/detections")]
    pub detections_topic: String,
    /// lore's answers (vision_msgs/Detection2DArray).
    #[arg(
        long,
        env = "LORE_ROS_OUTPUT_TOPIC",
        default_value = "/lore/detections"
    )]
    pub output_topic: String,
    /// Largest stamp difference between the detections and each image of a matched triple.
    #[arg(long, env = "LORE_ROS_SYNC_TOLERANCE_MS", default_value_t = 50)]
    pub sync_tolerance_ms: u64,
    /// Messages kept per input while waiting for a match.
    #[arg(long, env = "LORE_ROS_SYNC_QUEUE", default_value_t = 8)]
    pub sync_queue: usize,
}
