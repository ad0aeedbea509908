//! Robots' calls end to end: the real binary with the real model and store, ETH-80 and RGB-D crops over HTTP
//! and gRPC; bad input is refused with typed errors and changes nothing; acknowledged learning survives a crash.

use crate::common;

use std::path::{Path, PathBuf};

use base64::Engine as _;
use common::{rgb_crops, shared_data, Server};
use lore_proto::{pb, RecognitionClient};
use reqwest::blocking::{multipart, Client};
use serde_json::{json, Value};

fn eth80_views(category: &str, instance: &str, count: usize) -> Option<Vec<PathBuf>> {
    let dir = shared_data().join("eth80").join(category).join(instance);
    let mut views: Vec<PathBuf> = std::fs::read_dir(&dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    views.sort();
    // Every other view, so the ones left out can be classified as unseen views.
    Some(views.into_iter().step_by(2).take(count).collect())
}

/// Figures that must not move when a request is refused.
fn fingerprint(stats: &Value) -> Value {
    json!([
        stats["nodes"],
        stats["edges"],
        stats["stored_views"],
        stats["inputs_learned"],
        stats["labels"]
    ])
}

fn expect_error(response: reqwest::blocking::Response, status: u16, code: &str) {
    assert_eq!(response.status().as_u16(), status, "expected {code}");
    let body: Value = response.json().unwrap();
    assert_eq!(body["error"]["code"], code, "{body}");
    assert!(body["error"]["message"]
        .as_str()
        .is_some_and(|m| !m.is_empty()));
}

#[test]
fn learns_classifies_forgets_and_survives_a_crash() {
    if !common::eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &[]).expect("lore starts");

    let classes = [
        ("cup", "cup1"),
        ("apple", "apple1"),
        ("car", "car1"),
        ("horse", "horse1"),
    ];
    for (category, instance) in classes {
        let views = eth80_views(category, instance, 12).unwrap();
        let learned = server
            .client()
            .learn(category, Some(instance), &rgb_crops(&views))
            .expect("the server learns");
        assert_eq!(learned["results"].as_array().unwrap().len(), views.len());
    }
    let before = server.client().stats().unwrap();
    assert_eq!(before["classes"], 4);
    assert_eq!(before["stored_views"], 48);
    assert!(before["nodes"].as_u64().unwrap() >= 4);

    // Unseen views of the taught objects.
    for (category, instance) in classes {
        let file = shared_data()
            .join("eth80")
            .join(category)
            .join(instance)
            .join(format!("{instance}-022-180.jpg"));
        let answer = server.client().classify_file(&file).unwrap();
        assert_eq!(answer["category"], category, "{answer}");
        assert_eq!(answer["instance"], instance);
        // With one instance per category a far view may read unknown, and then says so in its confidence.
        let unknown = answer["unknown"].as_bool().unwrap();
        assert!(
            unknown || answer["confidence"].as_f64().unwrap() > 0.5,
            "{answer}"
        );
        assert!(
            !unknown || answer["confidence"].as_f64().unwrap() < 0.5,
            "{answer}"
        );
        assert_eq!(answer["top_k"][0]["category"], category);
    }

    // The same over gRPC.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let grpc_url = server.grpc_url().unwrap();
    let file = shared_data().join("eth80/car/car1/car1-022-180.jpg");
    let grpc_answer = runtime.block_on(async {
        let mut client = RecognitionClient::connect(grpc_url).await.unwrap();
        client
            .classify(pb::ClassifyRequest {
                crop: Some(pb::Crop {
                    rgb: Some(pb::Image {
                        data: Some(pb::image::Data::Encoded(std::fs::read(&file).unwrap())),
                    }),
                    depth: None,
                    mask: None,
                }),
                top_k: 3,
            })
            .await
            .unwrap()
            .into_inner()
    });
    assert_eq!(grpc_answer.category, "car");
    assert!(grpc_answer.top_k.len() <= 3);

    // A correction is learned and counted.
    let correction_file = shared_data().join("eth80/horse/horse1/horse1-068-180.jpg");
    let form = multipart::Form::new()
        .part(
            "rgb",
            multipart::Part::bytes(std::fs::read(&correction_file).unwrap()),
        )
        .text("category", "horse")
        .text("instance", "horse1")
        .text("predicted_category", "cup");
    let response = http
        .post(server.url("/v1/corrections"))
        .multipart(form)
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    let after_correction = server.client().stats().unwrap();
    assert_eq!(after_correction["accuracy"]["corrections"], 1);
    assert_eq!(after_correction["accuracy"]["mistaken_for"]["cup"], 1);
    assert_eq!(after_correction["stored_views"], 49);

    // Forget one instance: its nodes and views go, the rest stays.
    let response = http
        .delete(server.url("/v1/classes/apple/apple1"))
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    let forgotten: Value = response.json().unwrap();
    assert_eq!(forgotten["views_removed"], 12);
    let after_forget = server.client().stats().unwrap();
    assert_eq!(after_forget["classes"], 3);
    assert_eq!(after_forget["stored_views"], 37);
    let classes_list: Value = http
        .get(server.url("/v1/classes"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(classes_list["classes"].as_array().unwrap().len(), 3);

    // Crash right after the acknowledgements: nothing acknowledged may be lost.
    server.kill();
    let restarted = Server::start(data.path(), &[]).expect("lore starts");
    let recovered = restarted.client().stats().unwrap();
    assert_eq!(fingerprint(&recovered), fingerprint(&after_forget));
    let answer = restarted.client().classify_file(&file).unwrap();
    assert_eq!(answer["category"], "car");
    assert!(restarted.terminate());
}

#[test]
fn learns_from_rgbd_crops_with_depth_and_mask() {
    let dir = shared_data().join("rgbd-washington/banana/banana_1");
    if !dir.is_dir() {
        eprintln!("skipping: no RGB-D crops under {}", dir.display());
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    let rgb = dir.join("banana_1_1_1_crop.png");
    let form = multipart::Form::new()
        .text("category", "banana")
        .part("rgb", multipart::Part::bytes(std::fs::read(&rgb).unwrap()))
        .part(
            "depth",
            multipart::Part::bytes(std::fs::read(dir.join("banana_1_1_1_depthcrop.png")).unwrap()),
        )
        .part(
            "mask",
            multipart::Part::bytes(std::fs::read(dir.join("banana_1_1_1_maskcrop.png")).unwrap()),
        );
    let response = http
        .post(server.url("/v1/examples"))
        .multipart(form)
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);

    // The same crop as JSON with base64, depth without mask (the foreground comes from depth).
    let b64 =
        |p: &Path| base64::engine::general_purpose::STANDARD.encode(std::fs::read(p).unwrap());
    let body = json!({
        "crop": {
            "rgb": b64(&dir.join("banana_1_1_6_crop.png")),
            "depth": {"encoded": b64(&dir.join("banana_1_1_6_depthcrop.png"))}
        },
        "top_k": 2
    });
    let answer: Value = http
        .post(server.url("/v1/classify"))
        .json(&body)
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(answer["category"], "banana", "{answer}");
    let steps: Vec<&str> = answer["steps"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for step in [
        "fill_holes",
        "normals",
        "derive_mask",
        "square",
        "resize",
        "fade",
    ] {
        assert!(steps.contains(&step), "{step} missing from {steps:?}");
    }
    assert!(restarted_ok(server));
}

fn restarted_ok(server: Server) -> bool {
    server.terminate()
}

#[test]
fn bad_input_gets_typed_errors_and_changes_nothing() {
    if !common::eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &["--max-body-bytes", "200000"]).expect("lore starts");
    let views = eth80_views("cup", "cup1", 3).unwrap();
    server
        .client()
        .learn("cup", Some("cup1"), &rgb_crops(&views))
        .expect("the server learns");
    let before = fingerprint(&server.client().stats().unwrap());
    let jpeg = std::fs::read(&views[0]).unwrap();

    // Undecodable and truncated images.
    for bytes in [b"not an image".to_vec(), jpeg[..jpeg.len() / 3].to_vec()] {
        let form = multipart::Form::new()
            .text("category", "cup")
            .part("rgb", multipart::Part::bytes(bytes));
        expect_error(
            http.post(server.url("/v1/examples"))
                .multipart(form)
                .send()
                .unwrap(),
            400,
            "invalid_image",
        );
    }
    // An empty label.
    let form = multipart::Form::new()
        .text("category", "")
        .part("rgb", multipart::Part::bytes(jpeg.clone()));
    expect_error(
        http.post(server.url("/v1/examples"))
            .multipart(form)
            .send()
            .unwrap(),
        400,
        "invalid_label",
    );
    // No label at all.
    let form = multipart::Form::new().part("rgb", multipart::Part::bytes(jpeg.clone()));
    expect_error(
        http.post(server.url("/v1/examples"))
            .multipart(form)
            .send()
            .unwrap(),
        400,
        "invalid_label",
    );
    // No image.
    let form = multipart::Form::new().text("category", "cup");
    expect_error(
        http.post(server.url("/v1/classify"))
            .multipart(form)
            .send()
            .unwrap(),
        400,
        "invalid_request",
    );
    // Bad JSON, wrong shape, unknown field, bad base64.
    let bad_json = http
        .post(server.url("/v1/classify"))
        .header("content-type", "application/json")
        .body("{\"crop\": ")
        .send()
        .unwrap();
    expect_error(bad_json, 400, "invalid_request");
    expect_error(
        http.post(server.url("/v1/classify"))
            .json(&json!({"crop": 3}))
            .send()
            .unwrap(),
        400,
        "invalid_request",
    );
    expect_error(
        http.post(server.url("/v1/classify"))
            .json(&json!({"crop": {"rgb": "aGk="}, "colour": 1}))
            .send()
            .unwrap(),
        400,
        "invalid_request",
    );
    expect_error(
        http.post(server.url("/v1/classify"))
            .json(&json!({"crop": {"rgb": "%%%"}}))
            .send()
            .unwrap(),
        400,
        "invalid_image",
    );
    // A raw buffer whose size does not match its header.
    expect_error(
        http.post(server.url("/v1/classify"))
            .json(&json!({"crop": {"rgb": {"raw": {"width": 64, "height": 64, "channels": 3, "data": "AAAA"}}}}))
            .send()
            .unwrap(),
        400,
        "invalid_image",
    );
    // Wrong content type, oversized body, top_k out of range.
    expect_error(
        http.post(server.url("/v1/classify"))
            .header("content-type", "text/plain")
            .body("hello")
            .send()
            .unwrap(),
        415,
        "unsupported_media_type",
    );
    // The server answers 413 as soon as the body passes the limit and closes the connection without
    // reading the rest, so the client can lose the race and see its upload cut off instead of the
    // answer; a few attempts make sure the 413 itself is seen.
    let status = (0..5)
        .find_map(|_| {
            let big =
                multipart::Form::new().part("rgb", multipart::Part::bytes(vec![0u8; 210_000]));
            http.post(server.url("/v1/classify"))
                .multipart(big)
                .send()
                .ok()
                .map(|r| r.status().as_u16())
        })
        .expect("an answer to the oversized body");
    assert_eq!(status, 413);
    let form = multipart::Form::new()
        .part("rgb", multipart::Part::bytes(jpeg.clone()))
        .text("top_k", "0");
    expect_error(
        http.post(server.url("/v1/classify"))
            .multipart(form)
            .send()
            .unwrap(),
        400,
        "invalid_request",
    );
    // Forgetting what was never learned.
    expect_error(
        http.delete(server.url("/v1/classes/zebra")).send().unwrap(),
        404,
        "not_found",
    );
    expect_error(
        http.delete(server.url("/v1/classes/cup/cup9"))
            .send()
            .unwrap(),
        404,
        "not_found",
    );

    // gRPC: missing fields and bad images are INVALID_ARGUMENT with the same codes.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let grpc_url = server.grpc_url().unwrap();
    runtime.block_on(async {
        let mut client = RecognitionClient::connect(grpc_url).await.unwrap();
        let status = client
            .classify(pb::ClassifyRequest {
                crop: None,
                top_k: 0,
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::InvalidArgument);
        assert_eq!(
            status.metadata().get("lore-error-code").unwrap(),
            "invalid_request"
        );
        let status = client
            .learn_examples(pb::LearnExamplesRequest {
                examples: vec![pb::LabelledCrop {
                    crop: Some(pb::Crop {
                        rgb: Some(pb::Image {
                            data: Some(pb::image::Data::Encoded(b"junk".to_vec())),
                        }),
                        depth: None,
                        mask: None,
                    }),
                    label: Some(pb::Label {
                        category: "cup".into(),
                        instance: String::new(),
                    }),
                }],
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::InvalidArgument);
        assert_eq!(
            status.metadata().get("lore-error-code").unwrap(),
            "invalid_image"
        );
        let status = client
            .learn_examples(pb::LearnExamplesRequest {
                examples: vec![pb::LabelledCrop {
                    crop: Some(pb::Crop {
                        rgb: Some(pb::Image {
                            data: Some(pb::image::Data::Encoded(jpeg.clone())),
                        }),
                        depth: None,
                        mask: None,
                    }),
                    label: None,
                }],
            })
            .await
            .unwrap_err();
        assert_eq!(
            status.metadata().get("lore-error-code").unwrap(),
            "invalid_label"
        );
        let status = client
            .forget(pb::ForgetRequest {
                category: "zebra".into(),
                instance: String::new(),
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::NotFound);
    });

    assert_eq!(fingerprint(&server.client().stats().unwrap()), before);
    assert!(server.terminate());
}
