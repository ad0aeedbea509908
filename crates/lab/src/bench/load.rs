//! Clients of the server under test: a robot classifying one crop per request (HTTP multipart or gRPC),
//! alone, several at once, or while a tutor teaches flat out through teaching sessions.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use reqwest::blocking::{multipart, Client};
use serde_json::Value;

use lore_proto::pb;
use lore_proto::RecognitionClient;

/// One crop as the robot sends it: PNG files as they were captured.
#[derive(Debug, Clone)]
pub struct Crop {
    pub category: String,
    pub instance: String,
    pub rgb: Vec<u8>,
    pub depth: Option<Vec<u8>>,
    pub mask: Option<Vec<u8>>,
}

impl Crop {
    /// The same crop without depth (and so without normals): what an RGB-only camera sends.
    pub fn rgb_only(&self) -> Self {
        Self {
            depth: None,
            mask: None,
            ..self.clone()
        }
    }

    fn form(&self) -> multipart::Form {
        let part = |bytes: &[u8], name: &str| {
            multipart::Part::bytes(bytes.to_vec()).file_name(format!("{name}.png"))
        };
        let mut form = multipart::Form::new().part("rgb", part(&self.rgb, "rgb"));
        if let Some(depth) = &self.depth {
            form = form.part("depth", part(depth, "depth"));
        }
        if let Some(mask) = &self.mask {
            form = form.part("mask", part(mask, "mask"));
        }
        form
    }

    fn message(&self) -> pb::Crop {
        let image = |bytes: &Vec<u8>| pb::Image {
            data: Some(pb::image::Data::Encoded(bytes.clone())),
        };
        pb::Crop {
            rgb: Some(image(&self.rgb)),
            depth: self.depth.as_ref().map(image),
            mask: self.mask.as_ref().map(image),
        }
    }
}

/// The stage times a classify answer reports, in milliseconds.
#[derive(Debug, Clone, Copy, Default)]
pub struct Stages {
    pub decode_ms: f64,
    pub preprocess_ms: f64,
    pub features_ms: f64,
    pub search_ms: f64,
    pub total_ms: f64,
}

impl Stages {
    fn from_json(timings: &Value) -> Self {
        let get = |k: &str| timings[k].as_f64().unwrap_or(0.0);
        Self {
            decode_ms: get("decode_ms"),
            preprocess_ms: get("preprocess_ms"),
            features_ms: get("features_ms"),
            search_ms: get("search_ms"),
            total_ms: get("total_ms"),
        }
    }
}

/// An HTTP robot with its own keep-alive connection.
pub struct HttpRobot {
    client: Client,
    server: String,
}

impl HttpRobot {
    /// The command-line client's own (its `--api-key` and TLS files included).
    pub fn new(server: &str) -> anyhow::Result<Self> {
        Ok(Self {
            client: lore_client::http::client()?,
            server: server.trim_end_matches('/').to_string(),
        })
    }

    /// Classifies one crop; the latency is the client's wall time, request built to body read.
    pub fn classify(&self, crop: &Crop) -> anyhow::Result<(Duration, Stages)> {
        let (took, body) = self.post("/v1/classify", crop.form())?;
        Ok((took, Stages::from_json(&body["timings"])))
    }

    /// Posts a multipart form to `path` and reads the JSON answer, which must be a success; the latency is
    /// the client's wall time, request built to body read.
    pub fn post(&self, path: &str, form: multipart::Form) -> anyhow::Result<(Duration, Value)> {
        let started = Instant::now();
        let response = self
            .client
            .post(format!("{}{path}", self.server))
            .multipart(form)
            .send()?;
        let status = response.status();
        let body: Value = response
            .json()
            .with_context(|| format!("{path} answered without JSON"))?;
        let took = started.elapsed();
        if !status.is_success() {
            bail!("{path} answered {status}: {body}");
        }
        Ok((took, body))
    }
}

/// A gRPC robot: one channel, requests one after another.
pub struct GrpcRobot {
    runtime: tokio::runtime::Runtime,
    client: RecognitionClient<tonic::transport::Channel>,
    authorization: Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
}

impl GrpcRobot {
    /// Sends the command's `--api-key`, as the HTTP robots do.
    pub fn new(endpoint: &str) -> anyhow::Result<Self> {
        let authorization = lore_client::http::api_key()
            .map(|k| format!("Bearer {k}").parse())
            .transpose()
            .context("the API key is not a valid metadata value")?;
        // A current-thread runtime keeps the client on the calling thread, as a robot's loop would be.
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let client = runtime
            .block_on(RecognitionClient::connect(endpoint.to_string()))
            .with_context(|| format!("connecting to {endpoint}"))?
            .max_decoding_message_size(64 << 20);
        Ok(Self {
            runtime,
            client,
            authorization,
        })
    }

