//! The frame of the OpenAPI 3.1 description of the HTTP API that `/openapi.json` serves: title, version,
//! tags. Nothing else of it is written by hand: operations come from the handlers' `#[utoipa::path]`
//! attributes as `http::api_routes` registers them, and schemas from the `ToSchema` derives of `http::wire`,
//! the types that cross the wire, so the document follows the code.

use utoipa::OpenApi;

use super::error::ErrorBody;

#[derive(OpenApi)]
#[openapi(
    info(
        title = "lore",
        description = "Lifelong object recognition engine: learns objects incrementally from RGB-D crops. \
            Every failure answers `{\"error\": {\"code\", \"message\"}}` with a stable code."
    ),
    // The failures operations share (`http::responses`) answer this body without registering its schema.
    components(schemas(ErrorBody)),
    tags(
        (name = "service", description = "Health, readiness, metrics and statistics"),
        (name = "recognition", description = "Classify crops, learn examples and corrections"),
        (name = "classes", description = "What the learner knows, and forgetting it"),
        (name = "observation", description = "Multi-view observation sessions"),
        (name = "teaching", description = "Teaching sessions that keep only the views they need"),
        (name = "views", description = "The representative view store"),
        (name = "unknowns", description = "Crops called unknown, waiting for a tutor"),
        (name = "calibration", description = "Confidence calibration on held-out evidence"),
    )
)]
struct Frame;

/// The document without operations: title, version, tags.
pub fn base() -> utoipa::openapi::OpenApi {
    Frame::openapi()
}

#[cfg(test)]
mod tests {
    use serde_json::Value;

    fn document() -> Value {
        serde_json::to_value(crate::api::http::document()).unwrap()
    }

    fn refs<'a>(value: &'a Value, found: &mut Vec<&'a str>) {
        match value {
            Value::Object(map) => {
                for (key, value) in map {
                    match (key.as_str(), value) {
                        ("$ref", Value::String(target)) => found.push(target),
                        _ => refs(value, found),
                    }
                }
            }
            Value::Array(items) => items.iter().for_each(|v| refs(v, found)),
            _ => {}
        }
    }

    #[test]
    fn every_reference_resolves() {
        let document = document();
        let mut found = Vec::new();
        refs(&document, &mut found);
        assert!(!found.is_empty());
        for target in found {
            let pointer = target.strip_prefix('#').unwrap_or(target);
            assert!(document.pointer(pointer).is_some(), "{target} is dangling");
        }
    }

    #[test]
    fn every_operation_is_identified_and_every_failure_has_the_error_body() {
        let document = document();
        let paths = document["paths"].as_object().unwrap();
        for (path, item) in paths {
            for (method, operation) in item.as_object().unwrap() {
                assert!(
                    operation["operationId"].is_string(),
                    "{method} {path} has no operationId"
                );
                let responses = operation["responses"].as_object().unwrap();
                assert!(responses.contains_key("200"), "{method} {path}");
                for (status, response) in responses {
                    if status.starts_with('4') || (status.starts_with('5') && path != "/readyz") {
                        assert_eq!(
                            response["content"]["application/json"]["schema"]["$ref"],
                            "#/components/schemas/Error",
                            "{method} {path} {status}"
                        );
                    }
                }
            }
        }
    }
}
