//! Whole camera frames through the real server: crops of the RGB-D Object Dataset (Lai, Bo, Ren & Fox 2011)
//! pasted into synthetic 640×480 frames, colour and depth at the same place, asked about by boxes (JSON and
//! gRPC, unary and streaming) and by a label image (multipart). Each object's answer must be the answer its
//! crop gets when posted on its own; bad frames are refused with their typed code and change nothing.

use crate::common;

use std::path::PathBuf;

use base64::Engine as _;
use common::{shared_data, Server};
use image::{GrayImage, ImageBuffer, Luma, Rgb, RgbImage};
use lore_proto::{pb, RecognitionClient};
use reqwest::blocking::{multipart, Client};
use serde_json::{json, Value};

type Depth = ImageBuffer<Luma<u16>, Vec<u16>>;
/// x, y, width, height in frame pixels.
type Box2 = (u32, u32, u32, u32);

/// A composed frame: colour, depth, the label image, and the objects' boxes.
struct Composed {
    rgb: RgbImage,
    depth: Depth,
    labels: GrayImage,
    boxes: Vec<Box2>,
}

const FRAME_WIDTH: u32 = 640;
const FRAME_HEIGHT: u32 = 480;
/// Learned crops per object.
const LEARNED: usize = 3;

struct Crop {
    category: String,
    rgb: PathBuf,
    depth: PathBuf,
    mask: PathBuf,
}

/// Every crop of the subset with its depth and mask, per category, in file order.
fn crops() -> Option<Vec<Vec<Crop>>> {
    let root = shared_data().join("rgbd-washington");
    if !root.is_dir() {
        eprintln!(
            "skipping: the RGB-D Object Dataset subset is not under {}",
            root.display()
        );
        return None;
    }
    let mut categories: Vec<PathBuf> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    categories.sort();
    let mut out = Vec::new();
    for category_dir in categories {
        let category = category_dir
            .file_name()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let mut files: Vec<PathBuf> = std::fs::read_dir(&category_dir)
            .unwrap()
            .flat_map(|i| std::fs::read_dir(i.unwrap().path()).unwrap())
            .map(|e| e.unwrap().path())
            .filter(|p| p.to_string_lossy().ends_with("_crop.png"))
            .collect();
        files.sort();
        let list: Vec<Crop> = files
            .into_iter()
            .filter_map(|rgb| {
                let stem = rgb
                    .to_string_lossy()
                    .trim_end_matches("_crop.png")
                    .to_string();
                let mask = PathBuf::from(format!("{stem}_maskcrop.png"));
                mask.is_file().then(|| Crop {
                    category: category.clone(),
                    rgb,
                    depth: PathBuf::from(format!("{stem}_depthcrop.png")),
                    mask,
                })
            })
            .collect();
        out.push(list);
    }
    Some(out)
}

fn part(path: &std::path::Path) -> multipart::Part {
    multipart::Part::bytes(std::fs::read(path).unwrap())
}

/// A synthetic frame: a textured background without depth, and the crops pasted side by side (colour and
/// depth at the same place); in the label image object k is label k + 1 on its mask's pixels.
fn compose(objects: &[&Crop]) -> Composed {
    let mut rgb = RgbImage::from_fn(FRAME_WIDTH, FRAME_HEIGHT, |x, y| {
        let v = 90 + ((x * 7 + y * 3) % 40) as u8;
        Rgb([v, v.wrapping_add(10), v])
    });
    let mut depth = Depth::new(FRAME_WIDTH, FRAME_HEIGHT);
    let mut labels = GrayImage::new(FRAME_WIDTH, FRAME_HEIGHT);
    let mut boxes = Vec::new();
    let (mut x, mut y, mut row_height) = (8u32, 8u32, 0u32);
    for (k, crop) in objects.iter().enumerate() {
        let c = image::open(&crop.rgb).unwrap().to_rgb8();
        let d = image::open(&crop.depth).unwrap().into_luma16();
        let m = image::open(&crop.mask).unwrap().to_luma8();
        if x + c.width() + 8 > FRAME_WIDTH {
            x = 8;
            y += row_height + 8;
            row_height = 0;
        }
        assert!(y + c.height() <= FRAME_HEIGHT, "the crops fit one frame");
        image::imageops::replace(&mut rgb, &c, x.into(), y.into());
        image::imageops::replace(&mut depth, &d, x.into(), y.into());
        for (mx, my, v) in m.enumerate_pixels() {
            if v.0[0] != 0 {
                labels.put_pixel(x + mx, y + my, Luma([k as u8 + 1]));
            }
        }
        boxes.push((x, y, c.width(), c.height()));
        x += c.width() + 8;
        row_height = row_height.max(c.height());
    }
    Composed {
        rgb,
        depth,
        labels,
        boxes,
    }
}

