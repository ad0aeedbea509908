//! Calibration measured online through the real servers: corrections, a labelled unknown and a teaching
//! session's captured views become held-out evidence; `/v1/stats` (HTTP and gRPC) reports ECE, MCE and the
//! reliability bins over it; a fit is refused on too little evidence, applied on enough, and survives a
//! restart.

use crate::common;

use common::{eth80_present, eth80_views, rgb_crops, rgb_form, Server};
use lore_proto::{pb, RecognitionClient};
use reqwest::blocking::Client;
use serde_json::{json, Value};

fn check_block(calibration: &Value) {
    let evidence = calibration["evidence"].as_u64().unwrap();
    let bins = calibration["bins"].as_array().unwrap();
    assert_eq!(bins.len(), 10);
    let counted: u64 = bins.iter().map(|b| b["count"].as_u64().unwrap()).sum();
    assert_eq!(counted, evidence, "bins sum to the evidence: {calibration}");
    for key in ["ece", "mce"] {
        let v = calibration[key].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&v), "{key} = {v}");
    }
    assert!(calibration["ece"].as_f64().unwrap() <= calibration["mce"].as_f64().unwrap() + 1e-6);
    for b in bins.iter().filter(|b| b["count"].as_u64().unwrap() > 0) {
        let conf = b["mean_confidence"].as_f64().unwrap();
        assert!(conf >= b["lower"].as_f64().unwrap() - 1e-6);
        assert!(conf <= b["upper"].as_f64().unwrap() + 1e-6);
    }
    if calibration["mistakes"].as_u64().unwrap() == 0 {
        // Without a mistake there is nothing to fit a temperature to.
        assert!(
            calibration.get("fitted_temperature").is_none(),
            "{calibration}"
        );
        return;
    }
    for key in ["fitted_ece", "fitted_mce"] {
        let v = calibration[key].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&v), "{key} = {v}");
    }
    let fitted_bins: u64 = calibration["fitted_bins"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["count"].as_u64().unwrap())
        .sum();
    assert_eq!(fitted_bins, evidence);
    assert!(calibration["fitted_temperature"].as_f64().unwrap() > 0.0);
    // The fit minimises the NLL, so it is never worse there than the temperature in use.
    assert!(
        calibration["fitted_nll"].as_f64().unwrap() <= calibration["nll"].as_f64().unwrap() + 1e-6
    );
}

