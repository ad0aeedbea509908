//! The audit trail as the engine keeps it: every mutation names its actor on its log line and in the store
//! (`store::audit`); operators read it back here.

use std::collections::BTreeMap;

use serde::Serialize;

use super::Engine;
use crate::error::{Error, Result};
use crate::store::audit::{AuditNote, AuditRecord};

/// Most records one listing returns.
pub const MAX_AUDIT_LIMIT: usize = 1000;
pub const DEFAULT_AUDIT_LIMIT: usize = 100;
/// Recent mutations the statistics show.
const STATS_RECENT: usize = 20;

/// One mutation.
#[derive(Debug, Clone, Serialize)]
pub struct AuditEntry {
    /// Increasing with time; pass as `before` for the next page.
    pub id: u64,
    /// Unix seconds.
    pub at: u64,
    /// The key's name (or certificate subject, or `anonymous`), never the key.
    pub actor: String,
    /// `learn_examples`, `correct`, `forget`, `label_unknown`, `dismiss_unknown`, `open_teach`, `commit_teach`,
    /// `abort_teach`, `fit_calibration`, `open_observation`, `close_observation`.
    pub operation: String,
    /// What it acted on.
    pub target: String,
    /// The learner journal sequence number of the mutation's (first) entry, when it wrote one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub journal_seq: Option<u64>,
}

impl From<AuditRecord> for AuditEntry {
    fn from(r: AuditRecord) -> Self {
        AuditEntry {
            id: r.id,
            at: r.at,
            actor: r.actor,
            operation: r.operation,
            target: r.target,
            journal_seq: r.journal_seq,
        }
    }
}

/// Who changed what lately, for `/v1/stats`.
#[derive(Debug, Clone, Serialize, Default)]
pub struct AuditSummary {
    /// The newest mutations, newest first.
    pub recent: Vec<AuditEntry>,
    /// Mutations per actor among the records kept (the newest 10,000).
    pub per_actor: BTreeMap<String, u64>,
}

/// `category` or `category/instance`, for the audit trail.
pub fn label_text(label: &lore_learner::Label) -> String {
    match &label.instance {
        Some(i) => format!("{}/{i}", label.category),
        None => label.category.clone(),
    }
}

impl Engine {
    /// The note a journaled mutation carries into the store, logged with its actor now.
    pub(crate) fn audit_note(&self, operation: &'static str, target: String) -> AuditNote {
        tracing::info!(actor = self.actor(), operation, target = %target, "mutation");
        AuditNote {
            actor: self.actor().to_owned(),
            operation,
            target,
        }
    }

    /// Logs and records a mutation that has no journal entry. The mutation already happened, so a failure to
    /// record it is logged, not returned.
    pub(crate) fn audit_after(&self, operation: &'static str, target: String) {
        let note = self.audit_note(operation, target);
        if let Err(e) = self.learner().store().audit().record(&note) {
            tracing::error!(error = %e, actor = %note.actor, operation, "cannot write the audit record");
        }
    }

    /// Newest first; only `actor`'s when given; only older than `before` when given.
    pub fn audit(
        &self,
        actor: Option<&str>,
        before: Option<u64>,
        limit: Option<usize>,
    ) -> Result<Vec<AuditEntry>> {
        let limit = limit.unwrap_or(DEFAULT_AUDIT_LIMIT);
        if !(1..=MAX_AUDIT_LIMIT).contains(&limit) {
            return Err(Error::InvalidRequest(format!(
                "`limit` must lie in 1..={MAX_AUDIT_LIMIT}"
            )));
        }
        Ok(self
            .learner()
            .store()
            .audit()
            .recent(actor, before, limit)?
            .into_iter()
            .map(AuditEntry::from)
            .collect())
    }

    pub fn audit_summary(&self) -> Result<AuditSummary> {
        let audit = self.learner().store().audit();
        Ok(AuditSummary {
            recent: audit
                .recent(None, None, STATS_RECENT)?
                .into_iter()
                .map(AuditEntry::from)
                .collect(),
            per_actor: audit.per_actor()?,
        })
    }
}
