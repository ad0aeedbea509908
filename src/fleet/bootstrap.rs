//! A replica's starting point. A replica with an empty store, or one the stream no longer reaches back to,
//! loads the writer's newest checkpoint from the object store (the network, the views with their crops, the
//! calibration evidence, the counters) and follows the stream from the sequence the checkpoint stands at. A
//! replica with a store of its own resumes from its own position.

use std::time::Duration;

use super::nats::{self, Connection};
use crate::error::{Error, Result};
use crate::store::fleet::{BundleFile, FleetStore};
use crate::store::learner::LearnerStore;
use crate::store::views::{decode, ViewCrops};
use crate::store::Store;

/// Where a replica starts: the stream position, and the checkpoint's when it loaded one.
pub struct Start {
    pub position: u64,
    pub checkpoint: Option<u64>,
}

pub async fn prepare(nats: &Connection, store: &Store) -> Result<Start> {
    let fleet = FleetStore::open(store)?;
    let applied = fleet.applied()?;
    let (first, last) = nats.stream_bounds().await?;
    let reachable = applied.is_some_and(|a| first <= a + 1 || last <= a);
    if let Some(position) = applied.filter(|_| reachable) {
        tracing::info!(
            position,
            stream_last = last,
            "replica resumes from its own store"
        );
        return Ok(Start {
            position,
            checkpoint: None,
        });
    }
    let file = loop {
        match nats.get_object(nats::CHECKPOINT_OBJECT).await? {
            Some(bytes) => break decode::<BundleFile>(&bytes)?,
            None => {
                tracing::info!(
                    "waiting for the writer's first checkpoint in the fleet's object store"
                );
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        }
    };
    if first > file.stream_seq + 1 && last > file.stream_seq {
        return Err(Error::NotReady(format!(
            "the fleet's checkpoint stands at stream sequence {} but the stream starts at {first}; start the \
             writer to publish a newer checkpoint",
            file.stream_seq
        )));
    }
    let learner = LearnerStore::open(store)?;
    if learner.stored_views() > 0 || applied.is_some() {
        tracing::warn!(
            "this replica's store is replaced by the writer's checkpoint (it is empty or behind the stream)"
        );
    }
    let mut crops = Vec::with_capacity(file.bundle.views.len());
    for (id, _) in &file.bundle.views {
        crops.push(match nats.get_object(&nats::view_object(*id)).await? {
            Some(bytes) => Some(decode::<ViewCrops>(&bytes)?),
            None => None,
        });
    }
    let views = file.bundle.views.len();
    let nodes = file.bundle.snapshot.nodes.len();
    learner.install_bundle(file.bundle, crops, file.stream_seq)?;
    tracing::info!(
        stream_seq = file.stream_seq,
        views,
        nodes,
        "replica loaded the writer's checkpoint"
    );
    Ok(Start {
        position: file.stream_seq,
        checkpoint: Some(file.stream_seq),
    })
}
