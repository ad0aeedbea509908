//! The ROS 2 tests' harness: a real `lore serve` taught Washington RGB-D crops over gRPC, synthetic camera
//! frames with those crops placed in them (colour, registered depth, boxes), the `lore-ros2 node` node as a
//! child process, and a second DDS participant (ros2-client) that plays camera and detector.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use image::{Luma, Rgb, RgbImage};
use lore_proto::{pb, RecognitionClient};
use lore_ros2::msgs::{
    BoundingBox2D, Detection2D, Detection2DArray, Header, Image, Point2D, Pose2D, Time,
};
use lore_vision::frame::Region;
use lore_vision::DepthImage;
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile,
};

/// The Washington RGB-D subset, or `None` with the reason printed.
pub fn washington() -> Option<PathBuf> {
    let dir = lore_client::locations::data_set("rgbd-washington");
    if dir.is_none() {
        assert!(
            std::env::var("LORE_REQUIRE_ROS").as_deref() != Ok("1"),
            "LORE_REQUIRE_ROS=1 but the rgbd-washington data is missing"
        );
    }
    dir
}

/// One view: RGB crop and its 16-bit depth crop.
#[derive(Clone)]
pub struct View {
    pub rgb: PathBuf,
    pub depth: PathBuf,
}

/// The views of `object` (apple, ball, banana, bowl) from camera height `sequence`, in frame order.
pub fn views(data: &Path, object: &str, sequence: u32) -> Vec<View> {
    let dir = data.join(object).join(format!("{object}_1"));
    let prefix = format!("{object}_1_{sequence}_");
    let mut found: Vec<(u32, View)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| {
            let path = e.unwrap().path();
            let name = path.file_name()?.to_str()?.to_string();
            let frame: u32 = name
                .strip_prefix(&prefix)?
                .strip_suffix("_crop.png")?
                .parse()
                .ok()?;
            let depth = path.with_file_name(name.replace("_crop.png", "_depthcrop.png"));
            depth
                .is_file()
                .then_some((frame, View { rgb: path, depth }))
        })
        .collect();
    found.sort_by_key(|(f, _)| *f);
    found.into_iter().map(|(_, v)| v).collect()
}

/// Every `step`-th of `views`, at most `n`.
pub fn every(views: &[View], step: usize, n: usize) -> Vec<View> {
    views.iter().step_by(step).take(n).cloned().collect()
}

pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// A real server on loopback ports over a temporary store.
pub struct Server {
    pub process: lore_client::launcher::Server,
    _dir: tempfile::TempDir,
}

impl Server {
    pub fn start() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let process = lore_client::launcher::Server::start(dir.path(), &[]).expect("lore starts");
        Self { process, _dir: dir }
    }

    pub fn grpc_url(&self) -> String {
        self.process.grpc_url().unwrap()
    }

    /// Teaches `category` the given views (RGB and depth, as the frames will carry) with LearnExamples.
    pub fn teach(&self, category: &str, views: &[View]) {
        let examples = views
            .iter()
            .map(|v| pb::LabelledCrop {
                crop: Some(pb::Crop {
                    rgb: Some(encoded(&v.rgb)),
                    depth: Some(encoded(&v.depth)),
                    mask: None,
                }),
                label: Some(pb::Label {
                    category: category.into(),
                    instance: String::new(),
                }),
            })
            .collect();
        let url = self.grpc_url();
        runtime().block_on(async move {
            let mut client = RecognitionClient::connect(url).await.unwrap();
            client
                .learn_examples(pb::LearnExamplesRequest { examples })
                .await
                .unwrap();
        });
    }
}

impl Server {
    /// Checks that the server's answers describe everything taught (true as soon as learning is
    /// acknowledged).
    pub fn settle(&self) {
        self.process.client().settle().unwrap();
    }
}

fn encoded(path: &Path) -> pb::Image {
    pb::Image {
        data: Some(pb::image::Data::Encoded(std::fs::read(path).unwrap())),
    }
}

/// A synthetic camera frame: crops placed side by side on a grey background, their depth at the same
/// pixels (0, missing, elsewhere), and a box per crop.
pub struct Scene {
    pub rgb: RgbImage,
    pub depth: DepthImage,
    pub boxes: Vec<(String, Region)>,
}

pub const FRAME_WIDTH: u32 = 640;
pub const FRAME_HEIGHT: u32 = 240;

