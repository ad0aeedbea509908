//! Who may do what. Callers present an API key (or a verified client certificate); the key names an actor and
//! grants a role; every operation of both front-ends has exactly one entry in [`Operation::minimum`], so HTTP and
//! gRPC cannot disagree about who may call it.
//!
//! - `keys`: the keys file and environment keys, stored as SHA-256 digests, looked up in constant time;
//! - `limit`: the per-key token buckets;
//! - `gate`: the reloadable set of keys, the decision for one request, and the refusal counters.

pub mod gate;
pub mod keys;
pub mod limit;

use serde::{Deserialize, Serialize};

pub use gate::{Caller, Gate};

/// The actor name of every call while no keys are configured (loopback-only service).
pub const ANONYMOUS: &str = "anonymous";

/// What a key may do. `Robot < Tutor < Operator` each include the rights of the one before; `Monitor` stands
/// apart: it may only scrape `/metrics` (Prometheus sends a bearer token), so the scraper's key, which sits in
/// a monitoring system's configuration, opens nothing else.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Monitor,
    Robot,
    Tutor,
    Operator,
}

impl Role {
    pub const ALL: [Role; 4] = [Role::Monitor, Role::Robot, Role::Tutor, Role::Operator];

    pub fn name(self) -> &'static str {
        match self {
            Role::Monitor => "monitor",
            Role::Robot => "robot",
            Role::Tutor => "tutor",
            Role::Operator => "operator",
        }
    }

    pub fn parse(text: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == text)
    }

    /// Whether this role may run `operation`.
    pub fn may(self, operation: Operation) -> bool {
        match operation.minimum() {
            Minimum::Public => true,
            Minimum::Scrape => matches!(self, Role::Monitor | Role::Operator),
            Minimum::AnyKey => true,
            Minimum::Role(needed) => self != Role::Monitor && self >= needed,
        }
    }

    /// Whether this role may read sessions other actors opened (tutors supervise robots).
    pub fn sees_all_sessions(self) -> bool {
        self >= Role::Tutor
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Who may run an operation at the least.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Minimum {
    /// No key needed: liveness, readiness, the API document, gRPC health and reflection.
    Public,
    /// The metrics scrape: `monitor` or `operator`.
    Scrape,
    /// Any valid key, a monitor's included: asking who one is.
    AnyKey,
    /// This role or a higher one (never `monitor`).
    Role(Role),
}

impl Minimum {
    /// For refusals: what the caller would need.
    pub fn describe(self) -> String {
        match self {
            Minimum::Public => "nothing".into(),
            Minimum::Scrape => "the monitor or operator role".into(),
            Minimum::AnyKey => "a valid key".into(),
            Minimum::Role(Role::Operator) => "the operator role".into(),
            Minimum::Role(role) => format!("the {role} role or higher"),
        }
    }
}

/// Every operation either front-end serves. The HTTP routes and the gRPC methods map onto these (in
/// `api::auth`), and tests there check that every route and every RPC has its entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Operation {
    Health,
    Readiness,
    ApiDocument,
    Metrics,
    Stats,
    Audit,
    ListClasses,
    Forget,
    Classify,
    LearnExamples,
    Correct,
    Observe,
    Teach,
    ListViews,
    Unknowns,
    FitCalibration,
    /// Who the key belongs to and what it may do (the console asks before it shows any page).
    Identity,
    /// The live change feed the console follows.
    Watch,
}

impl Operation {
    pub const ALL: [Operation; 18] = [
        Operation::Health,
        Operation::Readiness,
        Operation::ApiDocument,
        Operation::Metrics,
        Operation::Stats,
        Operation::Audit,
        Operation::ListClasses,
        Operation::Forget,
        Operation::Classify,
        Operation::LearnExamples,
        Operation::Correct,
        Operation::Observe,
        Operation::Teach,
        Operation::ListViews,
        Operation::Unknowns,
        Operation::FitCalibration,
        Operation::Identity,
        Operation::Watch,
    ];

    /// THE permission table.
    pub fn minimum(self) -> Minimum {
        use Operation::*;
        match self {
            Health | Readiness | ApiDocument => Minimum::Public,
            Metrics => Minimum::Scrape,
            Identity => Minimum::AnyKey,
            Classify | Observe => Minimum::Role(Role::Robot),
            LearnExamples | Correct | Teach | Unknowns | ListClasses | ListViews | Watch => {
                Minimum::Role(Role::Tutor)
            }
            Forget | FitCalibration | Stats | Audit => Minimum::Role(Role::Operator),
        }
    }

    /// A short name for logs, metrics and the audit trail.
    pub fn name(self) -> &'static str {
        use Operation::*;
        match self {
            Health => "health",
            Readiness => "readiness",
            ApiDocument => "api_document",
            Metrics => "metrics",
            Stats => "stats",
            Audit => "audit",
            ListClasses => "list_classes",
            Forget => "forget",
            Classify => "classify",
            LearnExamples => "learn_examples",
            Correct => "correct",
            Observe => "observe",
            Teach => "teach",
            ListViews => "list_views",
            Unknowns => "unknowns",
            FitCalibration => "fit_calibration",
            Identity => "whoami",
            Watch => "events",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_include_the_rights_of_lower_ones_and_monitor_only_scrapes() {
        for operation in Operation::ALL {
            for (lower, higher) in [(Role::Robot, Role::Tutor), (Role::Tutor, Role::Operator)] {
                assert!(
                    !lower.may(operation) || higher.may(operation),
                    "{higher} lacks {operation:?} that {lower} has"
                );
            }
            let monitor = Role::Monitor.may(operation);
            let expected = matches!(
                operation.minimum(),
                Minimum::Public | Minimum::Scrape | Minimum::AnyKey
            );
            assert_eq!(monitor, expected, "{operation:?}");
            assert!(Role::Operator.may(operation), "{operation:?}");
        }
        assert!(Role::Robot.may(Operation::Classify));
        assert!(!Role::Robot.may(Operation::LearnExamples));
        assert!(!Role::Robot.may(Operation::Metrics));
        assert!(!Role::Tutor.may(Operation::Forget));
        assert!(Role::Tutor.may(Operation::Unknowns));
    }

    #[test]
    fn role_names_round_trip() {
        for role in Role::ALL {
            assert_eq!(Role::parse(role.name()), Some(role));
        }
        assert_eq!(Role::parse("admin"), None);
    }
}
