//! The replica's side: the stream, from the message after the last one applied, into the local learner.
//!
//! An ordered consumer delivers the messages in sequence; any error, or a stream that has moved on while no
//! message arrived, recreates it from the replica's own position, so a NATS restart or a lost connection
//! costs a few seconds of lag and nothing else. Each batch is committed locally with its stream sequence in
//! one transaction, so a replica killed at any point resumes at exactly the next batch.

use std::collections::BTreeMap;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use async_nats::jetstream::consumer::{pull, DeliverPolicy};
use futures::StreamExt;

use super::nats;
use super::publisher::HashMessage;
use super::Member;
use crate::error::Result;
use crate::store::fleet::{decode_record, unix_millis, FleetRecord};
use crate::store::views::{decode, ViewCrops};

/// How often the follower checks the stream's end while no message arrives.
const STALL_CHECK: Duration = Duration::from_secs(2);
/// Hashes this replica computed, kept until the writer's for the same point arrives.
const HASHES_KEPT: usize = 64;

/// What applies a replicated batch to the local learner.
pub trait Replay: Send + Sync + 'static {
    /// Commits and applies `record`, which came at `stream_seq`; the network's hash after it when
    /// `record.hash_after`.
    fn apply(
        &self,
        record: FleetRecord,
        crops: Vec<Option<ViewCrops>>,
        stream_seq: u64,
    ) -> impl Future<Output = Result<Option<String>>> + Send;
}

struct Follower<R> {
    member: Arc<Member>,
    replay: R,
    position: u64,
    stream_last: u64,
    hashes: BTreeMap<u64, String>,
}

