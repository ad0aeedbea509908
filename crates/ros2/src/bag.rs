//! rosbag2 recordings: reading the sqlite3 (`*.db3`) and MCAP storages, writing MCAP. A bag is a folder
//! with `metadata.yaml` and its storage files, or one storage file; messages are read in timestamp order
//! per file, files in name order (rosbag2 splits a recording into `NAME_0`, `NAME_1`, ...).

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

/// One recorded message: CDR bytes as rosbag2 stores them.
pub struct BagMessage {
    pub topic: String,
    pub log_time: i64,
    pub data: Vec<u8>,
}

/// The storage files of a bag, in order.
pub fn storage_files(bag: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let is_storage = |p: &Path| p.extension().is_some_and(|e| e == "db3" || e == "mcap");
    if bag.is_file() {
        if !is_storage(bag) {
            bail!(
                "{} is neither a .db3 nor a .mcap file (compressed bags are not read)",
                bag.display()
            );
        }
        return Ok(vec![bag.to_path_buf()]);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(bag)
        .with_context(|| format!("cannot read the bag {}", bag.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| is_storage(p))
        .collect();
    // Split files sort by their number, not as text (NAME_10 after NAME_9).
    files.sort_by_key(|p| {
        let stem = p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let number = stem
            .rsplit('_')
            .next()
            .and_then(|n| n.parse::<u64>().ok())
            .unwrap_or(0);
        (number, stem)
    });
    if files.is_empty() {
        bail!("no .db3 or .mcap storage file in {}", bag.display());
    }
    Ok(files)
}

/// Calls `each` for every message of `topics` in `file`, in timestamp order.
pub fn read_file(
    file: &Path,
    topics: &[&str],
    each: &mut dyn FnMut(BagMessage) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    if file.extension().is_some_and(|e| e == "db3") {
        read_sqlite(file, topics, each)
    } else {
        read_mcap(file, topics, each)
    }
}

fn read_sqlite(
    file: &Path,
    topics: &[&str],
    each: &mut dyn FnMut(BagMessage) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let db =
        rusqlite::Connection::open_with_flags(file, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .with_context(|| format!("cannot open {}", file.display()))?;
    let mut statement = db
        .prepare(
            "SELECT topics.name, topics.serialization_format, messages.timestamp, messages.data \
             FROM messages JOIN topics ON messages.topic_id = topics.id ORDER BY messages.timestamp",
        )
        .with_context(|| format!("{} is not a rosbag2 sqlite3 file", file.display()))?;
    let mut rows = statement.query([])?;
    while let Some(row) = rows.next()? {
        let topic: String = row.get(0)?;
        if !topics.contains(&topic.as_str()) {
            continue;
        }
        let format: String = row.get(1)?;
        if format != "cdr" {
            bail!("topic {topic} is serialised as `{format}`, not cdr");
        }
        each(BagMessage {
            topic,
            log_time: row.get(2)?,
            data: row.get(3)?,
        })?;
    }
    Ok(())
}

fn read_mcap(
    file: &Path,
    topics: &[&str],
    each: &mut dyn FnMut(BagMessage) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let bytes = std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))?;
    let mut messages = Vec::new();
    for message in mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{} is not an MCAP file", file.display()))?
    {
        let message = message.with_context(|| format!("reading {}", file.display()))?;
        if !topics.contains(&message.channel.topic.as_str()) {
            continue;
        }
        if message.channel.message_encoding != "cdr" {
            bail!(
                "topic {} is encoded as `{}`, not cdr",
                message.channel.topic,
                message.channel.message_encoding
            );
        }
        messages.push(BagMessage {
            topic: message.channel.topic.clone(),
            log_time: message.log_time as i64,
            data: message.data.into_owned(),
        });
    }
    // MCAP chunks may overlap in time; rosbag2's own player orders by log time too.
    messages.sort_by_key(|m| m.log_time);
    for message in messages {
        each(message)?;
    }
    Ok(())
}

/// An MCAP file in rosbag2's layout (profile `ros2`, `ros2msg` schemas, `cdr` messages) with one topic.
pub struct McapOut<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channel: u16,
    sequence: u32,
}

impl McapOut<BufWriter<std::fs::File>> {
    pub fn create(path: &Path, topic: &str, type_name: &str, schema: &str) -> anyhow::Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library("lore")
            .create(BufWriter::new(file))?;
        let schema = writer.add_schema(type_name, "ros2msg", schema.as_bytes())?;
        let mut metadata = BTreeMap::new();
        // rosbag2 parses this as a YAML list; an empty one makes players use their default QoS.
        metadata.insert("offered_qos_profiles".to_string(), "[]".to_string());
        let channel = writer.add_channel(schema, topic, "cdr", &metadata)?;
        Ok(Self {
            writer,
            channel,
            sequence: 0,
        })
    }
}

impl<W: Write + Seek> McapOut<W> {
    pub fn write(&mut self, log_time: i64, data: &[u8]) -> anyhow::Result<()> {
        self.sequence += 1;
        let time = log_time.max(0) as u64;
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: self.channel,
                sequence: self.sequence,
                log_time: time,
                publish_time: time,
            },
            data,
        )?;
        Ok(())
    }

    pub fn finish(mut self) -> anyhow::Result<()> {
        self.writer.finish()?;
        Ok(())
    }
}
