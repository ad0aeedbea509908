//! Observation sessions through the real servers: views of an unseen instance fused into one belief, next-view
//! advice, typed errors that leave a session unchanged, and the bidirectional gRPC stream.

use crate::common;

use std::path::PathBuf;

use common::{eth80_present, eth80_views, rgb_crops, shared_data, Server};
use lore_proto::{pb, RecognitionClient};
use reqwest::blocking::{multipart, Client};
use serde_json::{json, Value};

fn eth80(category: &str, instance: &str) -> PathBuf {
    shared_data().join("eth80").join(category).join(instance)
}

fn post_view(
    http: &Client,
    server: &Server,
    id: &str,
    file: &PathBuf,
    azimuth: &str,
    elevation: &str,
) -> reqwest::blocking::Response {
    let form = multipart::Form::new()
        .part("rgb", multipart::Part::bytes(std::fs::read(file).unwrap()))
        .text("azimuth_deg", azimuth.to_string())
        .text("elevation_deg", elevation.to_string());
    http.post(server.url(&format!("/v1/observe/{id}/views")))
        .multipart(form)
        .send()
        .unwrap()
}

#[test]
fn fuses_views_advises_the_next_and_refuses_bad_input() {
    if !eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    for (category, instance) in [
        ("cup", "cup1"),
        ("cup", "cup2"),
        ("car", "car1"),
        ("car", "car2"),
        ("pear", "pear1"),
        ("pear", "pear2"),
    ] {
        let views: Vec<_> = eth80_views(category, instance)
            .into_iter()
            .step_by(3)
            .collect();
        server
            .client()
            .learn(category, Some(instance), &rgb_crops(&views))
            .expect("the server learns");
    }

    let opened: Value = http
        .post(server.url("/v1/observe"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let id = opened["id"].as_str().unwrap().to_string();
    assert!(opened["policy"]["max_views"].as_u64().unwrap() >= 1);

    // An unseen instance, viewed from three directions.
    let held_out = eth80("car", "car3");
    let steps = [
        ("car3-022-000.jpg", "0", "68"),
        ("car3-090-180.jpg", "180", "0"),
        ("car3-045-090.jpg", "90", "45"),
    ];
    let mut last = Value::Null;
    for (i, (file, az, el)) in steps.iter().enumerate() {
        let response = post_view(&http, &server, &id, &held_out.join(file), az, el);
        assert_eq!(response.status().as_u16(), 200);
        last = response.json().unwrap();
        assert_eq!(last["views"], i + 1);
        let p: f64 = last["categories"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c[1].as_f64().unwrap())
            .sum();
        // Those of an object of a learned category, weighed by the chance that it is one once the belief
        // says unknown.
        let expected = if last["unknown"] == true {
            1.0 - last["p_unknown"].as_f64().unwrap()
        } else {
            1.0
        };
        assert!(
            (p - expected).abs() < 1e-3,
            "fused probabilities sum to {expected}: {last}"
        );
        assert_eq!(
            last["unknown"],
            last["p_unknown"].as_f64().unwrap() > 0.5,
            "{last}"
        );
        if last["done"] == true {
            assert!(last["stop_reason"].is_string());
            break;
        }
        assert!(
            last["next_view"]["azimuth_deg"].is_number(),
            "advice while not done: {last}"
        );
    }
    assert_eq!(last["category"], "car", "{last}");

    // Refused views change nothing.
    let before: Value = http
        .get(server.url(&format!("/v1/observe/{id}")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let bad = multipart::Form::new().part("rgb", multipart::Part::bytes(b"junk".to_vec()));
    let response = http
        .post(server.url(&format!("/v1/observe/{id}/views")))
        .multipart(bad)
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 400);
    let half_viewpoint = multipart::Form::new()
        .part(
            "rgb",
            multipart::Part::bytes(std::fs::read(held_out.join("car3-000-000.jpg")).unwrap()),
        )
        .text("azimuth_deg", "10");
    let response = http
        .post(server.url(&format!("/v1/observe/{id}/views")))
        .multipart(half_viewpoint)
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 400);
    let body: Value = response.json().unwrap();
    assert_eq!(body["error"]["code"], "invalid_request");
    let response = post_view(
        &http,
        &server,
        &id,
        &held_out.join("car3-000-000.jpg"),
        "0",
        "120",
    );
    assert_eq!(response.status().as_u16(), 400);
    let after: Value = http
        .get(server.url(&format!("/v1/observe/{id}")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(before, after);

    // Unknown ids, a bad policy.
    let response = post_view(
        &http,
        &server,
        "no-such-session",
        &held_out.join("car3-000-000.jpg"),
        "0",
        "0",
    );
    assert_eq!(response.status().as_u16(), 404);
    let response = http
        .post(server.url("/v1/observe"))
        .json(&json!({"policy": {"unknown_weight": 7.0}}))
        .send()
        .unwrap();
    assert_eq!(response.status().as_u16(), 400);

    assert_eq!(
        http.delete(server.url(&format!("/v1/observe/{id}")))
            .send()
            .unwrap()
            .status()
            .as_u16(),
        200
    );
    assert_eq!(
        http.get(server.url(&format!("/v1/observe/{id}")))
            .send()
            .unwrap()
            .status()
            .as_u16(),
        404
    );

    // The bidirectional stream: views in, beliefs out.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let grpc_url = server.grpc_url().unwrap();
    let crops: Vec<Vec<u8>> = steps
        .iter()
        .map(|(f, _, _)| std::fs::read(held_out.join(f)).unwrap())
        .collect();
    let beliefs = runtime.block_on(async move {
        let mut client = RecognitionClient::connect(grpc_url).await.unwrap();
        let requests = crops.into_iter().map(|bytes| pb::ObservationViewRequest {
            id: String::new(),
            crop: Some(pb::Crop {
                rgb: Some(pb::Image {
                    data: Some(pb::image::Data::Encoded(bytes)),
                }),
                depth: None,
                mask: None,
            }),
            viewpoint: None,
        });
        let mut stream = client
            .observe(tokio_stream::iter(requests))
            .await
            .unwrap()
            .into_inner();
        let mut beliefs = Vec::new();
        while let Some(belief) = stream.message().await.unwrap() {
            beliefs.push(belief);
        }
        beliefs
    });
    assert_eq!(beliefs.len(), 3);
    assert!(beliefs
        .iter()
        .enumerate()
        .all(|(i, b)| b.views as usize == i + 1));
    assert!(beliefs.windows(2).all(|w| w[0].id == w[1].id));
    assert_eq!(beliefs[2].category, "car");
    assert!(server.terminate());
}
