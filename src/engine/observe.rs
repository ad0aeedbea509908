//! Observation sessions as the service runs them: each posted view is perceived, scored by the live network
//! with calibrated probabilities, and fused with the session's earlier views (`observe::ObservationSession`).

use serde::Serialize;

use super::answer::{Classification, DEFAULT_TOP_K};
use super::perceive::{ms, CropInput};
use super::sessions::{self, Held, SessionMemory};
use super::unknowns::Pending;
use super::Engine;
use crate::error::{Error, Result};
use crate::observe::{
    BeliefReport, Novelty, ObservationSession, ObservePolicy, ViewEvidence, Viewpoint,
};
use crate::store::unknowns::{StoredPrediction, UnknownSource};

/// An open session: the fused belief, and the view a tutor would be asked about if it ends unsure.
pub struct ObservationEntry {
    pub session: ObservationSession,
    /// The actor who opened the session; only they (and tutors, operators) may see it.
    opener: String,
    /// Unix seconds.
    opened_at: u64,
    views: u32,
    candidate: Option<Candidate>,
    /// The session memory the views' bookkeeping takes (the candidate holds its own).
    held: Held,
}

/// One open session as a list shows it.
#[derive(Debug, Clone, Serialize)]
pub struct ObservationListing {
    pub id: String,
    /// The actor who opened it.
    pub opened_by: String,
    /// Unix seconds.
    pub opened_at: u64,
    #[serde(flatten)]
    pub belief: BeliefReport,
}

/// What the fused belief keeps of each view besides the candidate: its top category and viewpoint.
const VIEW_BOOKKEEPING_BYTES: u64 = 64;

/// The most informative view so far: views the learner called unknown first, then the least confident.
struct Candidate {
    informativeness: (bool, f64),
    view: u32,
    crop: CropInput,
    vector: Vec<f32>,
    prediction: StoredPrediction,
    /// The session memory its crop and vector take, given back (dropped) when a more informative view
    /// replaces it.
    _held: Held,
}

impl ObservationEntry {
    fn new(policy: ObservePolicy, memory: &std::sync::Arc<SessionMemory>, opener: &str) -> Self {
        Self {
            session: ObservationSession::new(policy),
            opener: opener.to_owned(),
            opened_at: crate::store::unix_seconds(),
            views: 0,
            candidate: None,
            held: memory.none(),
        }
    }

    /// Whether the session, were it to end now, would end unsure.
    pub fn unsure(&self) -> bool {
        let report = self.session.report();
        report.views > 0 && (!report.done || report.unknown)
    }
}

/// Ends a session: when it ends unsure, its most informative view goes to the unknown queue (once: the
/// candidate is taken). Runs on close and on expiry.
pub fn end_session(
    queue: &super::unknowns::UnknownSink,
    capacity: usize,
    model_id: &str,
    id: &str,
    entry: &mut ObservationEntry,
) -> Option<u64> {
    if !entry.unsure() {
        return None;
    }
    let Candidate {
        view,
        crop,
        vector,
        prediction,
        ..
    } = entry.candidate.take()?;
    let pending = Pending {
        crop,
        vector,
        prediction,
        source: UnknownSource::Observation {
            session: id.to_string(),
            view,
        },
        model_id: model_id.to_string(),
    };
    let queued = super::unknowns::enqueue(queue, capacity, pending)?;
    tracing::info!(session = %id, unknown = queued.id, "observation ended unsure; its most informative view is queued");
    Some(queued.id)
}

#[derive(Debug, Clone, Serialize)]
pub struct ObservationClosed {
    #[serde(flatten)]
    pub belief: BeliefReport,
    /// The unknown-queue entry of the session's most informative view, when it ended unsure.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unknown_id: Option<u64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ObservationOpened {
    pub id: String,
    pub policy: ObservePolicy,
}

#[derive(Debug, Clone, Serialize)]
pub struct ObservationStep {
    pub id: String,
    #[serde(flatten)]
    pub belief: BeliefReport,
    /// The view's own (unfused) best category, and its own two novelty verdicts.
    pub view_category: String,
    pub view_unknown: bool,
    pub view_new_instance: bool,
    pub total_ms: f64,
}

impl Engine {
    pub fn open_observation(&self, policy: Option<ObservePolicy>) -> Result<ObservationOpened> {
        let policy = policy.unwrap_or_default();
        policy.validate().map_err(Error::InvalidRequest)?;
        let id = self.observations().insert(ObservationEntry::new(
            policy.clone(),
            self.session_memory(),
            self.actor(),
        ))?;
        self.audit_after("open_observation", format!("session {id}"));
        Ok(ObservationOpened { id, policy })
    }

