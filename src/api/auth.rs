//! Access control on the wire. Each HTTP route and each gRPC method is mapped here to its
//! [`Operation`](crate::access::Operation), whose minimum role is decided in `access` alone; the tests below
//! check that every route of the OpenAPI document and every RPC of the proto has an entry.
//!
//! HTTP: a route layer admits (or refuses) the request before its handler runs and leaves the [`Caller`] in
//! the request's extensions; handlers that act take [`Acting`], the engine acting for that caller. gRPC: each
//! method asks [`acting`] first.

use axum::extract::{FromRequestParts, MatchedPath, Request, State};
use axum::http::request::Parts;
use axum::http::{header, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use super::identity::VerifiedClient;
use crate::access::{Caller, Operation};
use crate::engine::Engine;
use crate::error::Error;

use Operation::*;

/// (method, path template, operation) of every HTTP route.
pub const HTTP_OPERATIONS: &[(&str, &str, Operation)] = &[
    ("GET", "/healthz", Health),
    ("GET", "/readyz", Readiness),
    ("GET", "/openapi.json", ApiDocument),
    ("GET", "/metrics", Metrics),
    ("GET", "/v1/whoami", Identity),
    ("GET", "/v1/events", Watch),
    ("GET", "/v1/stats", Stats),
    ("GET", "/v1/stats/history", Stats),
    ("GET", "/v1/fleet", Stats),
    ("GET", "/v1/knowledge", ListClasses),
    ("GET", "/v1/audit", Audit),
    ("GET", "/v1/classes", ListClasses),
    ("DELETE", "/v1/classes/{category}", Forget),
    ("DELETE", "/v1/classes/{category}/{instance}", Forget),
    ("DELETE", "/v1/classes/{category}/views", Forget),
    ("POST", "/v1/classes:forget", Forget),
    ("POST", "/v1/classify", Classify),
    ("POST", "/v1/frames", Classify),
    ("POST", "/v1/examples", LearnExamples),
    ("POST", "/v1/corrections", Correct),
    ("POST", "/v1/observe", Observe),
    ("GET", "/v1/observe", Observe),
    ("POST", "/v1/observe/{id}/views", Observe),
    ("GET", "/v1/observe/{id}", Observe),
    ("DELETE", "/v1/observe/{id}", Observe),
    ("POST", "/v1/teach", Teach),
    ("GET", "/v1/teach", Teach),
    ("POST", "/v1/teach/{id}/views", Teach),
    ("GET", "/v1/teach/{id}", Teach),
    ("POST", "/v1/teach/{id}/commit", Teach),
    ("DELETE", "/v1/teach/{id}", Teach),
    ("GET", "/v1/classes/{category}/views", ListViews),
    ("GET", "/v1/classes/{category}/{instance}/views", ListViews),
    ("GET", "/v1/views/{id}/thumbnail", ListViews),
    ("GET", "/v1/unknowns", Unknowns),
    ("GET", "/v1/unknowns/{id}", Unknowns),
    ("GET", "/v1/unknowns/{id}/crop", Unknowns),
    ("POST", "/v1/unknowns/{id}/label", Unknowns),
    ("DELETE", "/v1/unknowns/{id}", Unknowns),
    ("POST", "/v1/calibration/fit", FitCalibration),
];

/// (method name, operation) of every method of `lore.v1.Recognition`. The health and reflection services
/// are separate services and stay open.
pub const GRPC_OPERATIONS: &[(&str, Operation)] = &[
    ("GetStats", Stats),
    ("ListClasses", ListClasses),
    ("Classify", Classify),
    ("ClassifyFrame", Classify),
    ("ClassifyFrames", Classify),
    ("LearnExamples", LearnExamples),
    ("Correct", Correct),
    ("Forget", Forget),
    ("OpenObservation", Observe),
    ("AddObservationView", Observe),
    ("GetObservation", Observe),
    ("CloseObservation", Observe),
    ("Observe", Observe),
    ("OpenTeach", Teach),
    ("AddTeachViews", Teach),
    ("GetTeach", Teach),
    ("CommitTeach", Teach),
    ("AbortTeach", Teach),
    ("WatchTeach", Teach),
    ("ListUnknowns", Unknowns),
    ("GetUnknown", Unknowns),
    ("GetUnknownCrop", Unknowns),
    ("LabelUnknown", Unknowns),
    ("DismissUnknown", Unknowns),
    ("FitCalibration", FitCalibration),
];

pub fn http_operation(method: &Method, template: &str) -> Option<Operation> {
    HTTP_OPERATIONS
        .iter()
        .find(|(m, p, _)| *m == method.as_str() && *p == template)
        .map(|(_, _, op)| *op)
}

pub fn grpc_operation(rpc: &str) -> Option<Operation> {
    GRPC_OPERATIONS
        .iter()
        .find(|(name, _)| *name == rpc)
        .map(|(_, op)| *op)
}

/// Refuses to serve without keys on an address others can reach, unless told to. Loopback is the one place
/// where "no keys" still means "only this machine".
pub fn check_binding(config: &crate::config::Config, enforced: bool) -> crate::error::Result<()> {
    if enforced {
        return Ok(());
    }
    let exposed: Vec<String> = [("HTTP", config.http_addr), ("gRPC", config.grpc_addr)]
        .into_iter()
        .filter(|(_, addr)| !addr.ip().is_loopback())
        .map(|(what, addr)| format!("{what} on {addr}"))
        .collect();
    if exposed.is_empty() {
        return Ok(());
    }
    if config.access.allow_unauthenticated {
        tracing::warn!(
            exposed = %exposed.join(", "),
            "SERVING WITHOUT AUTHENTICATION on a non-loopback address (--allow-unauthenticated): anyone who can \
             reach the port may learn, forget and read everything"
        );
        return Ok(());
    }
    Err(Error::Config(format!(
        "refusing to serve {} without API keys: set --api-keys FILE (or LORE_API_KEYS; `lore keys new` makes \
         keys), bind to 127.0.0.1, or pass --allow-unauthenticated to accept the risk",
        exposed.join(" and ")
    )))
}

/// Keeps the accepted keys current: reloads on SIGHUP, and when the keys file changes (looked at every two
/// seconds). Runs until the process ends.
pub async fn watch_keys(engine: Engine) {
    #[cfg(unix)]
    {
        let engine = engine.clone();
        tokio::spawn(async move {
            let kind = tokio::signal::unix::SignalKind::hangup();
            match tokio::signal::unix::signal(kind) {
                Ok(mut hangups) => {
                    while hangups.recv().await.is_some() {
                        let engine = engine.clone();
                        let _ = tokio::task::spawn_blocking(move || {
                            engine.gate().reload_logged("SIGHUP")
                        })
                        .await;
                    }
                }
                Err(e) => {
                    tracing::warn!(error = %e, "cannot listen for SIGHUP; keys reload on file change only")
                }
            }
        });
    }
    let mut tick = tokio::time::interval(std::time::Duration::from_secs(2));
    loop {
        tick.tick().await;
        let engine = engine.clone();
        let _ = tokio::task::spawn_blocking(move || engine.gate().reload_if_changed()).await;
    }
}

/// A route without an entry is refused: forgetting to list a new route closes it rather than opens it.
fn unlisted(what: &str) -> Error {
    Error::Internal(format!("{what} has no entry in the permission table"))
}

/// The route layer: admits the request or answers the refusal.
pub async fn gate(State(engine): State<Engine>, mut request: Request, next: Next) -> Response {
    let template = request
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_owned())
        .unwrap_or_default();
    let Some(operation) = http_operation(request.method(), &template) else {
        return ApiError(unlisted(&format!("{} {template}", request.method()))).into_response();
    };
    let authorization = request
        .headers()
        .get(header::AUTHORIZATION)
        .map(|v| v.to_str().unwrap_or("\u{0}invalid"));
    let subject = request
        .extensions()
        .get::<VerifiedClient>()
        .map(|c| c.subject.as_str());
    match engine.gate().admit(operation, authorization, subject) {
        Ok(caller) => {
            request.extensions_mut().insert(caller);
            next.run(request).await
        }
        Err(e) => ApiError(e).into_response(),
    }
}