fn png(image: image::DynamicImage) -> Vec<u8> {
    let mut out = Vec::new();
    image
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

fn b64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

fn frame_json(rgb: &RgbImage, depth: &Depth, boxes: &[Box2]) -> Value {
    json!({
        "rgb": b64(&png(rgb.clone().into())),
        "depth": b64(&png(image::DynamicImage::ImageLuma16(depth.clone()))),
        "boxes": boxes.iter().enumerate().map(|(k, (x, y, w, h))| json!({
            "x": x, "y": y, "width": w, "height": h, "id": format!("object-{k}")
        })).collect::<Vec<_>>(),
        "frame_id": "frame-1",
    })
}

fn post_frame(http: &Client, server: &Server, body: &Value) -> (u16, Value) {
    let response = http
        .post(server.url("/v1/frames"))
        .json(body)
        .send()
        .unwrap();
    let status = response.status().as_u16();
    (status, response.json().unwrap())
}

/// Classifications answered so far, from the server's metrics.
fn classifications(http: &Client, server: &Server) -> f64 {
    let text = http
        .get(server.url("/metrics"))
        .send()
        .unwrap()
        .text()
        .unwrap();
    text.lines()
        .filter(|l| {
            l.starts_with("lore_classify_outcomes_total{") && l.contains("source=\"classify\"")
        })
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

/// The same object answered the same way: label, novelty and ranking, probabilities up to the float noise of
/// a different batch size in the network.
fn assert_same_answer(frame: &Value, alone: &Value) {
    for field in [
        "category",
        "instance",
        "unknown",
        "new_instance",
        "compared_on",
        "steps",
    ] {
        assert_eq!(
            frame[field], alone[field],
            "{field}: frame {frame} alone {alone}"
        );
    }
    for field in [
        "confidence",
        "instance_confidence",
        "unknown_score",
        "new_instance_score",
    ] {
        let (a, b) = (frame[field].as_f64(), alone[field].as_f64());
        match (a, b) {
            (Some(a), Some(b)) => assert!((a - b).abs() < 1e-4, "{field}: {a} against {b}"),
            _ => assert_eq!(a, b, "{field}"),
        }
    }
    let ranked = |v: &Value| -> Vec<String> {
        v["top_k"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["category"].to_string())
            .collect()
    };
    assert_eq!(ranked(frame), ranked(alone));
}

#[test]
fn frames_answer_each_object_as_its_crop_alone() {
    let Some(crops) = crops() else {
        return;
    };
    let http = Client::new();
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &["--max-frame-objects", "8"]).expect("lore starts");
    // Learn a few views of every object, RGB-D with masks, spread over its sequence.
    let mut asked = Vec::new();
    for list in &crops {
        let step = list.len() / (LEARNED + 2);
        for k in 0..LEARNED {
            let c = &list[k * step];
            let crop = lore_client::Crop::read(&c.rgb, Some(&c.depth), Some(&c.mask)).unwrap();
            server
                .client()
                .learn(&c.category, None, &[crop])
                .expect("the server learns");
        }
        asked.push(&list[LEARNED * step + step / 2]);
    }
    // A fifth object: a second unseen view of the first category.
    asked.push(&crops[0][crops[0].len() - 1]);
    server.client().settle().unwrap();
    let Composed {
        rgb,
        depth,
        labels,
        boxes,
    } = compose(&asked);

    // By boxes, as JSON.
    let (status, answer) = post_frame(&http, &server, &frame_json(&rgb, &depth, &boxes));
    assert_eq!(status, 200, "{answer}");
    assert_eq!(answer["frame_id"], "frame-1");
    let objects = answer["objects"].as_array().unwrap();
    assert_eq!(objects.len(), asked.len());
    let mut right = 0;
    for (k, (object, crop)) in objects.iter().zip(&asked).enumerate() {
        assert_eq!(object["id"], format!("object-{k}"));
        let (x, y, w, h) = boxes[k];
        assert_eq!(
            object["region"],
            json!({"x": x, "y": y, "width": w, "height": h})
        );
        let alone: Value = http
            .post(server.url("/v1/classify"))
            .multipart(
                multipart::Form::new()
                    .part("rgb", part(&crop.rgb))
                    .part("depth", part(&crop.depth)),
            )
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_same_answer(&object["answer"], &alone);
        right += usize::from(object["answer"]["category"] == crop.category.as_str());
    }
    eprintln!(
        "by boxes: {right} of {} right, timings {}",
        asked.len(),
        answer["timings"]
    );
    // Measured: 5 of 5.
    assert!(
        right >= 4,
        "{right} of {} objects labelled right: {answer}",
        asked.len()
    );
    let timings = &answer["timings"];
    assert!(timings["features_ms"].as_f64().unwrap() > 0.0, "{timings}");
    assert!(timings["total_ms"].as_f64().unwrap() >= timings["features_ms"].as_f64().unwrap());

    // By a label image, as multipart: one object per label, in label order, each with its mask.
    let form = multipart::Form::new()
        .part("rgb", multipart::Part::bytes(png(rgb.clone().into())))
        .part(
            "depth",
            multipart::Part::bytes(png(image::DynamicImage::ImageLuma16(depth.clone()))),
        )
        .part("labels", multipart::Part::bytes(png(labels.clone().into())));
    let by_labels: Value = http
        .post(server.url("/v1/frames"))
        .multipart(form)
        .send()
        .unwrap()
        .json()
        .unwrap();
    let objects = by_labels["objects"].as_array().expect("objects");
    assert_eq!(objects.len(), asked.len(), "{by_labels}");
    let mut right = 0;
    for (k, (object, crop)) in objects.iter().zip(&asked).enumerate() {
        assert_eq!(object["label"], k + 1);
        assert!(object["answer"]["steps"]
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s != "derive_mask"));
        right += usize::from(object["answer"]["category"] == crop.category.as_str());
    }
    eprintln!("by labels: {right} of {} right", asked.len());
    // Measured: 5 of 5.
    assert!(
        right >= 4,
        "{right} of {} by labels: {by_labels}",
        asked.len()
    );

    // gRPC, unary, with raw pixels: the same answers as over HTTP.
    let raw_rgb = pb::Image {
        data: Some(pb::image::Data::Raw(pb::RawImage {
            width: FRAME_WIDTH,
            height: FRAME_HEIGHT,
            channels: 3,
            data: rgb.as_raw().clone(),
        })),
    };
    let raw_depth = pb::Image {
        data: Some(pb::image::Data::Raw(pb::RawImage {
            width: FRAME_WIDTH,
            height: FRAME_HEIGHT,
            channels: 1,
            data: depth
                .as_raw()
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect::<Vec<u8>>(),
        })),
    };
    let request = |frame_id: &str, boxes: &[Box2]| pb::ClassifyFrameRequest {
        frame: Some(pb::Frame {
            rgb: Some(raw_rgb.clone()),
            depth: Some(raw_depth.clone()),
            labels: None,
        }),
        boxes: boxes
            .iter()
            .map(|&(x, y, width, height)| pb::FrameBox {
                region: Some(pb::Region {
                    x,
                    y,
                    width,
                    height,
                }),
                id: String::new(),
            })
            .collect(),
        top_k: 3,
        frame_id: frame_id.to_string(),
    };
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let grpc_url = server.grpc_url().unwrap();
    let outside = [(FRAME_WIDTH - 10, 0, 20, 20)];
    let (unary, streamed, stream_error) = runtime.block_on(async {
        let mut client = RecognitionClient::connect(grpc_url).await.unwrap();
        let unary = client
            .classify_frame(request("unary", &boxes))
            .await
            .unwrap()
            .into_inner();
        // A stream of four frames whose third is refused: two answers in order, then its status.
        let frames = vec![
            request("s0", &boxes),
            request("s1", &boxes[..2]),
            request("s2", &outside),
            request("s3", &boxes),
        ];
        let mut stream = client
            .classify_frames(futures::stream::iter(frames))
            .await
            .unwrap()
            .into_inner();
        let mut streamed = Vec::new();
        let error = loop {
            match stream.message().await {
                Ok(Some(answer)) => streamed.push(answer),
                Ok(None) => break None,
                Err(status) => break Some(status),
            }
        };
        (unary, streamed, error)
    });
    assert_eq!(unary.frame_id, "unary");
    assert_eq!(unary.objects.len(), asked.len());
    for (object, http_object) in unary
        .objects
        .iter()
        .zip(answer["objects"].as_array().unwrap())
    {
        let a = object.answer.as_ref().unwrap();
        assert_eq!(
            a.category,
            http_object["answer"]["category"].as_str().unwrap()
        );
        assert!(
            (a.confidence - http_object["answer"]["confidence"].as_f64().unwrap()).abs() < 1e-4
        );
        assert_eq!(a.top_k.len(), 3);
    }
    let ids: Vec<&str> = streamed.iter().map(|a| a.frame_id.as_str()).collect();
    assert_eq!(ids, ["s0", "s1"]);
    assert_eq!(streamed[1].objects.len(), 2);
    let status = stream_error.expect("the refused frame ends the stream with its status");
    assert_eq!(status.code(), tonic::Code::InvalidArgument, "{status:?}");
    assert_eq!(
        status.metadata().get("lore-error-code").unwrap(),
        "box_outside_frame"
    );

    // Bad frames: typed refusals that classify nothing and queue nothing.
    let before = (
        classifications(&http, &server),
        server.client().stats().unwrap()["unknowns"]["queued"].clone(),
    );
    let good = frame_json(&rgb, &depth, &boxes);
    let with = |patch: Value| {
        let mut body = good.clone();
        for (k, v) in patch.as_object().unwrap() {
            body[k] = v.clone();
        }
        body
    };
    let small_depth = Depth::new(FRAME_WIDTH / 2, FRAME_HEIGHT / 2);
    let box_at =
        |x: u32, y: u32, w: u32, h: u32| json!([{"x": x, "y": y, "width": w, "height": h}]);
    let cases = [
        (
            "box_outside_frame",
            with(json!({"boxes": box_at(FRAME_WIDTH - 10, 0, 20, 20)})),
        ),
        (
            "box_outside_frame",
            with(json!({"boxes": box_at(0, u32::MAX, 20, 20)})),
        ),
        ("box_too_small", with(json!({"boxes": box_at(0, 0, 4, 40)}))),
        (
            "too_many_objects",
            with(json!({"boxes": vec![json!({"x": 0, "y": 0, "width": 20, "height": 20}); 9]})),
        ),
        ("no_objects", with(json!({"boxes": []}))),
        (
            "frame_size_mismatch",
            with(json!({"depth": b64(&png(image::DynamicImage::ImageLuma16(small_depth)))})),
        ),
        (
            "invalid_request",
            with(json!({"boxes": box_at(0, 0, 20, 20), "top_k": 0})),
        ),
        ("invalid_image", with(json!({"rgb": b64(b"not an image")}))),
    ];
    for (code, body) in cases {
        let (status, refusal) = post_frame(&http, &server, &body);
        assert_eq!(status, 400, "{code}: {refusal}");
        assert_eq!(refusal["error"]["code"], code, "{refusal}");
    }
    let mask_form = multipart::Form::new()
        .part("rgb", multipart::Part::bytes(png(rgb.clone().into())))
        .part("mask", multipart::Part::bytes(png(labels.clone().into())))
        .text("boxes", r#"[{"x": 8, "y": 8, "width": 40, "height": 40}]"#);
    let refused = http
        .post(server.url("/v1/frames"))
        .multipart(mask_form)
        .send()
        .unwrap();
    assert_eq!(refused.status().as_u16(), 400);
    assert_eq!(
        refused.json::<Value>().unwrap()["error"]["code"],
        "invalid_request"
    );
    let after = (
        classifications(&http, &server),
        server.client().stats().unwrap()["unknowns"]["queued"].clone(),
    );
    assert_eq!(
        before, after,
        "a refused frame classified or queued something"
    );
    assert!(server.terminate());
}
