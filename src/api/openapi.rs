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

fn path_param(name: &str) -> Value {
    json!({"name": name, "in": "path", "required": true, "schema": {"type": "string"}})
}

fn crop_body(schema: &str, form: &str) -> Value {
    json!({
        "required": true,
        "content": {
            "application/json": {"schema": {"$ref": format!("#/components/schemas/{schema}")}},
            "multipart/form-data": {"schema": {"type": "object", "description": form}}
        }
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
            }},
            "/v1/classes/{category}": {"delete": {
                "summary": "Forget a category: its nodes and stored views",
                "operationId": "forgetCategory",
                "parameters": [path_param("category")],
                "responses": {
                    "200": json_response("What was removed", "Forgotten"),
                    "404": error_response("No such category")
                }
            }},
            "/v1/classes/{category}/{instance}": {"delete": {
                "summary": "Forget one instance of a category",
                "operationId": "forgetInstance",
                "parameters": [path_param("category"), path_param("instance")],
                "responses": {
                    "200": json_response("What was removed", "Forgotten"),
                    "404": error_response("No such instance")
                }
            }},
            "/v1/classify": {"post": {
                "summary": "Label one RGB-D crop, or call it unknown",
                "operationId": "classify",
                "requestBody": crop_body("ClassifyRequest", "rgb, depth, mask file parts; optional top_k field"),
                "responses": {
                    "200": json_response("The answer", "Classification"),
                    "400": error_response("Invalid image or request"),
                    "413": error_response("Body or image too large"),
                    "415": error_response("Neither JSON nor multipart"),
                    "429": error_response("Inference queue full")
                }
            }},
            "/v1/examples": {"post": {
                "summary": "Learn labelled crops immediately (bulk import); each is kept as a representative view",
                "operationId": "learnExamples",
                "requestBody": crop_body("ExamplesRequest", "category and optional instance fields; one rgb part per example, each followed by its optional depth and mask parts"),
                "responses": {
                    "200": json_response("One result per example", "LearnResults"),
                    "400": error_response("Invalid image, label or request"),
                    "413": error_response("Too large"),
                    "429": error_response("Overloaded")
                }
            }},
            "/v1/corrections": {"post": {
                "summary": "A crop the robot got wrong, with the right label; learned and counted",
                "operationId": "correct",
                "requestBody": crop_body("CorrectionRequest", "rgb, depth, mask parts; category, instance, predicted_category, predicted_instance fields"),
                "responses": {
                    "200": json_response("Learned", "LearnResult"),
                    "400": error_response("Invalid input")
                }
            }},
            "/v1/observe": {"post": {
                "summary": "Open a multi-view observation session (optional JSON body with a policy)",
                "operationId": "openObservation",
                "responses": {
                    "200": {"description": "Session id and policy", "content": {"application/json": {"schema": {"type": "object"}}}},
                    "400": error_response("Invalid policy"),
                    "429": error_response("Too many sessions")
                }
            }},
            "/v1/observe/{id}/views": {"post": {
                "summary": "Add a view (optionally with its viewpoint) and get the fused belief",
                "operationId": "observeView",
                "parameters": [path_param("id")],
                "requestBody": crop_body("ObserveViewRequest", "rgb, depth, mask parts; azimuth_deg and elevation_deg fields"),
                "responses": {
                    "200": json_response("Fused belief after this view", "Belief"),
                    "400": error_response("Invalid image or viewpoint"),
                    "404": error_response("No such session")
                }
            }},
            "/v1/observe/{id}": {
                "get": {
                    "summary": "The session's current belief",
                    "operationId": "getObservation",
                    "parameters": [path_param("id")],
                    "responses": {"200": json_response("Belief", "Belief"), "404": error_response("No such session")}
                },
                "delete": {
                    "summary": "Close the session; one that ends unsure queues its most informative view (unknown_id)",
                    "operationId": "closeObservation",
                    "parameters": [path_param("id")],
                    "responses": {"200": json_response("Final belief", "Belief"), "404": error_response("No such session")}
                }
            },
            "/v1/unknowns": {"get": {
                "summary": "The unknown queue, newest first: crops the learner called unknown, for a tutor",
                "operationId": "listUnknowns",
                "parameters": [
                    {"name": "limit", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": 500, "default": 50}},
                    {"name": "before", "in": "query", "description": "Only entries older than this id: the previous page's next_cursor", "schema": {"type": "integer"}}
                ],
                "responses": {
                    "200": json_response("One page", "UnknownPage"),
                    "400": error_response("Invalid limit or cursor")
                }
            }},
            "/v1/unknowns/{id}": {
                "get": {
                    "summary": "One queued unknown: when, where from, what the learner answered",
                    "operationId": "getUnknown",
                    "parameters": [path_param("id")],
                    "responses": {"200": json_response("The entry", "Unknown"), "404": error_response("unknown_not_found")}
                },
                "delete": {
                    "summary": "Dismiss a queued unknown without learning it",
                    "operationId": "dismissUnknown",
                    "parameters": [path_param("id")],
                    "responses": {"200": json_response("The dismissed entry", "Unknown"), "404": error_response("unknown_not_found")}
                }
            },
            "/v1/unknowns/{id}/crop": {"get": {
                "summary": "PNG thumbnail of the queued crop",
                "operationId": "getUnknownCrop",
                "parameters": [path_param("id")],
                "responses": {
                    "200": {"description": "PNG", "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}}},
                    "404": error_response("unknown_not_found")
                }
            }},
            "/v1/unknowns/{id}/label": {"post": {
                "summary": "Learn the queued crop under a label (exactly once) and remove it from the queue; counted as a correction",
                "operationId": "labelUnknown",
                "parameters": [path_param("id")],
                "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Label"}}}},
                "responses": {
                    "200": json_response("Learned", "LabelledUnknown"),
                    "400": error_response("Invalid label"),
                    "404": error_response("unknown_not_found")
                }
            }},
            "/v1/teach": {"post": {
                "summary": "Open a teaching session for one label (JSON: label, optional policy and augment)",
                "operationId": "openTeach",
                "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/OpenTeachRequest"}}}},
                "responses": {
                    "200": json_response("The new session", "TeachStatus"),
                    "400": error_response("Invalid label, policy or augmentation"),
                    "429": error_response("Too many sessions")
                }
            }},
            "/v1/teach/{id}": {
                "get": {
                    "summary": "The session's state, curve and whether to capture more",
                    "operationId": "getTeach",
                    "parameters": [path_param("id")],
                    "responses": {"200": json_response("Status", "TeachStatus"), "404": error_response("No such session")}
                },
                "delete": {
                    "summary": "Abort the session: nothing is learned or kept",
                    "operationId": "abortTeach",
                    "parameters": [path_param("id")],
                    "responses": {"200": json_response("Final status", "TeachStatus"), "404": error_response("No such session")}
                }
            },
            "/v1/teach/{id}/views": {"post": {
                "summary": "Offer captured views (one at a time, as the robot captures them); the answer is the state after the session processed them and says whether to capture more and where",
                "operationId": "addTeachViews",
                "parameters": [path_param("id"),
                    {"name": "wait", "in": "query", "description": "false: answer once the views are accepted, before they are processed", "schema": {"type": "boolean", "default": true}}],
                "requestBody": crop_body("TeachViewsRequest", "rgb (each followed by optional depth and mask) parts; optional azimuth_deg and elevation_deg fields, one pair per crop"),
                "responses": {
                    "200": json_response("Status after the views", "TeachStatus"),
                    "400": error_response("Invalid image or viewpoint"),
                    "404": error_response("No such session"),
                    "409": error_response("The session is closed"),
                    "413": error_response("Too many views")
                }
            }},
            "/v1/teach/{id}/commit": {"post": {
                "summary": "Learn the selected views into the live network and keep them (and only them)",
                "operationId": "commitTeach",
                "parameters": [path_param("id")],
                "responses": {
                    "200": json_response("What was stored and discarded", "TeachCommitted"),
                    "404": error_response("No such session"),
                    "409": error_response("The session is closed or still processing")
                }
            }},
            "/v1/classes/{category}/views": {"get": {
                "summary": "Stored views of a category",
                "operationId": "categoryViews",
                "parameters": [path_param("category")],
                "responses": {"200": json_response("The views", "ViewList"), "404": error_response("No such category")}
            }},
            "/v1/classes/{category}/{instance}/views": {"get": {
                "summary": "Stored views of one instance",
                "operationId": "instanceViews",
                "parameters": [path_param("category"), path_param("instance")],
                "responses": {"200": json_response("The views", "ViewList"), "404": error_response("No such instance")}
            }},
            "/v1/views/{id}/thumbnail": {"get": {
                "summary": "PNG thumbnail of a stored view",
                "operationId": "viewThumbnail",
                "parameters": [path_param("id")],
                "responses": {
                    "200": {"description": "PNG", "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}}},
                    "404": error_response("No such view")
                }
            }},
            "/v1/calibration/fit": {"post": {
                "summary": "Fit the softmax temperature on the held-out evidence and apply it (persisted)",
                "operationId": "fitCalibration",
                "responses": {
                    "200": json_response("Previous and new temperature with the calibration at the new one", "CalibrationFit"),
                    "409": error_response("Too little evidence")
                }
            }}
        },
        "components": {"schemas": schemas()}
    })
}

