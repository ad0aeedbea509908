//! `lore-ros2 replay` over rosbag2 recordings written by the `rosbags` Python package (sqlite3 and MCAP), with the
//! camera, depth and detector topics a robot would record; the answers come back as JSON lines and as an
//! MCAP bag with the output topic.

use std::path::{Path, PathBuf};
use std::process::Command;

use lore_ros2::msgs::{self, Detection2DArray};
use lore_ros2::pipeline::FrameRecord;
use serde_json::{json, Value};

use crate::harness::{every, exclusive, views, washington, Scene, Server, View};

const REQUIRE: &str = "LORE_REQUIRE_ROS";

/// python3 with rosbags importable, or `None` with the reason printed (a failure with LORE_REQUIRE_ROS=1).
fn rosbags_python() -> Option<PathBuf> {
    let python = std::env::var_os("LORE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| "python3".into());
    let ok = Command::new(&python)
        .args(["-c", "import rosbags.rosbag2, rosbags.typesys, numpy"])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        let message = format!(
            "{} cannot import rosbags (pip install rosbags)",
            python.display()
        );
        assert!(
            std::env::var(REQUIRE).as_deref() != Ok("1"),
            "{REQUIRE}=1 but {message}"
        );
        eprintln!("skipping: {message}");
        return None;
    }
    Some(python)
}

/// Frames of three objects with their expected labels, as raw files and the manifest `write_bag.py` reads.
fn write_frames(dir: &Path, frames: &[Vec<(&str, View)>], colour: &str, depth: &str) -> PathBuf {
    let mut entries = Vec::new();
    for (i, objects) in frames.iter().enumerate() {
        let refs: Vec<(&str, &View)> = objects.iter().map(|(id, v)| (*id, v)).collect();
        let scene = Scene::compose(&refs);
        let rgb_name = format!("frame{i}.rgb");
        let depth_name = format!("frame{i}.depth");
        std::fs::write(dir.join(&rgb_name), scene.rgb.as_raw()).unwrap();
        let mm: Vec<u8> = scene
            .depth
            .as_raw()
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        std::fs::write(dir.join(&depth_name), mm).unwrap();
        let boxes: Vec<Value> = scene
            .boxes
            .iter()
            .map(|(id, r)| {
                json!({"id": id, "cx": r.x as f64 + r.width as f64 / 2.0, "cy": r.y as f64 + r.height as f64 / 2.0,
                       "w": r.width as f64, "h": r.height as f64})
            })
            .collect();
        entries.push(json!({
            "stamp_ns": 1_700_000_000_000_000_000i64 + i as i64 * 200_000_000,
            "width": scene.rgb.width(), "height": scene.rgb.height(),
            "rgb": rgb_name, "depth": depth_name, "boxes": boxes,
        }));
    }
    let manifest = json!({
        "topics": {"color": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
                   "detections": "/detections"},
        "color_encoding": colour, "depth_encoding": depth, "frames": entries,
    });
    let path = dir.join("manifest.json");
    std::fs::write(&path, manifest.to_string()).unwrap();
    path
}

fn write_bag(python: &Path, manifest: &Path, bag: &Path, storage: &str) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/ros2/write_bag.py");
    let out = Command::new(python)
        .arg(script)
        .arg(manifest)
        .arg(bag)
        .arg(storage)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "write_bag.py {storage}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn replay(server: &Server, bag: &Path, jsonl: &Path, out_bag: &Path) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_lore-ros2"))
        .arg("replay")
        .arg(bag)
        .args(["--server", &server.grpc_url()])
        .arg("--jsonl")
        .arg(jsonl)
        .arg("--out-bag")
        .arg(out_bag)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "lore-ros2 replay {}: {}",
        bag.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn replay_labels_recorded_frames_in_both_storages() {
    let Some(data) = washington() else { return };
    let Some(python) = rosbags_python() else {
        return;
    };
    let _one = exclusive();
    let server = Server::start();
    server.teach("apple", &every(&views(&data, "apple", 1), 2, 12));
    server.teach("ball", &every(&views(&data, "ball", 1), 4, 12));
    server.teach("banana", &every(&views(&data, "banana", 1), 2, 10));
    server.settle();

    let apples = views(&data, "apple", 2);
    let balls = views(&data, "ball", 2);
    let bananas = views(&data, "banana", 1);
    let frames: Vec<Vec<(&str, View)>> = (0..4)
        .map(|i| {
            vec![
                ("a", apples[2 + 3 * i].clone()),
                ("b", balls[1 + 4 * i].clone()),
                ("c", bananas[1 + 4 * i].clone()),
            ]
        })
        .collect();
    let expected = [("a", "apple"), ("b", "ball"), ("c", "banana")];
    let dir = tempfile::tempdir().unwrap();
    for (storage, colour, depth) in [("sqlite3", "rgb8", "16UC1"), ("mcap", "bgr8", "32FC1")] {
        let sub = dir.path().join(storage);
        std::fs::create_dir(&sub).unwrap();
        let manifest = write_frames(&sub, &frames, colour, depth);
        let bag = sub.join("bag");
        write_bag(&python, &manifest, &bag, storage);
        let jsonl = sub.join("answers.jsonl");
        let out_bag = sub.join("answers.mcap");
        let summary = replay(&server, &bag, &jsonl, &out_bag);
        assert_eq!(summary["outputs"], 4, "{storage}: {summary}");
        assert_eq!(summary["sync"]["matched"], 4, "{storage}: {summary}");
        assert_eq!(
            summary["messages"]["/detections"], 4,
            "{storage}: {summary}"
        );

        let records: Vec<FrameRecord> = std::fs::read_to_string(&jsonl)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(records.len(), 4, "{storage}");
        for (i, record) in records.iter().enumerate() {
            assert_eq!(
                record.stamp_ns,
                1_700_000_000_000_000_000i64 + i as i64 * 200_000_000
            );
            for (id, category) in expected {
                let object = record.objects.iter().find(|o| o.id == id).unwrap();
                assert_eq!(
                    object.category, category,
                    "{storage} frame {i} object {id}: {object:?}"
                );
                // The flag, its score and its probability agree (docs/ros2.md: a score above 1, a
                // probability above one half).
                let score = object
                    .unknown_score
                    .expect("a taught server scores novelty");
                assert_eq!(
                    object.unknown,
                    score > 1.0,
                    "{storage} frame {i}: {object:?}"
                );
                assert_eq!(
                    object.unknown,
                    object.p_unknown > 0.5,
                    "{storage} frame {i}: {object:?}"
                );
                assert!(
                    object.p_new_instance >= object.p_unknown,
                    "{storage} frame {i}: {object:?}"
                );
            }
        }

        // The output bag holds one Detection2DArray per record, with the same answers.
        let mut outputs = Vec::new();
        lore_ros2::bag::read_file(&out_bag, &["/lore/detections"], &mut |m| {
            outputs.push(msgs::from_cdr::<Detection2DArray>(&m.data).unwrap());
            Ok(())
        })
        .unwrap();
        assert_eq!(outputs.len(), 4, "{storage}");
        for (array, record) in outputs.iter().zip(&records) {
            assert_eq!(array.header.stamp.nanos(), record.stamp_ns);
            for (d, o) in array.detections.iter().zip(&record.objects) {
                assert_eq!(d.id, o.id);
                assert_eq!(d.results[0].hypothesis.class_id, o.category);
            }
        }
    }
}
