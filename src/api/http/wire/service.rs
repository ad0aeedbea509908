//! The service's own answers: liveness, readiness and who the caller is.

use serde::Serialize;
use utoipa::ToSchema;

#[derive(Serialize, ToSchema)]
pub struct Health {
    /// Always `ok`.
    pub status: &'static str,
}

#[derive(Serialize, ToSchema)]
pub struct Readiness {
    /// `ready` or `not_ready`.
    pub status: &'static str,
    /// Why not, while not ready.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub reason: Option<String>,
}

#[derive(Serialize, ToSchema)]
pub struct WhoAmI {
    /// The key's name, the client certificate's subject, or `anonymous` while the service runs without keys.
    pub actor: String,
    #[schema(value_type = String, example = "tutor")]
    pub role: &'static str,
    /// Whether the service checks keys at all (false: every caller acts as an anonymous operator).
    pub authenticated: bool,
    /// Operations this caller may perform (`classify`, `teach`, `forget`, `stats`, ...).
    #[schema(value_type = Vec<String>)]
    pub may: Vec<&'static str>,
}
