//! ROS 2 messages as serde structs in the exact field order of their `.msg` definitions, so that CDR (the
//! encoding of DDS and of rosbag2) reads and writes them as any ROS 2 node does. Field names follow the
//! definitions; `Vec<u8>` payloads go through `serde_bytes` (a CDR `sequence<uint8>` is a length and the
//! bytes, which is what `serialize_bytes` writes).

use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// builtin_interfaces/msg/Time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn from_nanos(nanos: i64) -> Self {
        Self {
            sec: nanos.div_euclid(1_000_000_000) as i32,
            nanosec: nanos.rem_euclid(1_000_000_000) as u32,
        }
    }

    pub fn nanos(&self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// std_msgs/msg/Header.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// sensor_msgs/msg/Image.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// vision_msgs/msg/Point2D.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point2D {
    pub x: f64,
    pub y: f64,
}

/// vision_msgs/msg/Pose2D.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2D {
    pub position: Point2D,
    pub theta: f64,
}

/// vision_msgs/msg/BoundingBox2D: centre and full size in pixels.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox2D {
    pub center: Pose2D,
    pub size_x: f64,
    pub size_y: f64,
}

/// geometry_msgs/msg/Point.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// geometry_msgs/msg/Quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// geometry_msgs/msg/Pose.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `float64[36]`: a CDR fixed array is its elements with no length, which serde writes for a tuple (its
/// derive stops at arrays of 32).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl Serialize for Covariance {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut tuple = serializer.serialize_tuple(36)?;
        for value in &self.0 {
            tuple.serialize_element(value)?;
        }
        tuple.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Elements;
        impl<'de> Visitor<'de> for Elements {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 float64")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance, A::Error> {
                let mut out = [0.0; 36];
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot = seq
                        .next_element()?
                        .ok_or_else(|| de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(out))
            }
        }
        deserializer.deserialize_tuple(36, Elements)
    }
}

/// geometry_msgs/msg/PoseWithCovariance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Covariance,
}

/// vision_msgs/msg/ObjectHypothesis.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectHypothesis {
    pub class_id: String,
    pub score: f64,
}

/// vision_msgs/msg/ObjectHypothesisWithPose.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectHypothesisWithPose {
    pub hypothesis: ObjectHypothesis,
    pub pose: PoseWithCovariance,
}

/// vision_msgs/msg/Detection2D (vision_msgs 4.x, ROS 2 Humble and later).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection2D {
    pub header: Header,
    pub results: Vec<ObjectHypothesisWithPose>,
    pub bbox: BoundingBox2D,
    pub id: String,
}

/// vision_msgs/msg/Detection2DArray.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection2DArray {
    pub header: Header,
    pub detections: Vec<Detection2D>,
}

/// lore_msgs/msg/Viewpoint: degrees.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Viewpoint {
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
}

/// lore_msgs/msg/ObservationBelief: the fused belief of an observation session after each view.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObservationBelief {
    pub header: Header,
    pub session_id: String,
    pub detection_id: String,
    pub views: u32,
    pub category: String,
    pub confidence: f64,
    pub instance: String,
    pub instance_confidence: f64,
    pub unknown: bool,
    pub new_instance: bool,
    pub entropy: f64,
    pub done: bool,
    pub stop_reason: String,
    pub has_next_view: bool,
    pub next_view: Viewpoint,
}

/// lore_msgs/msg/TeachStatus: a teaching session's state after each offered view.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TeachStatus {
    pub header: Header,
    pub session_id: String,
    pub detection_id: String,
    pub category: String,
    pub instance: String,
    pub state: String,
    pub captured: u32,
    pub selected: u32,
    pub capture_more: bool,
    pub stop: String,
    pub committed: bool,
    pub stored: u32,
}

/// lore_msgs/srv/StartTeach request: teach `category` (and `instance`, empty for none) from the next views
/// of one detected box, named by `detection_id`, or by `box_index` in the latest detections when the id is
/// empty.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StartTeachRequest {
    pub category: String,
    pub instance: String,
    pub detection_id: String,
    pub box_index: i32,
    pub auto_commit: bool,
}

/// lore_msgs/srv/StartTeach and StartObservation response.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StartResponse {
    pub accepted: bool,
    pub session_id: String,
    pub detection_id: String,
    pub message: String,
}

/// lore_msgs/srv/StartObservation request.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StartObservationRequest {
    pub detection_id: String,
    pub box_index: i32,
}