/// Follows the stream until the process ends or this replica diverges.
pub async fn run<R: Replay>(member: Arc<Member>, replay: R) {
    let position = member.state.position();
    let mut follower = Follower {
        member,
        replay,
        position,
        stream_last: position,
        hashes: BTreeMap::new(),
    };
    loop {
        if follower.member.state.diverged().is_some() {
            tracing::error!("replica stopped following: it diverged from the writer");
            return;
        }
        if let Err(e) = follower.follow().await {
            tracing::warn!(error = %e, position = follower.position, "following the fleet's stream; retrying");
            follower.member.state.set_unreachable(Some(e.to_string()));
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    }
}

impl<R: Replay> Follower<R> {
    fn report(&self) {
        let last = self.stream_last.max(self.position);
        self.member
            .state
            .set_position(self.position, last, last - self.position);
    }

    /// Refreshes the stream's end; whether it is past this replica's position.
    async fn behind(&mut self) -> Result<bool> {
        let (first, last) = self.member.nats.stream_bounds().await?;
        self.stream_last = last;
        self.member.state.set_unreachable(None);
        if first > self.position + 1 && last > self.position {
            self.member.state.diverge(format!(
                "the stream no longer holds sequence {} (it starts at {first}); restart this replica to \
                 load the writer's checkpoint",
                self.position + 1
            ));
        }
        self.report();
        Ok(last > self.position)
    }

    /// One consumer's life: from the position on, until an error or a stall.
    async fn follow(&mut self) -> Result<()> {
        self.behind().await?;
        let stream = self.member.nats.stream().await?;
        let consumer = stream
            .create_consumer(pull::OrderedConfig {
                filter_subject: self.member.nats.journal_subject.clone(),
                deliver_policy: DeliverPolicy::ByStartSequence {
                    start_sequence: self.position + 1,
                },
                ..Default::default()
            })
            .await
            .map_err(|e| nats::nats_error("cannot follow the journal stream", e))?;
        let mut messages = consumer
            .messages()
            .await
            .map_err(|e| nats::nats_error("cannot follow the journal stream", e))?;
        loop {
            if self.member.state.diverged().is_some() {
                return Ok(());
            }
            let next = tokio::time::timeout(STALL_CHECK, messages.next()).await;
            let message = match next {
                Ok(Some(Ok(message))) => message,
                Ok(Some(Err(e))) => {
                    return Err(nats::nats_error("the journal stream broke off", e))
                }
                Ok(None) => return Err(nats::nats_error("the journal stream ended", "")),
                Err(_) => {
                    let before = self.position;
                    if self.behind().await? && self.position == before {
                        // Messages exist past us but none came: start a fresh consumer.
                        return Ok(());
                    }
                    continue;
                }
            };
            let (seq, pending) = match message.info() {
                Ok(info) => (info.stream_sequence, info.pending),
                Err(e) => {
                    return Err(nats::nats_error(
                        "a journal message without its sequence",
                        e,
                    ))
                }
            };
            if seq <= self.position {
                continue;
            }
            if seq != self.position + 1 {
                // The ordered consumer resets itself on gaps it sees; a gap left means the stream lost them.
                self.member.state.diverge(format!(
                    "the stream skipped from sequence {} to {seq}",
                    self.position
                ));
                return Ok(());
            }
            self.stream_last = seq + pending;
            let kind = message
                .headers
                .as_ref()
                .and_then(|h| h.get(nats::KIND))
                .map(|v| v.as_str().to_string())
                .unwrap_or_default();
            match kind.as_str() {
                nats::KIND_RECORD => self.apply(seq, &message.payload).await?,
                nats::KIND_HASH => self.compare(&message.payload),
                other => tracing::debug!(
                    kind = other,
                    seq,
                    "skipped a stream message of unknown kind"
                ),
            }
            self.position = seq;
            self.report();
        }
    }

    async fn apply(&mut self, seq: u64, payload: &[u8]) -> Result<()> {
        let record = match decode_record(payload) {
            Ok(r) => r,
            Err(e) => {
                self.member.state.diverge(format!(
                    "stream sequence {seq} is not a batch this lore reads: {e}"
                ));
                return Ok(());
            }
        };
        let started = std::time::Instant::now();
        // Fetched side by side: each is a few round trips.
        let fetches = record.views.iter().map(|(id, _)| {
            let nats = &self.member.nats;
            async move {
                match nats.get_object(&nats::view_object(*id)).await? {
                    Some(bytes) => Ok(Some(decode::<ViewCrops>(&bytes)?)),
                    // Forgotten on the writer since; a later batch in the stream removes the view anyway.
                    None => Ok(None),
                }
            }
        });
        let crops = futures::future::join_all(fetches)
            .await
            .into_iter()
            .collect::<Result<Vec<_>>>()?;
        let committed_at = record.committed_at_ms;
        let fetched = started.elapsed();
        let received_lag = unix_millis().saturating_sub(committed_at);
        let applied = self.replay.apply(record, crops, seq).await;
        tracing::debug!(
            seq,
            received_lag_ms = received_lag,
            crops_ms = fetched.as_secs_f64() * 1e3,
            apply_ms = (started.elapsed() - fetched).as_secs_f64() * 1e3,
            "replicated a batch"
        );
        match applied {
            Ok(hash) => {
                if let Some(hash) = hash {
                    self.hashes.insert(seq, hash);
                    while self.hashes.len() > HASHES_KEPT {
                        self.hashes.pop_first();
                    }
                }
                let lag = unix_millis().saturating_sub(committed_at) as f64;
                self.member.state.observe_lag(lag);
                Ok(())
            }
            Err(e) => {
                self.member
                    .state
                    .diverge(format!("cannot apply stream sequence {seq}: {e}"));
                Ok(())
            }
        }
    }

    fn compare(&mut self, payload: &[u8]) {
        let Ok(message) = serde_json::from_slice::<HashMessage>(payload) else {
            return;
        };
        // A replica that started after that point never computed it; nothing to compare.
        let Some(ours) = self.hashes.remove(&message.covers_seq) else {
            return;
        };
        let matched = ours == message.hash;
        if !matched {
            tracing::error!(
                stream_seq = message.covers_seq,
                writer = %message.hash,
                replica = %ours,
                "this replica's network differs from the writer's: it stops following and reports not ready"
            );
        }
        self.member
            .state
            .hash_checked(message.covers_seq, matched, || {
                format!(
                    "network hash after stream sequence {} is {ours}, the writer's is {}",
                    message.covers_seq, message.hash
                )
            });
    }
}