fn schemas() -> Value {
    let mut all = base_schemas();
    for group in [queue_schemas(), teach_schemas()] {
        if let (Some(all), Value::Object(more)) = (all.as_object_mut(), group) {
            all.extend(more);
        }
    }
    all
}

/// Teaching sessions and stored views.
fn teach_schemas() -> Value {
    json!({
        "Viewpoint": {"type": "object", "required": ["azimuth_deg", "elevation_deg"], "properties": {
            "azimuth_deg": {"type": "number"}, "elevation_deg": {"type": "number", "minimum": -90, "maximum": 90}
        }},
        "OpenTeachRequest": {"type": "object", "required": ["label"], "properties": {
            "label": {"$ref": "#/components/schemas/Label"},
            "policy": {"type": "object", "description": "selection, stop, margin, patience, min_views, max_views, per_arrival, replay_passes"},
            "augment": {"type": "object", "description": "copies and the lighting/background ranges"}
        }},
        "TeachViewsRequest": {"type": "object", "required": ["crops"], "properties": {
            "crops": {"type": "array", "items": {"$ref": "#/components/schemas/Crop"}},
            "viewpoints": {"type": "array", "items": {"$ref": "#/components/schemas/Viewpoint"}, "description": "One per crop, or none"}
        }},
        "TeachStatus": {"type": "object", "properties": {
            "id": {"type": "string"},
            "label": {"$ref": "#/components/schemas/Label"},
            "state": {"type": "string", "enum": ["capturing", "training", "plateaued", "committed", "aborted"]},
            "captured": {"type": "integer"}, "selected": {"type": "integer"},
            "capture_more": {"type": "boolean", "description": "False once arrivals stopped teaching the session anything"},
            "stop": {"type": "string", "enum": ["plateau", "max_views"]},
            "streak": {"type": "integer"}, "patience": {"type": "integer"},
            "next_view": {"$ref": "#/components/schemas/Viewpoint"},
            "interference": {"type": "number"}, "probe_accuracy_before": {"type": "number"},
            "curve": {"type": "array", "items": {"type": "object", "properties": {
                "captured": {"type": "integer"}, "selected": {"type": "integer"},
                "arrival_margin": {"type": "number"}, "recognised": {"type": "boolean"},
                "streak": {"type": "integer"}, "accuracy": {"type": "number"}, "covered": {"type": "number"},
                "probe_accuracy": {"type": "number"}, "interference": {"type": "number"}
            }}},
            "policy": {"type": "object"},
            "augment": {"type": "object"}
        }},
        "TeachCommitted": {"type": "object", "properties": {
            "id": {"type": "string"}, "label": {"$ref": "#/components/schemas/Label"},
            "captured": {"type": "integer"}, "stored": {"type": "integer"}, "discarded": {"type": "integer"},
            "augmented": {"type": "integer"},
            "view_ids": {"type": "array", "items": {"type": "integer"}},
            "nodes": {"type": "integer"},
            "report": {"$ref": "#/components/schemas/TeachStatus"}
        }},
        "ViewList": {"type": "object", "properties": {"views": {"type": "array", "items": {"type": "object"}}}}
    })
}