/// lore_msgs/srv/EndSession request: `commit` true commits a teaching session, false aborts it; an
/// observation session is closed either way.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EndSessionRequest {
    pub commit: bool,
}

/// lore_msgs/srv/EndSession response.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EndSessionResponse {
    pub ok: bool,
    pub session_id: String,
    pub message: String,
}

macro_rules! ros_message {
    ($($t:ty),*) => { $(impl ros2_client::Message for $t {})* };
}
ros_message!(
    Image,
    Detection2DArray,
    ObservationBelief,
    TeachStatus,
    StartTeachRequest,
    StartResponse,
    StartObservationRequest,
    EndSessionRequest,
    EndSessionResponse
);

/// CDR encapsulation header of a little-endian plain CDR payload, as rosbag2 stores each message.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A serialised message as rosbag2 stores it: the encapsulation header, then CDR.
pub fn to_cdr<T: Serialize>(value: &T) -> Result<Vec<u8>, String> {
    let body = rustdds::cdr_encoding::to_vec::<T, byteorder::LittleEndian>(value)
        .map_err(|e| e.to_string())?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&CDR_LE);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Reads a message written by [`to_cdr`] or by any ROS 2 recorder (either byte order).
pub fn from_cdr<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T, String> {
    if bytes.len() < 4 {
        return Err(format!("{} bytes is no CDR message", bytes.len()));
    }
    let body = &bytes[4..];
    let result = match bytes[1] {
        0x00 => rustdds::cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        0x01 => rustdds::cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
        other => return Err(format!("unsupported CDR encapsulation 0x{other:02x}")),
    };
    result.map(|(value, _)| value).map_err(|e| e.to_string())
}

/// `.msg` definitions in the form MCAP's `ros2msg` schema encoding takes: the type's own definition, then
/// each dependency after a separator line, as `ros2 bag record` writes them.
pub const DETECTION2DARRAY_SCHEMA: &str = "\
std_msgs/Header header
Detection2D[] detections
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: vision_msgs/Detection2D
std_msgs/Header header
ObjectHypothesisWithPose[] results
BoundingBox2D bbox
string id
================================================================================
MSG: vision_msgs/ObjectHypothesisWithPose
ObjectHypothesis hypothesis
geometry_msgs/PoseWithCovariance pose
================================================================================
MSG: vision_msgs/ObjectHypothesis
string class_id
float64 score
================================================================================
MSG: geometry_msgs/PoseWithCovariance
Pose pose
float64[36] covariance
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
================================================================================
MSG: vision_msgs/BoundingBox2D
vision_msgs/Pose2D center
float64 size_x
float64 size_y
================================================================================
MSG: vision_msgs/Pose2D
vision_msgs/Point2D position
float64 theta
================================================================================
MSG: vision_msgs/Point2D
float64 x
float64 y
";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detections_survive_cdr() {
        let mut result = ObjectHypothesisWithPose::default();
        result.hypothesis.class_id = "mug".into();
        result.hypothesis.score = 0.75;
        result.pose.covariance.0[35] = 2.0;
        let array = Detection2DArray {
            header: Header {
                stamp: Time::from_nanos(1_500_000_123),
                frame_id: "camera".into(),
            },
            detections: vec![Detection2D {
                header: Header::default(),
                results: vec![result],
                bbox: BoundingBox2D {
                    center: Pose2D {
                        position: Point2D { x: 10.5, y: 20.0 },
                        theta: 0.0,
                    },
                    size_x: 30.0,
                    size_y: 40.0,
                },
                id: "7".into(),
            }],
        };
        let bytes = to_cdr(&array).unwrap();
        assert_eq!(from_cdr::<Detection2DArray>(&bytes).unwrap(), array);
    }

    #[test]
    fn image_layout_is_the_ros_one() {
        let image = Image {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "c".into(),
            },
            height: 1,
            width: 2,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 2,
            data: vec![9, 8],
        };
        let bytes = to_cdr(&image).unwrap();
        // header | sec | nanosec | frame_id "c\0" (len 2) | pad | height | width | "mono8\0" | ...
        assert_eq!(&bytes[4..8], &1i32.to_le_bytes());
        assert_eq!(&bytes[8..12], &2u32.to_le_bytes());
        assert_eq!(&bytes[12..16], &2u32.to_le_bytes());
        assert_eq!(&bytes[16..18], b"c\0");
        assert_eq!(&bytes[20..24], &1u32.to_le_bytes());
        assert_eq!(from_cdr::<Image>(&bytes).unwrap(), image);
        assert_eq!(&bytes[bytes.len() - 2..], &[9, 8]);
    }
}