    pub fn classify(&mut self, crop: &Crop) -> anyhow::Result<Duration> {
        let request = self.request(pb::ClassifyRequest {
            crop: Some(crop.message()),
            top_k: 5,
        });
        let started = Instant::now();
        let client = &mut self.client;
        self.runtime
            .block_on(client.classify(request))
            .context("gRPC classify")?;
        Ok(started.elapsed())
    }

    /// Classifies one whole frame; the latency is the client's wall time.
    pub fn classify_frame(
        &mut self,
        message: pb::ClassifyFrameRequest,
    ) -> anyhow::Result<(Duration, pb::ClassifyFrameResponse)> {
        let request = self.request(message);
        let started = Instant::now();
        let client = &mut self.client;
        let answer = self
            .runtime
            .block_on(client.classify_frame(request))
            .context("gRPC classify frame")?
            .into_inner();
        Ok((started.elapsed(), answer))
    }

    /// The message with the command's key.
    fn request<T>(&self, message: T) -> tonic::Request<T> {
        let mut request = tonic::Request::new(message);
        if let Some(value) = &self.authorization {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        request
    }
}

/// Teaches the server `examples` one labelled crop per request (the benchmark's known classes).
pub fn teach_examples(server: &str, examples: &[Crop]) -> anyhow::Result<()> {
    let client = lore_client::http::client()?;
    for crop in examples {
        let form = crop
            .form()
            .text("category", crop.category.clone())
            .text("instance", crop.instance.clone());
        let response = client
            .post(format!("{}/v1/examples", server.trim_end_matches('/')))
            .multipart(form)
            .send()?;
        if !response.status().is_success() {
            bail!(
                "examples answered {}: {}",
                response.status(),
                response.text()?
            );
        }
    }
    Ok(())
}

/// A tutor teaching objects through sessions back to back, one view per request, until `stop` is set.
/// Each object gets a fresh instance name, so every session teaches something new. Returns the views offered.
pub fn tutor(server: &str, objects: &[Vec<Crop>], stop: &AtomicBool) -> anyhow::Result<usize> {
    let base = server.trim_end_matches('/');
    let client = lore_client::http::client()?;
    let send = |request: reqwest::blocking::RequestBuilder| -> anyhow::Result<Value> {
        let response = request.send()?;
        let status = response.status();
        let body: Value = response.json()?;
        if !status.is_success() {
            bail!("teaching answered {status}: {body}");
        }
        Ok(body)
    };
    let mut offered = 0;
    for round in 0.. {
        for (n, views) in objects.iter().enumerate() {
            let Some(first) = views.first() else { continue };
            let opened = send(client.post(format!("{base}/v1/teach")).json(&serde_json::json!({
                "label": {"category": first.category, "instance": format!("{}-tutor-{round}-{n}", first.instance)}
            })))?;
            let id = opened["id"].as_str().context("no session id")?.to_string();
            for view in views {
                if stop.load(Ordering::Relaxed) {
                    send(client.delete(format!("{base}/v1/teach/{id}")))?;
                    return Ok(offered);
                }
                let status = send(
                    client
                        .post(format!("{base}/v1/teach/{id}/views"))
                        .multipart(view.form()),
                )?;
                offered += 1;
                if status["capture_more"] == false {
                    break;
                }
            }
            send(client.post(format!("{base}/v1/teach/{id}/commit")))?;
        }
    }
    Ok(offered)
}

/// `clients` HTTP robots classifying `queries` round-robin for `seconds`; returns every latency and the
/// wall time.
pub fn concurrent(
    server: &str,
    queries: &[Crop],
    clients: usize,
    seconds: f64,
) -> anyhow::Result<(Vec<Duration>, Duration)> {
    let started = Instant::now();
    let results: Vec<anyhow::Result<Vec<Duration>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..clients)
            .map(|c| {
                scope.spawn(move || -> anyhow::Result<Vec<Duration>> {
                    let robot = HttpRobot::new(server)?;
                    let mut latencies = Vec::new();
                    let mut i = c * 7;
                    while started.elapsed().as_secs_f64() < seconds {
                        latencies.push(robot.classify(&queries[i % queries.len()])?.0);
                        i += 1;
                    }
                    Ok(latencies)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| bail!("a client panicked")))
            .collect()
    });
    let elapsed = started.elapsed();
    let mut all = Vec::new();
    for r in results {
        all.extend(r?);
    }
    Ok((all, elapsed))
}