impl Scene {
    pub fn compose(objects: &[(&str, &View)]) -> Self {
        let mut rgb = RgbImage::from_pixel(FRAME_WIDTH, FRAME_HEIGHT, Rgb([118, 121, 117]));
        let mut depth = DepthImage::new(FRAME_WIDTH, FRAME_HEIGHT);
        let mut boxes = Vec::new();
        let mut x = 12;
        for (id, view) in objects {
            let crop = image::open(&view.rgb).unwrap().to_rgb8();
            let d = image::open(&view.depth).unwrap().to_luma16();
            assert_eq!(crop.dimensions(), d.dimensions(), "{}", view.rgb.display());
            let (w, h) = crop.dimensions();
            let y = (FRAME_HEIGHT - h) / 2;
            assert!(x + w <= FRAME_WIDTH, "the objects do not fit in one frame");
            for (cx, cy, p) in crop.enumerate_pixels() {
                rgb.put_pixel(x + cx, y + cy, *p);
                depth.put_pixel(x + cx, y + cy, Luma([d.get_pixel(cx, cy).0[0]]));
            }
            boxes.push((
                id.to_string(),
                Region {
                    x,
                    y,
                    width: w,
                    height: h,
                },
            ));
            x += w + 12;
        }
        Self { rgb, depth, boxes }
    }

    pub fn messages(&self, stamp_ns: i64) -> (Image, Image, Detection2DArray) {
        let header = Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: "camera".into(),
        };
        let colour = Image {
            header: header.clone(),
            height: FRAME_HEIGHT,
            width: FRAME_WIDTH,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: FRAME_WIDTH * 3,
            data: self.rgb.as_raw().clone(),
        };
        let depth = Image {
            header: header.clone(),
            height: FRAME_HEIGHT,
            width: FRAME_WIDTH,
            encoding: "16UC1".into(),
            is_bigendian: 0,
            step: FRAME_WIDTH * 2,
            data: self
                .depth
                .as_raw()
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
        };
        let detections = Detection2DArray {
            header: header.clone(),
            detections: self
                .boxes
                .iter()
                .map(|(id, r)| Detection2D {
                    header: header.clone(),
                    results: Vec::new(),
                    bbox: BoundingBox2D {
                        center: Pose2D {
                            position: Point2D {
                                x: f64::from(r.x) + f64::from(r.width) / 2.0,
                                y: f64::from(r.y) + f64::from(r.height) / 2.0,
                            },
                            theta: 0.0,
                        },
                        size_x: f64::from(r.width),
                        size_y: f64::from(r.height),
                    },
                    id: id.clone(),
                })
                .collect(),
        };
        (colour, depth, detections)
    }
}

/// A DDS domain no other test (or a ROS system on the host) uses: random in 10..=209.
pub fn random_domain() -> u16 {
    10 + rand::random::<u16>() % 200
}

/// `lore-ros2 node` as a child process; stopped with SIGTERM on drop, its log kept for failure messages.
pub struct NodeProcess {
    child: Option<Child>,
    pub log: Arc<Mutex<Vec<String>>>,
}

impl NodeProcess {
    pub fn start(server: &str, domain: u16, extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_lore-ros2"))
            .args(["node", "--server", server])
            .args(extra)
            .env("ROS_DOMAIN_ID", domain.to_string())
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let sink = log.clone();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                sink.lock().unwrap().push(line);
            }
        });
        Self {
            child: Some(child),
            log,
        }
    }

    pub fn log_text(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }

    pub fn assert_running(&mut self) {
        if let Some(status) = self.child.as_mut().unwrap().try_wait().unwrap() {
            panic!("lore-ros2 node exited ({status}):\n{}", self.log_text());
        }
    }
}

impl Drop for NodeProcess {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status();
            let deadline = Instant::now() + Duration::from_secs(5);
            while child.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The test's own DDS participant: camera, detector and a ROS tool reading lore's answers.
pub struct Participant {
    pub node: Node,
    _context: Context,
}

pub fn reliable() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(ros2_client::qos::WhenFull::DEFAULT)
        .durability(ros2_client::qos::Durability::Volatile)
        .history(ros2_client::qos::History::KeepLast { depth: 10 })
}

impl Participant {
    pub fn new(domain: u16) -> Self {
        let context = Context::with_options(ContextOptions::new().domain_id(domain)).unwrap();
        let mut node = context
            .new_node(
                NodeName::new("/", &format!("lore_test_{}", std::process::id())).unwrap(),
                NodeOptions::new(),
            )
            .unwrap();
        let spinner = node.spinner().unwrap();
        std::thread::spawn(move || {
            let _ = futures::executor::block_on(spinner.spin());
        });
        Self {
            node,
            _context: context,
        }
    }

    pub fn topic(&mut self, name: &str, package: &str, type_name: &str) -> rustdds::Topic {
        self.node
            .create_topic(
                &Name::parse(name).unwrap(),
                MessageTypeName::new(package, type_name),
                &reliable(),
            )
            .unwrap()
    }
}

/// Polls `take` until it yields, for at most `timeout`; `tick` runs between polls (publishing frames).
pub fn wait_for<T>(
    timeout: Duration,
    mut take: impl FnMut() -> Option<T>,
    mut tick: impl FnMut(),
) -> Option<T> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(v) = take() {
            return Some(v);
        }
        tick();
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// One test at a time: each runs a server with the feature model, and two cores shared by two servers and
/// their DDS traffic make the waits flaky.
pub fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    static ONE: Mutex<()> = Mutex::new(());
    ONE.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}
