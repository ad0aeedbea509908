//! The OpenAPI 3 description of the HTTP API, served at `/openapi.json`.

use serde_json::{json, Value};

fn error_response(description: &str) -> Value {
    json!({
        "description": description,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}
    })
}

fn json_response(description: &str, schema: &str) -> Value {
    json!({
        "description": description,
        "content": {"application/json": {"schema": {"$ref": format!("#/components/schemas/{schema}")}}}
    })
}

pub fn document() -> Value {
    json!({
        "openapi": "3.0.3",
        "info": {
            "title": "lore",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Lifelong object recognition engine: learns objects incrementally from RGB-D crops."
        },
        "paths": {
            "/healthz": {"get": {
                "summary": "Process liveness",
                "operationId": "healthz",
                "responses": {"200": json_response("The process is alive", "Health")}
            }},
            "/readyz": {"get": {
                "summary": "Readiness: store open and feature model loaded",
                "operationId": "readyz",
                "responses": {
                    "200": json_response("Ready to serve", "Readiness"),
                    "503": json_response("Not ready yet", "Readiness")
                }
            }},
            "/metrics": {"get": {
                "summary": "Prometheus metrics",
                "operationId": "metrics",
                "responses": {"200": {"description": "Prometheus text exposition",
                    "content": {"text/plain": {"schema": {"type": "string"}}}}}
            }},
            "/v1/stats": {"get": {
                "summary": "Storage and learner statistics",
                "operationId": "getStats",
                "responses": {
                    "200": json_response("Current figures", "Stats"),
                    "500": error_response("Storage failure")
                }
            }},
            "/v1/classes": {"get": {
                "summary": "Known classes with node counts",
                "operationId": "listClasses",
                "responses": {
                    "200": json_response("Known classes", "ClassList"),
                    "500": error_response("Storage failure")
                }
            }}
        },
        "components": {"schemas": schemas()}
    })
}

fn schemas() -> Value {
    json!({
        "Error": {
            "type": "object",
            "required": ["error"],
            "properties": {"error": {
                "type": "object",
                "required": ["code", "message"],
                "properties": {
                    "code": {"type": "string", "description": "Stable machine-readable code, e.g. invalid_image, not_found, overloaded"},
                    "message": {"type": "string"}
                }
            }}
        },
        "Health": {"type": "object", "properties": {"status": {"type": "string"}}},
        "Readiness": {"type": "object", "properties": {
            "status": {"type": "string", "enum": ["ready", "not_ready"]},
            "reason": {"type": "string"}
        }},
        "Stats": {"type": "object", "properties": {
            "classes": {"type": "integer"},
            "nodes": {"type": "integer"},
            "edges": {"type": "integer"},
            "stored_views": {"type": "integer"},
            "bytes_on_disk": {"type": "integer"},
            "schema_version": {"type": "integer"},
            "uptime_seconds": {"type": "number"},
            "model_id": {"type": "string"}
        }},
        "ClassList": {"type": "object", "properties": {"classes": {
            "type": "array",
            "items": {"type": "object", "properties": {
                "category": {"type": "string"},
                "nodes": {"type": "integer"},
                "instances": {"type": "array", "items": {"type": "object", "properties": {
                    "instance": {"type": "string"},
                    "nodes": {"type": "integer"}
                }}}
            }}
        }}}
    })
}