    /// The session `id`, when this handle may see it. Another robot's session is as absent as a missing one,
    /// so ids cannot be probed.
    fn own_observation(
        &self,
        id: &str,
    ) -> Result<std::sync::Arc<parking_lot::Mutex<ObservationEntry>>> {
        let session = self.observations().get(id)?;
        let visible = self.may_see(&session.lock().opener);
        if visible {
            Ok(session)
        } else {
            Err(Error::NotFound(format!("no open observation session {id}")))
        }
    }

    /// Adds one view to a session. A refused view (bad image, bad viewpoint) leaves the session as it was.
    pub async fn observe_view(
        &self,
        id: &str,
        crop: &CropInput,
        viewpoint: Option<Viewpoint>,
    ) -> Result<ObservationStep> {
        let started = std::time::Instant::now();
        if let Some(v) = &viewpoint {
            v.validate().map_err(Error::InvalidRequest)?;
        }
        // Fail fast on an unknown (or someone else's) id, or on a view the session memory cannot take, before spending inference
        // on the crop. The view may become the session's candidate, so its crop and vector are reserved; the
        // reservation is given back unless it does.
        self.own_observation(id)?;
        let view_bytes = {
            let dim = self.learner().read().dim();
            sessions::crop_bytes(crop) + sessions::vector_bytes(dim)
        };
        let bookkeeping = self.session_memory().reserve(VIEW_BOOKKEEPING_BYTES)?;
        let reservation = self.session_memory().reserve(view_bytes)?;
        let perceived = self.perceive(crop).await?;
        let t_search = std::time::Instant::now();
        let query = perceived.query(self.compare_with_depth());
        let Some(answer) = self.answer(query)? else {
            return Err(Error::NotFound(
                "nothing has been learned yet, so there is nothing to recognise".into(),
            ));
        };
        super::speed::record_search(ms(t_search));
        crate::telemetry::metrics().count_outcome(
            crate::telemetry::AnswerSource::Observation,
            crate::telemetry::Outcome::of(answer.unknown, answer.new_instance),
        );
        let prediction =
            Classification::from_answer(Some(&answer), DEFAULT_TOP_K).stored_prediction();
        let view_category = answer.category.clone();
        let view_unknown = answer.unknown;
        let view_new_instance = answer.new_instance;
        let evidence = ViewEvidence {
            categories: answer
                .categories_if_known
                .iter()
                .map(|(c, p)| (c.clone(), *p as f32))
                .collect(),
            labels: answer
                .labels
                .iter()
                .map(|(l, p)| (l.clone(), *p as f32))
                .collect(),
            unknown: answer.unknown,
            novelty: Some(Novelty {
                unknown_score: answer.unknown_score,
                new_instance_score: answer.new_instance_score,
                unknown_probability: answer.unknown_probability,
                new_instance_probability: answer.new_instance_probability,
            }),
            viewpoint,
        };
        let session = self.observations().get(id)?;
        let belief = {
            let mut entry = session.lock();
            let informativeness = (view_unknown, 1.0 - prediction.confidence);
            let view = entry.views;
            entry.views += 1;
            entry.held.absorb(bookkeeping);
            if entry
                .candidate
                .as_ref()
                .is_none_or(|c| informativeness > c.informativeness)
            {
                entry.candidate = Some(Candidate {
                    informativeness,
                    view,
                    crop: crop.clone(),
                    vector: perceived.vector,
                    prediction,
                    _held: reservation,
                });
            }
            entry.session.add_view(evidence)
        };
        self.note_session_view();
        Ok(ObservationStep {
            id: id.to_string(),
            belief,
            view_category,
            view_unknown,
            view_new_instance,
            total_ms: ms(started),
        })
    }

    pub fn observation(&self, id: &str) -> Result<BeliefReport> {
        Ok(self.own_observation(id)?.lock().session.report())
    }

    /// The open sessions the caller may see (a robot its own, tutors and operators all), oldest use first.
    pub fn list_observations(&self) -> Vec<ObservationListing> {
        self.observations()
            .list()
            .into_iter()
            .filter_map(|(id, entry)| {
                let guard = entry.lock();
                self.may_see(&guard.opener).then(|| ObservationListing {
                    id,
                    opened_by: guard.opener.clone(),
                    opened_at: guard.opened_at,
                    belief: guard.session.report(),
                })
            })
            .collect()
    }

    /// Closes the session; one that ends unsure leaves its most informative view in the unknown queue.
    pub fn close_observation(&self, id: &str) -> Result<ObservationClosed> {
        self.own_observation(id)?;
        let entry = self.observations().remove(id)?;
        let mut entry = entry.lock();
        self.audit_after("close_observation", format!("session {id}"));
        let unknown_id = end_session(
            &self.unknown_sink(),
            self.config().unknown_capacity,
            self.model_id(),
            id,
            &mut entry,
        );
        Ok(ObservationClosed {
            belief: entry.session.report(),
            unknown_id,
        })
    }
}
