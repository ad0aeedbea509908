//! The fleet's NATS resources: one JetStream stream for the journal, one object store for crops and
//! checkpoints, one core subject for heartbeats. Names derive from `--fleet-name`, so several fleets can
//! share a NATS server.

use std::time::Duration;

use async_nats::jetstream::{self, object_store, stream};

use crate::error::{Error, Result};

/// Header naming what a stream message is: a `record` (a learner batch) or a `hash` (of the network).
pub const KIND: &str = "Lore-Kind";
/// Header: the publishing writer's store id.
pub const WRITER: &str = "Lore-Writer";
/// Header: the writer's outbox key of the message.
pub const KEY: &str = "Lore-Key";
/// Header: the publishing member's node name.
pub const NODE: &str = "Lore-Node";

pub const KIND_RECORD: &str = "record";
pub const KIND_HASH: &str = "hash";

/// The object holding the newest checkpoint.
pub const CHECKPOINT_OBJECT: &str = "checkpoint";

/// The object holding a stored view's crops.
pub fn view_object(id: u64) -> String {
    format!("view-{id:016x}")
}

pub fn nats_error(what: &str, e: impl std::fmt::Display) -> Error {
    Error::NotReady(format!("fleet: {what}: {e}"))
}

#[derive(Clone)]
pub struct Connection {
    /// Looked up once: every lookup is a round trip to the server.
    stream: std::sync::Arc<tokio::sync::OnceCell<stream::Stream>>,
    bucket: std::sync::Arc<tokio::sync::OnceCell<object_store::ObjectStore>>,
    pub client: async_nats::Client,
    pub jetstream: jetstream::Context,
    pub stream_name: String,
    pub journal_subject: String,
    pub heartbeat_subject: String,
    pub bucket_name: String,
}

impl Connection {
    /// Connects (failing when the server cannot be reached at all; later outages are reconnected) and makes
    /// sure the stream and object store exist.
    pub async fn open(url: &str, fleet: &str, node: &str) -> Result<Self> {
        if fleet.is_empty()
            || !fleet
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(Error::Config(format!(
                "--fleet-name {fleet:?}: use letters, digits, '-' and '_' only"
            )));
        }
        let client = async_nats::ConnectOptions::new()
            .name(format!("lore {node}"))
            .connection_timeout(Duration::from_secs(5))
            .connect(url)
            .await
            .map_err(|e| Error::Config(format!("cannot reach the fleet's NATS at {url}: {e}")))?;
        let jetstream = jetstream::new(client.clone());
        let connection = Self {
            stream: Default::default(),
            bucket: Default::default(),
            client,
            jetstream,
            stream_name: format!("LORE_{fleet}"),
            journal_subject: format!("lore.{fleet}.journal"),
            heartbeat_subject: format!("lore.{fleet}.heartbeat"),
            bucket_name: format!("LORE_{fleet}_FILES"),
        };
        connection.stream().await?;
        connection.bucket().await?;
        Ok(connection)
    }

    /// The journal stream, created on first use: file storage, no limits (entries are never dropped, so a
    /// replica can always catch up), and a de-duplication window covering a writer's retries.
    pub async fn stream(&self) -> Result<stream::Stream> {
        self.stream
            .get_or_try_init(|| self.open_stream())
            .await
            .cloned()
    }

    async fn open_stream(&self) -> Result<stream::Stream> {
        self.jetstream
            .get_or_create_stream(stream::Config {
                name: self.stream_name.clone(),
                subjects: vec![self.journal_subject.clone()],
                storage: stream::StorageType::File,
                duplicate_window: Duration::from_secs(120),
                allow_direct: true,
                ..Default::default()
            })
            .await
            .map_err(|e| nats_error("cannot open the journal stream", e))
    }

    pub async fn bucket(&self) -> Result<object_store::ObjectStore> {
        self.bucket
            .get_or_try_init(|| self.open_bucket())
            .await
            .cloned()
    }

    async fn open_bucket(&self) -> Result<object_store::ObjectStore> {
        match self.jetstream.get_object_store(&self.bucket_name).await {
            Ok(bucket) => Ok(bucket),
            Err(_) => self
                .jetstream
                .create_object_store(object_store::Config {
                    bucket: self.bucket_name.clone(),
                    description: Some("lore: crops of stored views and checkpoints".into()),
                    storage: stream::StorageType::File,
                    ..Default::default()
                })
                .await
                .map_err(|e| nats_error("cannot open the object store", e)),
        }
    }

    /// `(first, last)` sequence the stream holds; `(0, 0)` when empty.
    pub async fn stream_bounds(&self) -> Result<(u64, u64)> {
        let stream = self.stream().await?;
        let info = stream
            .get_info()
            .await
            .map_err(|e| nats_error("cannot read the journal stream", e))?;
        Ok((info.state.first_sequence, info.state.last_sequence))
    }

    /// One object's bytes, `None` when there is no such object.
    pub async fn get_object(&self, name: &str) -> Result<Option<Vec<u8>>> {
        use tokio::io::AsyncReadExt;
        let bucket = self.bucket().await?;
        let mut object = match bucket.get(name).await {
            Ok(object) => object,
            Err(e) if e.kind() == object_store::GetErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(nats_error(&format!("cannot read object {name}"), e)),
        };
        let mut bytes = Vec::new();
        object
            .read_to_end(&mut bytes)
            .await
            .map_err(|e| nats_error(&format!("cannot read object {name}"), e))?;
        Ok(Some(bytes))
    }

    pub async fn put_object(&self, name: &str, bytes: &[u8]) -> Result<()> {
        let bucket = self.bucket().await?;
        let mut reader = bytes;
        bucket
            .put(name, &mut reader)
            .await
            .map_err(|e| nats_error(&format!("cannot write object {name}"), e))?;
        Ok(())
    }

    pub async fn delete_object(&self, name: &str) -> Result<()> {
        let bucket = self.bucket().await?;
        match bucket.delete(name).await {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == object_store::DeleteErrorKind::NotFound => Ok(()),
            Err(e) => Err(nats_error(&format!("cannot delete object {name}"), e)),
        }
    }
}
