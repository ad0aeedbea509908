//! The real binary over TLS: HTTPS and gRPC with one certificate, mutual TLS with a client CA, and the
//! start-up checks of the certificate flags. Certificates are made afresh by each test.

use std::path::Path;
use std::process::Command;

use crate::common;

use common::pki::{Pair, Pki};
use common::Server;
use lore_proto::{pb, RecognitionClient};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};

fn tls_args(pki: &Pki) -> Vec<String> {
    let server = pki.server();
    vec![
        "--tls-cert".into(),
        server.cert.display().to_string(),
        "--tls-key".into(),
        server.key.display().to_string(),
    ]
}

fn start(data: &Path, args: &[String]) -> Server {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    // Debug logs of the TLS layer name each verified client.
    Server::start_with_env(data, &args, &[("RUST_LOG", "info,lore::api::tls=debug")])
        .expect("lore starts")
}

fn https(server: &Server, path: &str) -> String {
    format!("https://localhost:{}{path}", server.http_addr().port())
}

fn https_client(pki: &Pki, identity: Option<&Pair>) -> reqwest::blocking::Client {
    let mut builder = reqwest::blocking::Client::builder()
        .add_root_certificate(reqwest::Certificate::from_pem(&pki.ca_pem()).unwrap());
    if let Some(pair) = identity {
        builder = builder.identity(reqwest::Identity::from_pem(&pair.identity_pem()).unwrap());
    }
    builder.build().unwrap()
}

fn png(path: &Path) {
    let image = image::RgbImage::from_fn(64, 64, |x, y| {
        image::Rgb([(x * 4) as u8, (y * 4) as u8, 128])
    });
    image.save(path).unwrap();
}

/// `GetStats` over gRPC with TLS trusting the test CA, presenting `identity` if given.
fn grpc_stats(server: &Server, pki: &Pki, identity: Option<&Pair>) -> Result<u64, String> {
    let mut tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(pki.ca_pem()))
        .domain_name("localhost");
    if let Some(pair) = identity {
        tls = tls.identity(Identity::from_pem(
            std::fs::read(&pair.cert).unwrap(),
            std::fs::read(&pair.key).unwrap(),
        ));
    }
    let url = format!("https://127.0.0.1:{}", server.grpc_addr().port());
    tokio::runtime::Runtime::new()
        .unwrap()
        .block_on(async move {
            let channel = Endpoint::from_shared(url)
                .unwrap()
                .tls_config(tls)
                .map_err(|e| e.to_string())?
                .connect()
                .await
                .map_err(|e| format!("connect: {e}"))?;
            RecognitionClient::new(channel)
                .get_stats(pb::GetStatsRequest {})
                .await
                .map(|stats| stats.into_inner().schema_version as u64)
                .map_err(|e| format!("call: {e}"))
        })
}

fn lore_cli(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lore"))
        .args(args)
        .env_remove("LORE_CONFIG")
        .output()
        .unwrap()
}

