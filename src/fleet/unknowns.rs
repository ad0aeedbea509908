//! Unknowns a replica meets go to the writer's queue, where the tutor answers them: a replica publishes each
//! to a work-queue stream of the fleet, and the writer takes them from it into its queue. The stream keeps
//! them while the writer is away; the queue counts a crop that arrives twice as seen twice, as it does for
//! one robot posting the same crop again.

use std::sync::Arc;
use std::time::Duration;

use async_nats::jetstream::{consumer, stream};
use futures::StreamExt;

use super::nats::nats_error;
use super::Member;
use crate::error::Result;
use crate::store::unknowns::{UnknownCrop, UnknownMeta, UnknownStore};
use crate::store::views::{decode, encode};

/// How long forwarded unknowns wait in the stream for a writer.
const KEEP_FOR: Duration = Duration::from_secs(7 * 24 * 3600);

fn stream_name(member: &Member) -> String {
    format!("{}_UNKNOWNS", member.nats.stream_name)
}

fn subject(member: &Member) -> String {
    format!("lore.{}.unknowns", member.fleet)
}

async fn open_stream(member: &Member) -> Result<stream::Stream> {
    member
        .nats
        .jetstream
        .get_or_create_stream(stream::Config {
            name: stream_name(member),
            subjects: vec![subject(member)],
            retention: stream::RetentionPolicy::WorkQueue,
            storage: stream::StorageType::File,
            max_age: KEEP_FOR,
            ..Default::default()
        })
        .await
        .map_err(|e| nats_error("cannot open the unknowns stream", e))
}

/// A replica: sends one unknown to the writer's queue, in the background; a failure is logged, never passed
/// on, because the answer that found the crop unknown is still right.
pub fn forward(member: &Arc<Member>, meta: UnknownMeta, crop: UnknownCrop) {
    let member = member.clone();
    member.runtime.clone().spawn(async move {
        let sent = async {
            let payload = encode(&(meta, crop))?;
            open_stream(&member).await?;
            member
                .nats
                .jetstream
                .publish(subject(&member), payload.into())
                .await
                .map_err(|e| nats_error("cannot forward an unknown", e))?
                .await
                .map_err(|e| nats_error("cannot forward an unknown", e))?;
            Ok::<_, crate::error::Error>(())
        };
        if let Err(e) = sent.await {
            tracing::warn!(error = %e, "an unknown crop did not reach the writer's queue");
        }
    });
}

/// The writer: takes forwarded unknowns into its queue until the process ends.
pub async fn intake(member: Arc<Member>, queue: UnknownStore, capacity: usize) {
    loop {
        if let Err(e) = take(&member, &queue, capacity).await {
            tracing::warn!(error = %e, "taking forwarded unknowns; retrying");
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

async fn take(member: &Member, queue: &UnknownStore, capacity: usize) -> Result<()> {
    let stream = open_stream(member).await?;
    let consumer = stream
        .get_or_create_consumer(
            "writer",
            consumer::pull::Config {
                durable_name: Some("writer".into()),
                ack_policy: consumer::AckPolicy::Explicit,
                ..Default::default()
            },
        )
        .await
        .map_err(|e| nats_error("cannot read the unknowns stream", e))?;
    let mut messages = consumer
        .messages()
        .await
        .map_err(|e| nats_error("cannot read the unknowns stream", e))?;
    while let Some(message) = messages.next().await {
        let message = message.map_err(|e| nats_error("the unknowns stream broke off", e))?;
        match decode::<(UnknownMeta, UnknownCrop)>(&message.payload) {
            Ok((meta, crop)) => {
                if capacity > 0 {
                    match queue.push(meta, crop, capacity) {
                        Ok(queued) => {
                            let metrics = crate::telemetry::metrics();
                            metrics.add_unknown_evictions(queued.evicted as u64);
                            metrics.set_unknowns_queued(queue.len() as i64);
                        }
                        // Not acknowledged: the stream offers it again.
                        Err(e) => {
                            tracing::warn!(error = %e, "cannot queue a forwarded unknown");
                            continue;
                        }
                    }
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "dropped a forwarded unknown this lore cannot read")
            }
        }
        message
            .ack()
            .await
            .map_err(|e| nats_error("cannot acknowledge a forwarded unknown", e))?;
    }
    Ok(())
}