#[test]
fn held_out_evidence_fills_the_calibration_report() {
    if !eth80_present() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let http = Client::new();
    let server = Server::start(data.path(), &[]).expect("lore starts");
    let fresh = server.client().stats().unwrap();
    assert_eq!(fresh["calibration"]["evidence"], 0);
    assert_eq!(fresh["calibration"]["temperature_source"], "config");
    let response = http.post(server.url("/v1/calibration/fit")).send().unwrap();
    assert_eq!(response.status().as_u16(), 409);

    // Look-alike categories (round fruit, four-legged animals), so held-out instances are sometimes wrong.
    let classes = [
        ("apple", "apple1"),
        ("tomato", "tomato1"),
        ("pear", "pear1"),
        ("cow", "cow1"),
        ("horse", "horse1"),
        ("dog", "dog1"),
    ];
    for (category, instance) in classes {
        let views: Vec<_> = eth80_views(category, instance)
            .into_iter()
            .step_by(4)
            .collect();
        server
            .client()
            .learn(category, Some(instance), &rgb_crops(&views))
            .expect("the server learns");
    }

    // Corrections of unseen instances of known categories: each is scored before it is learned.
    let mut corrections = 0;
    for (category, instance) in [
        ("apple", "apple2"),
        ("tomato", "tomato2"),
        ("pear", "pear2"),
        ("cow", "cow2"),
        ("horse", "horse2"),
        ("dog", "dog2"),
    ] {
        for file in eth80_views(category, instance).iter().step_by(8).take(5) {
            let form = rgb_form(std::slice::from_ref(file)).text("category", category);
            assert!(http
                .post(server.url("/v1/corrections"))
                .multipart(form)
                .send()
                .unwrap()
                .status()
                .is_success());
            corrections += 1;
        }
    }
    let after_corrections = server.client().stats().unwrap();
    let calibration = &after_corrections["calibration"];
    assert_eq!(calibration["evidence"], corrections, "{calibration}");
    assert_eq!(calibration["sources"]["corrections"], corrections);
    check_block(calibration);

    // A teaching session of a new instance of a known category: its captured views, scored by the network
    // as it was before the session, count once it commits.
    let opened: Value = http
        .post(server.url("/v1/teach"))
        .json(&json!({"label": {"category": "dog", "instance": "dog3"}}))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let id = opened["id"].as_str().unwrap().to_string();
    let captured: Vec<_> = eth80_views("dog", "dog3").into_iter().step_by(3).collect();
    // The answer comes once the session has processed the views.
    let status: Value = http
        .post(server.url(&format!("/v1/teach/{id}/views")))
        .multipart(rgb_form(&captured))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(status["captured"], captured.len(), "{status}");
    assert_eq!(
        server.client().stats().unwrap()["calibration"]["evidence"],
        corrections,
        "nothing counts before commit"
    );
    assert!(http
        .post(server.url(&format!("/v1/teach/{id}/commit")))
        .send()
        .unwrap()
        .status()
        .is_success());
    let after_teach = server.client().stats().unwrap();
    let calibration = &after_teach["calibration"];
    assert_eq!(
        calibration["sources"]["teaching"],
        captured.len(),
        "{calibration}"
    );
    assert_eq!(calibration["evidence"], corrections + captured.len());
    check_block(calibration);
    eprintln!("calibration after corrections and teaching: {calibration}");

    // The same block over gRPC.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let grpc_url = server.grpc_url().unwrap();
    let grpc = runtime.block_on(async move {
        let mut client = RecognitionClient::connect(grpc_url).await.unwrap();
        client
            .get_stats(pb::GetStatsRequest {})
            .await
            .unwrap()
            .into_inner()
            .calibration
            .unwrap()
    });
    assert_eq!(grpc.evidence, calibration["evidence"].as_u64().unwrap());
    assert_eq!(grpc.bins.len(), 10);
    assert_eq!(
        grpc.bins.iter().map(|b| b.count).sum::<u64>(),
        grpc.evidence
    );
    assert!((0.0..=1.0).contains(&grpc.ece) && (0.0..=1.0).contains(&grpc.mce));
    assert!((grpc.ece - calibration["ece"].as_f64().unwrap()).abs() < 1e-6);
    // No fit applied yet: the configured temperature, or the held-out model's own once a refit has found
    // enough mistakes (when the background refit gets there is a matter of timing).
    assert!(
        matches!(grpc.temperature_source.as_str(), "config" | "held_out"),
        "{}",
        grpc.temperature_source
    );

    // Applying the fit: later probabilities use it, and it survives a restart.
    assert!(
        calibration["mistakes"].as_u64().unwrap() >= 3,
        "look-alike held-out instances give the fit mistakes to work with: {calibration}"
    );
    let fitted = calibration["fitted_temperature"].as_f64().unwrap();
    let response = http.post(server.url("/v1/calibration/fit")).send().unwrap();
    assert_eq!(response.status().as_u16(), 200);
    let fit: Value = response.json().unwrap();
    assert!(
        (fit["temperature"].as_f64().unwrap() - fitted).abs() < 1e-4 * fitted,
        "{fit}"
    );
    assert_eq!(fit["calibration"]["temperature_source"], "fitted");
    let applied = server.client().stats().unwrap()["calibration"].clone();
    assert!((applied["temperature"].as_f64().unwrap() - fitted).abs() < 1e-4 * fitted);
    assert!(
        (applied["ece"].as_f64().unwrap() - applied["fitted_ece"].as_f64().unwrap()).abs() < 1e-6
    );
    assert!(server.terminate());

    let restarted = Server::start(data.path(), &[]).expect("lore starts");
    let reopened = restarted.client().stats().unwrap()["calibration"].clone();
    assert_eq!(reopened["temperature_source"], "fitted");
    assert!((reopened["temperature"].as_f64().unwrap() - fitted).abs() < 1e-4 * fitted);
    assert_eq!(
        reopened["evidence"], calibration["evidence"],
        "the ring is persisted"
    );
    assert!(restarted.terminate());
}