#[test]
fn serves_https_and_grpc_over_tls_and_refuses_plain_connections() {
    let data = tempfile::tempdir().unwrap();
    let pki = Pki::new();
    let server = start(data.path(), &tls_args(&pki));
    let http = https_client(&pki, None);

    let stats = http.get(https(&server, "/v1/stats")).send().unwrap();
    assert_eq!(stats.status(), 200);
    let crop = pki.dir().join("crop.png");
    png(&crop);
    let form = reqwest::blocking::multipart::Form::new()
        .text("category", "gradient")
        .part(
            "rgb",
            reqwest::blocking::multipart::Part::bytes(std::fs::read(&crop).unwrap()),
        );
    let learned = http
        .post(https(&server, "/v1/examples"))
        .multipart(form)
        .send()
        .unwrap();
    assert!(learned.status().is_success(), "{:?}", learned.text());
    let answer: serde_json::Value = http
        .post(https(&server, "/v1/classify"))
        .multipart(common::rgb_form(&[crop]))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(answer["top_k"][0]["category"], "gradient", "{answer}");

    // Plain HTTP to the TLS port is not served, and the failed handshake leaves the listener serving.
    let plain = reqwest::blocking::Client::new()
        .get(format!(
            "http://127.0.0.1:{}/v1/stats",
            server.http_addr().port()
        ))
        .send();
    assert!(plain.is_err(), "{plain:?}");
    assert_eq!(
        http.get(https(&server, "/healthz"))
            .send()
            .unwrap()
            .status(),
        200
    );

    // A client that trusts no CA for the server's certificate does not get through.
    assert!(reqwest::blocking::Client::new()
        .get(https(&server, "/healthz"))
        .send()
        .is_err());

    assert!(grpc_stats(&server, &pki, None).unwrap() > 0);
    let plain_grpc: Result<(), String> = tokio::runtime::Runtime::new().unwrap().block_on(async {
        let channel = Endpoint::from_shared(server.grpc_url().unwrap())
            .unwrap()
            .connect()
            .await
            .map_err(|e| e.to_string())?;
        RecognitionClient::new(channel)
            .get_stats(pb::GetStatsRequest {})
            .await
            .map(|_| ())
            .map_err(|e| e.to_string())
    });
    assert!(plain_grpc.is_err(), "plain gRPC to the TLS port");

    // The command-line client trusts the CA it is given, and no other.
    let ca = pki.ca().display().to_string();
    let url = https(&server, "");
    let cli = lore_cli(&["stats", "--server", &url, "--ca-cert", &ca]);
    assert!(
        cli.status.success(),
        "{}",
        String::from_utf8_lossy(&cli.stderr)
    );
    assert!(String::from_utf8_lossy(&cli.stdout).contains("schema_version"));
    let untrusting = lore_cli(&["stats", "--server", &url]);
    assert!(!untrusting.status.success());

    assert!(server.terminate(), "graceful shutdown over TLS");
}

#[test]
fn mutual_tls_admits_only_client_certificates_of_the_client_ca() {
    let data = tempfile::tempdir().unwrap();
    let pki = Pki::new();
    let mut args = tls_args(&pki);
    args.extend(["--tls-client-ca".into(), pki.ca().display().to_string()]);
    let server = start(data.path(), &args);
    let url = https(&server, "/v1/stats");

    let anonymous = https_client(&pki, None).get(&url).send();
    assert!(anonymous.is_err(), "no client certificate: {anonymous:?}");
    let stranger = https_client(&pki, Some(&pki.stranger())).get(&url).send();
    assert!(stranger.is_err(), "certificate of another CA: {stranger:?}");
    let admitted = https_client(&pki, Some(&pki.client()))
        .get(&url)
        .send()
        .unwrap();
    assert_eq!(admitted.status(), 200);

    assert!(grpc_stats(&server, &pki, None).is_err());
    assert!(grpc_stats(&server, &pki, Some(&pki.stranger())).is_err());
    assert!(grpc_stats(&server, &pki, Some(&pki.client())).unwrap() > 0);

    let client = pki.client();
    let cli = lore_cli(&[
        "stats",
        "--server",
        &https(&server, ""),
        "--ca-cert",
        &pki.ca().display().to_string(),
        "--client-cert",
        &client.cert.display().to_string(),
        "--client-key",
        &client.key.display().to_string(),
    ]);
    assert!(
        cli.status.success(),
        "{}",
        String::from_utf8_lossy(&cli.stderr)
    );

    let log = server.log();
    assert!(
        log.contains("CN=arm-7"),
        "the verified subject is logged:\n{log}"
    );
}

#[test]
fn start_up_refuses_a_certificate_without_its_key() {
    let data = tempfile::tempdir().unwrap();
    let pki = Pki::new();
    let output = Command::new(env!("CARGO_BIN_EXE_lore"))
        .arg("serve")
        .arg("--data-dir")
        .arg(data.path())
        .args(["--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0"])
        .arg("--model-dir")
        .arg(common::model_dir())
        .arg("--tls-cert")
        .arg(pki.server().cert)
        .env_remove("LORE_CONFIG")
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("without --tls-key"), "{stderr}");
}
