//! Clients of the server under test: a robot classifying one crop per request (HTTP multipart or gRPC),
//! alone, several at once, or while a tutor teaches flat out through teaching sessions.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use serde_json::Value;

use lore_client::grpc::Recognition;
use lore_client::{Client, ClientArgs, Crop};
use lore_proto::pb;

/// One crop as the robot sends it, PNG files as they were captured, with what it shows.
#[derive(Debug, Clone)]
pub struct Example {
    pub category: String,
    pub instance: String,
    pub crop: Crop,
}

impl Example {
    /// The same example without depth (and so without normals): what an RGB-only camera sends.
    pub fn rgb_only(&self) -> Self {
        Self {
            crop: self.crop.rgb_only(),
            ..self.clone()
        }
    }

    fn message(&self) -> pb::Crop {
        let image = |bytes: &Vec<u8>| pb::Image {
            data: Some(pb::image::Data::Encoded(bytes.clone())),
        };
        pb::Crop {
            rgb: Some(image(&self.crop.rgb)),
            depth: self.crop.depth.as_ref().map(image),
            mask: self.crop.mask.as_ref().map(image),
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
}

impl HttpRobot {
    /// A robot of its own (its own connection), with `client`'s files and key.
    pub fn new(client: &Client) -> anyhow::Result<Self> {
        Ok(Self {
            client: client.separate()?,
        })
    }

    /// Classifies one crop; the latency is the client's wall time, request built to body read.
    pub fn classify(&self, example: &Example) -> anyhow::Result<(Duration, Stages)> {
        let started = Instant::now();
        let body = self.client.classify(&example.crop, None)?;
        Ok((started.elapsed(), Stages::from_json(&body["timings"])))
    }

    /// Classifies one frame; the latency is the client's wall time, request built to body read.
    pub fn classify_frame(
        &self,
        rgb: &[u8],
        depth: &[u8],
        boxes: &str,
    ) -> anyhow::Result<(Duration, Value)> {
        let started = Instant::now();
        let body = self.client.classify_frame(rgb, depth, boxes)?;
        Ok((started.elapsed(), body))
    }
}

/// A gRPC robot: one channel, requests one after another.
pub struct GrpcRobot {
    runtime: tokio::runtime::Runtime,
    client: Recognition,
}

impl GrpcRobot {
    /// Sends the command's `--api-key` and uses its TLS files, as the HTTP robots do.
    pub fn new(endpoint: &str, access: &ClientArgs) -> anyhow::Result<Self> {
        // A current-thread runtime keeps the client on the calling thread, as a robot's loop would be.
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let client = runtime.block_on(lore_client::grpc::connect(
            endpoint,
            &access.tls(),
            access.api_key.as_deref(),
        ))?;
        Ok(Self { runtime, client })
    }

    pub fn classify(&mut self, example: &Example) -> anyhow::Result<Duration> {
        let request = pb::ClassifyRequest {
            crop: Some(example.message()),
            top_k: 5,
        };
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
        let started = Instant::now();
        let client = &mut self.client;
        let answer = self
            .runtime
            .block_on(client.classify_frame(message))
            .context("gRPC classify frame")?
            .into_inner();
        Ok((started.elapsed(), answer))
    }
}

/// Teaches the server `examples` one labelled crop per request (the benchmark's known classes).
pub fn teach_examples(client: &Client, examples: &[Example]) -> anyhow::Result<()> {
    for example in examples {
        client
            .learn(
                &example.category,
                Some(&example.instance),
                std::slice::from_ref(&example.crop),
            )
            .context("teaching the benchmark's examples")?;
    }
    Ok(())
}

/// A tutor teaching objects through sessions back to back, one view per request, until `stop` is set.
/// Each object gets a fresh instance name, so every session teaches something new. Returns the views offered.
pub fn tutor(
    client: &Client,
    objects: &[Vec<Example>],
    stop: &AtomicBool,
) -> anyhow::Result<usize> {
    let mut offered = 0;
    for round in 0.. {
        for (n, views) in objects.iter().enumerate() {
            let Some(first) = views.first() else { continue };
            let instance = format!("{}-tutor-{round}-{n}", first.instance);
            let id = client.teach_open(&first.category, Some(&instance))?;
            for view in views {
                if stop.load(Ordering::Relaxed) {
                    client.teach_abort(&id)?;
                    return Ok(offered);
                }
                let status = client.teach_views(&id, std::slice::from_ref(&view.crop), false)?;
                offered += 1;
                if status["capture_more"] == false {
                    break;
                }
            }
            client.teach_commit(&id)?;
        }
    }
    Ok(offered)
}

/// `clients` HTTP robots classifying `queries` round-robin for `seconds`; returns every latency and the
/// wall time.
pub fn concurrent(
    client: &Client,
    queries: &[Example],
    clients: usize,
    seconds: f64,
) -> anyhow::Result<(Vec<Duration>, Duration)> {
    let started = Instant::now();
    let results: Vec<anyhow::Result<Vec<Duration>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..clients)
            .map(|c| {
                scope.spawn(move || -> anyhow::Result<Vec<Duration>> {
                    let robot = HttpRobot::new(client)?;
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