/// The engine, acting for the request's caller.
pub struct Acting(pub Engine);

impl FromRequestParts<Engine> for Acting {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, engine: &Engine) -> Result<Self, ApiError> {
        let caller = parts.extensions.get::<Caller>().ok_or_else(|| {
            ApiError(Error::Internal(
                "the route has no access check in front of it".into(),
            ))
        })?;
        Ok(Acting(engine.acting_as(caller)))
    }
}

/// For a gRPC method: the engine acting for the caller, or the refusal.
pub fn acting<T>(engine: &Engine, request: &tonic::Request<T>, rpc: &str) -> Result<Engine, Error> {
    let operation = grpc_operation(rpc).ok_or_else(|| unlisted(rpc))?;
    let authorization = request
        .metadata()
        .get("authorization")
        .map(|v| v.to_str().unwrap_or("\u{0}invalid"));
    let subject = request
        .extensions()
        .get::<VerifiedClient>()
        .map(|c| c.subject.as_str());
    let caller = engine.gate().admit(operation, authorization, subject)?;
    Ok(engine.acting_as(&caller))
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use prost::Message;

    use super::*;

    #[test]
    fn every_documented_route_has_exactly_one_entry_and_every_entry_a_route() {
        let document = super::super::http::document();
        let mut documented = BTreeSet::new();
        for (path, item) in &document.paths.paths {
            for (method, operation) in [
                ("GET", &item.get),
                ("POST", &item.post),
                ("PUT", &item.put),
                ("PATCH", &item.patch),
                ("DELETE", &item.delete),
            ] {
                if operation.is_some() {
                    documented.insert((method.to_string(), path.clone()));
                }
            }
        }
        let listed: BTreeSet<(String, String)> = HTTP_OPERATIONS
            .iter()
            .map(|(m, p, _)| (m.to_string(), p.to_string()))
            .collect();
        assert_eq!(
            listed.len(),
            HTTP_OPERATIONS.len(),
            "a route is listed twice"
        );
        assert_eq!(documented, listed);
    }

    #[test]
    fn every_rpc_of_the_proto_has_exactly_one_entry() {
        let set =
            prost_types::FileDescriptorSet::decode(lore_proto::pb::FILE_DESCRIPTOR_SET).unwrap();
        let rpcs: BTreeSet<String> = set
            .file
            .iter()
            .flat_map(|f| &f.service)
            .filter(|s| s.name() == "Recognition")
            .flat_map(|s| &s.method)
            .map(|m| m.name().to_string())
            .collect();
        assert!(rpcs.len() >= 20, "{rpcs:?}");
        let listed: BTreeSet<String> = GRPC_OPERATIONS.iter().map(|(n, _)| n.to_string()).collect();
        assert_eq!(
            listed.len(),
            GRPC_OPERATIONS.len(),
            "an RPC is listed twice"
        );
        assert_eq!(rpcs, listed);
    }

    #[test]
    fn both_front_ends_use_every_operation_the_same_way() {
        // Every operation but the open ones, the audit listing, stored views and what only the browser console
        // uses (who am I, the event stream) is reachable over both.
        let http: BTreeSet<Operation> = HTTP_OPERATIONS.iter().map(|(_, _, o)| *o).collect();
        let grpc: BTreeSet<Operation> = GRPC_OPERATIONS.iter().map(|(_, o)| *o).collect();
        assert_eq!(http, Operation::ALL.into_iter().collect());
        let http_only: BTreeSet<Operation> = http.difference(&grpc).copied().collect();
        assert_eq!(
            http_only,
            [
                Health,
                Readiness,
                ApiDocument,
                Metrics,
                Audit,
                ListViews,
                Identity,
                Watch
            ]
            .into_iter()
            .collect()
        );
    }

    async fn send(
        router: &axum::Router,
        method: &str,
        path: &str,
        key: Option<&str>,
        subject: Option<&str>,
    ) -> (u16, serde_json::Value) {
        use tower::ServiceExt;
        let mut request = axum::http::Request::builder()
            .method(method)
            .uri(path)
            .header("content-type", "application/json");
        if let Some(key) = key {
            request = request.header("authorization", format!("Bearer {key}"));
        }
        let mut request = request.body(axum::body::Body::from("{}")).unwrap();
        if let Some(subject) = subject {
            request.extensions_mut().insert(VerifiedClient {
                subject: subject.into(),
            });
        }
        let response = router.clone().oneshot(request).await.unwrap();
        let status = response.status().as_u16();
        let body = axum::body::to_bytes(response.into_body(), usize::MAX)
            .await
            .unwrap();
        (status, serde_json::from_slice(&body).unwrap_or_default())
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_robot_sees_only_its_own_sessions_and_a_verified_certificate_is_a_caller() {
        use crate::access::keys::toml_entry;
        use crate::access::Role;
        let dir = tempfile::tempdir().unwrap();
        let keys = dir.path().join("keys.toml");
        std::fs::write(
            &keys,
            format!(
                "{}{}{}[[client]]\nsubject = \"CN=arm-9\"\nrole = \"robot\"\n",
                toml_entry("arm-1", Role::Robot, "k1"),
                toml_entry("arm-2", Role::Robot, "k2"),
                toml_entry("tim", Role::Tutor, "kt"),
            ),
        )
        .unwrap();
        let mut config = crate::config::Config::with_data_dir(&dir.path().join("store"));
        config.access.api_keys = Some(keys);
        let engine =
            Engine::open_with_features(config, lore_features::synthetic_service(16).unwrap())
                .unwrap();
        let router = super::super::http::router(engine.clone());

        let (status, opened) = send(&router, "POST", "/v1/observe", Some("k1"), None).await;
        assert_eq!(status, 200, "{opened}");
        let path = format!("/v1/observe/{}", opened["id"].as_str().unwrap());
        assert_eq!(send(&router, "GET", &path, Some("k2"), None).await.0, 404);
        assert_eq!(
            send(&router, "DELETE", &path, Some("k2"), None).await.0,
            404
        );
        assert_eq!(send(&router, "GET", &path, Some("kt"), None).await.0, 200);
        assert_eq!(send(&router, "GET", &path, Some("k1"), None).await.0, 200);

        // A verified certificate with a listed subject acts under its subject; an unlisted one is refused.
        let (status, _) = send(&router, "POST", "/v1/observe", None, Some("CN=arm-9")).await;
        assert_eq!(status, 200);
        let (status, _) = send(&router, "POST", "/v1/observe", None, Some("CN=other")).await;
        assert_eq!(status, 401);
        let actors: Vec<String> = engine
            .audit(None, None, None)
            .unwrap()
            .into_iter()
            .map(|e| e.actor)
            .collect();
        assert_eq!(actors, ["CN=arm-9", "arm-1"]);

        tokio::task::spawn_blocking(move || engine.shutdown())
            .await
            .unwrap()
            .unwrap();
    }
}