/// The unknown queue and calibration (one `json!` call per group keeps macro recursion bounded).
fn queue_schemas() -> Value {
    json!({
        "Unknown": {"type": "object", "properties": {
            "id": {"type": "integer"}, "created_at": {"type": "integer"}, "last_seen": {"type": "integer"},
            "seen": {"type": "integer"},
            "source": {"type": "object", "properties": {
                "kind": {"type": "string", "enum": ["classify", "observation"]},
                "session": {"type": "string"}, "view": {"type": "integer"}
            }},
            "prediction": {"type": "object", "properties": {
                "category": {"type": "string"}, "instance": {"type": "string"},
                "confidence": {"type": "number"}, "novelty": {"type": "number"},
                "top_k": {"type": "array", "items": {"$ref": "#/components/schemas/Scored"}}
            }},
            "model_id": {"type": "string"}, "bytes": {"type": "integer"},
            "crop": {"type": "string", "description": "Path of the PNG thumbnail"}
        }},
        "UnknownPage": {"type": "object", "properties": {
            "unknowns": {"type": "array", "items": {"$ref": "#/components/schemas/Unknown"}},
            "total": {"type": "integer"}, "capacity": {"type": "integer"},
            "next_cursor": {"type": "integer", "description": "Absent on the last page"}
        }},
        "LabelledUnknown": {"type": "object", "properties": {
            "id": {"type": "integer"},
            "label": {"$ref": "#/components/schemas/Label"},
            "learned": {"$ref": "#/components/schemas/LearnResult"}
        }},
        "ReliabilityBin": {"type": "object", "properties": {
            "lower": {"type": "number"}, "upper": {"type": "number"}, "count": {"type": "integer"},
            "mean_confidence": {"type": "number"}, "accuracy": {"type": "number"}
        }},
        "Calibration": {"type": "object", "properties": {
            "evidence": {"type": "integer"}, "capacity": {"type": "integer"},
            "mistakes": {"type": "integer", "description": "Samples whose most probable label was wrong; fitted_* are absent while 0"},
            "sources": {"type": "object", "properties": {
                "corrections": {"type": "integer"}, "unknowns": {"type": "integer"}, "teaching": {"type": "integer"}
            }},
            "temperature": {"type": "number", "description": "Category softmax temperature answers use now"},
            "temperature_source": {"type": "string", "enum": ["config", "held_out", "fitted"]},
            "ece": {"type": "number"}, "mce": {"type": "number"}, "nll": {"type": "number"},
            "bins": {"type": "array", "items": {"$ref": "#/components/schemas/ReliabilityBin"}},
            "fitted_temperature": {"type": "number"}, "fitted_ece": {"type": "number"},
            "fitted_mce": {"type": "number"}, "fitted_nll": {"type": "number"},
            "fitted_bins": {"type": "array", "items": {"$ref": "#/components/schemas/ReliabilityBin"}},
            "category": {"$ref": "#/components/schemas/AnswerReliability"},
            "instance": {"$ref": "#/components/schemas/AnswerReliability"},
            "held_out": {"type": "object", "description": "The model answers are calibrated with: current, views, samples, and per level temperature, threshold and scales"}
        }},
        "AnswerReliability": {"type": "object", "description": "Reliability of the confidences classify returned for views whose label was learned later", "properties": {
            "answers": {"type": "integer"}, "ece": {"type": "number"}, "mce": {"type": "number"},
            "wrong_above_999": {"type": "integer"},
            "bins": {"type": "array", "items": {"$ref": "#/components/schemas/ReliabilityBin"}}
        }},
        "CalibrationFit": {"type": "object", "properties": {
            "previous_temperature": {"type": "number"}, "temperature": {"type": "number"},
            "evidence": {"type": "integer"},
            "calibration": {"$ref": "#/components/schemas/Calibration"}
        }}
    })
}

