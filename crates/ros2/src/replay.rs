//! `lore-ros2 replay BAG`: a rosbag2 recording through the node's pipeline (the same synchroniser, the same
//! `ClassifyFrame` call), the answers written as JSON lines and/or a new MCAP bag with the output topic.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use serde::Serialize;

use lore_client::TlsFiles;

use super::bag::{self, McapOut};
use super::msgs::{self, Detection2DArray, Image};
use super::pipeline::{self, Lore};
use super::sync::{ApproxSync, Matched, SyncCounts};
use super::Topics;

#[derive(clap::Args, Debug, Clone)]
pub struct ReplayArgs {
    /// The recording: a rosbag2 folder (metadata.yaml and .db3 or .mcap files) or one storage file.
    pub bag: PathBuf,
    /// gRPC URL of lore (http:// or https://).
    #[arg(
        long,
        env = "LORE_GRPC_SERVER",
        default_value = "http://127.0.0.1:50051"
    )]
    pub server: String,
    #[command(flatten)]
    pub topics: Topics,
    /// Write one JSON line per output message here ("-": standard output).
    #[arg(long)]
    pub jsonl: Option<PathBuf>,
    /// Write the output topic to this new MCAP bag.
    #[arg(long)]
    pub out_bag: Option<PathBuf>,
    /// Ranked categories asked per object.
    #[arg(long, default_value_t = 5)]
    pub top_k: u32,
}

#[derive(Debug, Default, Serialize)]
pub struct Summary {
    pub files: usize,
    pub messages: BTreeMap<String, u64>,
    pub sync: SyncCounts,
    pub skipped: BTreeMap<String, u64>,
    pub outputs: u64,
    pub objects: u64,
    /// Objects per answered category (`unknown` when lore called the object unknown, `-` when it knows
    /// nothing yet).
    pub categories: BTreeMap<String, u64>,
    pub seconds: f64,
}

struct Run<'a> {
    lore: Lore,
    runtime: &'a tokio::runtime::Runtime,
    top_k: u32,
    jsonl: Option<Box<dyn Write>>,
    out: Option<McapOut<std::io::BufWriter<std::fs::File>>>,
    summary: Summary,
}

impl Run<'_> {
    fn handle(&mut self, matched: Matched<Image, Image, Detection2DArray>) -> anyhow::Result<()> {
        let decoded = match pipeline::decode(matched) {
            Ok(d) => d,
            Err(skip) => {
                tracing::warn!(%skip, "skipping a frame");
                *self.summary.skipped.entry(skip.to_string()).or_default() += 1;
                return Ok(());
            }
        };
        let answered =
            self.runtime
                .block_on(pipeline::answer(&mut self.lore, &decoded, self.top_k))?;
        self.summary.outputs += 1;
        for object in &answered.record.objects {
            self.summary.objects += 1;
            let key = if object.unknown {
                "unknown".to_string()
            } else if object.category.is_empty() {
                "-".to_string()
            } else {
                object.category.clone()
            };
            *self.summary.categories.entry(key).or_default() += 1;
        }
        if let Some(out) = &mut self.jsonl {
            serde_json::to_writer(&mut *out, &answered.record)?;
            out.write_all(b"\n")?;
        }
        if let Some(out) = &mut self.out {
            let data = msgs::to_cdr(&answered.message).map_err(anyhow::Error::msg)?;
            out.write(answered.record.stamp_ns, &data)?;
        }
        Ok(())
    }
}

pub fn run(args: &ReplayArgs, tls: &TlsFiles, api_key: Option<&str>) -> anyhow::Result<Summary> {
    let started = Instant::now();
    let files = bag::storage_files(&args.bag)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let lore = runtime.block_on(Lore::connect(&args.server, tls, api_key))?;
    let jsonl: Option<Box<dyn Write>> = match &args.jsonl {
        None => None,
        Some(p) if p.as_os_str() == "-" => Some(Box::new(std::io::stdout())),
        Some(p) => Some(Box::new(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        ))),
    };
    let out = args
        .out_bag
        .as_ref()
        .map(|p| {
            McapOut::create(
                p,
                &args.topics.output_topic,
                "vision_msgs/msg/Detection2DArray",
                msgs::DETECTION2DARRAY_SCHEMA,
            )
        })
        .transpose()?;
    let mut run = Run {
        lore,
        runtime: &runtime,
        top_k: args.top_k,
        jsonl,
        out,
        summary: Summary {
            files: files.len(),
            ..Default::default()
        },
    };
    let topics = &args.topics;
    let wanted = [
        topics.color_topic.as_str(),
        topics.depth_topic.as_str(),
        topics.detections_topic.as_str(),
    ];
    let mut sync = ApproxSync::<Image, Image, Detection2DArray>::new(
        topics.sync_tolerance_ms as i64 * 1_000_000,
        topics.sync_queue,
    );
    for file in &files {
        bag::read_file(file, &wanted, &mut |message| {
            *run.summary
                .messages
                .entry(message.topic.clone())
                .or_default() += 1;
            let matched = if message.topic == topics.detections_topic {
                let value: Detection2DArray = msgs::from_cdr(&message.data)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", message.topic))?;
                sync.push_detections(value.header.stamp.nanos(), value)
            } else {
                let value: Image = msgs::from_cdr(&message.data)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", message.topic))?;
                let stamp = value.header.stamp.nanos();
                // One topic may serve as both (an RGB-D driver publishing one image per frame is not
                // this case, but the check keeps the branches exclusive).
                if message.topic == topics.color_topic {
                    sync.push_colour(stamp, value)
                } else {
                    sync.push_depth(stamp, value)
                }
            };
            for m in matched {
                run.handle(m)?;
            }
            Ok(())
        })?;
    }
    for m in sync.flush() {
        run.handle(m)?;
    }
    run.summary.sync = sync.counts;
    if let Some(mut out) = run.jsonl.take() {
        out.flush()?;
    }
    if let Some(out) = run.out.take() {
        out.finish()?;
    }
    run.summary.seconds = started.elapsed().as_secs_f64();
    Ok(run.summary)
}