fn base_schemas() -> Value {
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
        "Image": {
            "description": "Base64 of a PNG/JPEG file, {encoded: base64}, or raw pixels",
            "oneOf": [
                {"type": "string", "format": "byte"},
                {"type": "object", "required": ["encoded"], "properties": {"encoded": {"type": "string", "format": "byte"}}},
                {"type": "object", "required": ["raw"], "properties": {"raw": {"type": "object",
                    "required": ["width", "height", "channels", "data"],
                    "properties": {
                        "width": {"type": "integer"}, "height": {"type": "integer"},
                        "channels": {"type": "integer"},
                        "data": {"type": "string", "format": "byte", "description": "row-major bytes; depth is little-endian u16"}
                    }}}}
            ]
        },
        "Crop": {"type": "object", "required": ["rgb"], "properties": {
            "rgb": {"$ref": "#/components/schemas/Image"},
            "depth": {"$ref": "#/components/schemas/Image"},
            "mask": {"$ref": "#/components/schemas/Image"}
        }},
        "Label": {"type": "object", "required": ["category"], "properties": {
            "category": {"type": "string"}, "instance": {"type": "string"}
        }},
        "ClassifyRequest": {"type": "object", "required": ["crop"], "properties": {
            "crop": {"$ref": "#/components/schemas/Crop"}, "top_k": {"type": "integer", "minimum": 1, "maximum": 100}
        }},
        "ExamplesRequest": {"type": "object", "required": ["examples"], "properties": {"examples": {
            "type": "array", "items": {"type": "object", "required": ["crop", "label"], "properties": {
                "crop": {"$ref": "#/components/schemas/Crop"}, "label": {"$ref": "#/components/schemas/Label"}
            }}
        }}},
        "CorrectionRequest": {"type": "object", "required": ["crop", "label"], "properties": {
            "crop": {"$ref": "#/components/schemas/Crop"},
            "label": {"$ref": "#/components/schemas/Label"},
            "predicted": {"$ref": "#/components/schemas/Label"}
        }},
        "ObserveViewRequest": {"type": "object", "required": ["crop"], "properties": {
            "crop": {"$ref": "#/components/schemas/Crop"},
            "viewpoint": {"type": "object", "properties": {
                "azimuth_deg": {"type": "number"}, "elevation_deg": {"type": "number"}
            }}
        }},
        "Scored": {"type": "object", "properties": {
            "category": {"type": "string"}, "instance": {"type": "string"}, "confidence": {"type": "number"}
        }},
        "Classification": {"type": "object", "properties": {
            "category": {"type": "string", "description": "The top of top_k; empty while nothing is learned"},
            "instance": {"type": "string"},
            "confidence": {"type": "number", "description": "Probability of category, given a learned category"},
            "instance_confidence": {"type": "number", "description": "Probability of being that instance, new instances taken into account"},
            "unknown": {"type": "boolean", "description": "No learned category"},
            "unknown_score": {"type": "number", "description": "Category novelty: 0 typical of a new instance of a learned category, above 1 unknown"},
            "new_instance": {"type": "boolean", "description": "None of the learned instances"},
            "new_instance_score": {"type": "number", "description": "Instance novelty on the same scale"},
            "compared_on": {"type": "string", "enum": ["rgb", "rgb_depth"]},
            "top_k": {"type": "array", "items": {"$ref": "#/components/schemas/Scored"}},
            "top_k_instances": {"type": "array", "items": {"$ref": "#/components/schemas/Scored"}},
            "steps": {"type": "array", "items": {"type": "string"}},
            "timings": {"type": "object"},
            "unknown_id": {"type": "integer", "description": "Unknown-queue entry of this crop, when it was called unknown"}
        }},
        "LearnResult": {"type": "object", "properties": {
            "outcome": {"type": "string", "enum": ["inserted", "updated", "conflict"]},
            "node_id": {"type": "integer"}, "nodes": {"type": "integer"},
            "view_id": {"type": "integer"}, "new_class": {"type": "boolean"}
        }},
        "LearnResults": {"type": "object", "properties": {"results": {
            "type": "array", "items": {"$ref": "#/components/schemas/LearnResult"}
        }}},
        "Forgotten": {"type": "object", "properties": {
            "nodes_removed": {"type": "integer"}, "views_removed": {"type": "integer"}
        }},
        "Belief": {"type": "object", "properties": {
            "views": {"type": "integer"},
            "categories": {"type": "array", "items": {"type": "array"}},
            "category": {"type": "string"}, "instance": {"type": "string"},
            "confidence": {"type": "number"}, "entropy": {"type": "number"}, "margin": {"type": "number"},
            "unknown": {"type": "boolean"}, "unknown_score": {"type": "number"},
            "new_instance": {"type": "boolean"}, "new_instance_score": {"type": "number"},
            "done": {"type": "boolean"},
            "stop_reason": {"type": "string"},
            "next_view": {"type": "object"}
        }},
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
            "model_id": {"type": "string"},
            "unknowns": {"type": "object", "properties": {
                "queued": {"type": "integer"}, "capacity": {"type": "integer"}
            }},
            "calibration": {"$ref": "#/components/schemas/Calibration"}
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
