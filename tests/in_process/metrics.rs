//! The speed and outcome families of `/metrics` move with the work done: classify, observe, teach and
//! learn through an engine, then compare two scrapes with what the answers said.
//!
//! Every other test of this binary shares the process-wide registry, so the exact comparison runs in a
//! child process of this test binary that runs only [`isolated_scrape`].

use axum::body::Body;
use axum::http::{Method, Request, StatusCode};
use tower::ServiceExt;

use lore::engine::Engine;

use crate::support::*;

const CHILD: &str = "LORE_METRICS_ISOLATED";

#[test]
fn metrics_move_with_the_work() {
    let exe = std::env::current_exe().expect("the test binary's path");
    let output = std::process::Command::new(exe)
        .args([
            "metrics::isolated_scrape",
            "--exact",
            "--ignored",
            "--test-threads=1",
            "--nocapture",
        ])
        .env(CHILD, "1")
        .output()
        .expect("the test binary runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("1 passed"), "{stdout}\n{stderr}");
}

/// One scrape of `/metrics`, series by name with labels (`name{a="x",b="y"}`) as the exposition spells it.
struct Scrape(String);

impl Scrape {
    async fn of(engine: &Engine) -> Self {
        let app = lore::api::http::router(engine.clone());
        let request = Request::builder()
            .method(Method::GET)
            .uri("/metrics")
            .body(Body::empty())
            .unwrap();
        let response = app.oneshot(request).await.unwrap();
        assert_eq!(response.status(), StatusCode::OK);
        let body = axum::body::to_bytes(response.into_body(), usize::MAX)
            .await
            .unwrap();
        Self(String::from_utf8(body.to_vec()).unwrap())
    }

    fn get(&self, series: &str) -> Option<f64> {
        self.0.lines().find_map(|line| {
            let (name, value) = line.rsplit_once(' ')?;
            (name == series).then(|| value.parse().unwrap())
        })
    }

    fn value(&self, series: &str) -> f64 {
        self.get(series)
            .unwrap_or_else(|| panic!("{series} missing from\n{}", self.0))
    }

    fn has_family(&self, name: &str) -> bool {
        self.0
            .lines()
            .any(|l| l.starts_with(&format!("# TYPE {name} ")))
    }
}

/// How much `series` grew from `before` to `after` (a series absent before counts from zero).
fn moved(before: &Scrape, after: &Scrape, series: &str) -> f64 {
    after.value(series) - before.get(series).unwrap_or(0.0)
}

fn outcome(source: &str, outcome: &str) -> String {
    format!("lore_classify_outcomes_total{{outcome=\"{outcome}\",source=\"{source}\"}}")
}

fn outcome_of(unknown: bool, new_instance: bool) -> &'static str {
    match (unknown, new_instance) {
        (true, _) => "unknown",
        (false, true) => "new_instance",
        (false, false) => "known",
    }
}

const STAGES: [&str; 4] = ["decode", "preprocess", "features", "search"];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "run in its own process by metrics_move_with_the_work"]
async fn isolated_scrape() {
    if std::env::var_os(CHILD).is_none() {
        return;
    }
    let engine = open();
    let before = Scrape::of(&engine).await;
    for family in [
        "lore_stage_duration_seconds",
        "lore_classify_outcomes_total",
        "lore_inference_queue_requests",
        "lore_inference_queue_images",
        "lore_inference_queue_capacity",
        "lore_sessions_open",
    ] {
        assert!(
            before.has_family(family),
            "{family} missing before any request"
        );
    }

    // An empty learner answers unknown.
    let mut said = std::collections::BTreeMap::<(&str, &str), f64>::new();
    let answer = engine.classify(&crop(NOVEL, 0), None).await.unwrap();
    assert!(answer.unknown);
    said.insert(("classify", "unknown"), 1.0);
    let mut perceived = 1;
    let mut searched = 1;

    // Learning: 8 crops perceived, one learner step, flushed.
    let examples = TAUGHT
        .into_iter()
        .flat_map(|c| TAUGHT_VIEWS.map(|view| (crop(c, view), label(c))))
        .collect();
    engine.learn_examples(examples).await.unwrap();
    perceived += 8;

    // Classifying views of taught and untaught objects: the counts must match what the answers said.
    for category in [TAUGHT[0], TAUGHT[1], NOVEL] {
        for view in [1, 3] {
            let answer = engine.classify(&crop(category, view), None).await.unwrap();
            *said
                .entry(("classify", outcome_of(answer.unknown, answer.new_instance)))
                .or_default() += 1.0;
            perceived += 1;
            searched += 1;
        }
    }
    // Observation views are answered too, under their own source.
    let observation = engine.open_observation(None).unwrap().id;
    for (category, view) in [(TAUGHT[0], 5), (NOVEL, 5)] {
        let step = engine
            .observe_view(&observation, &crop(category, view), None)
            .await
            .unwrap();
        *said
            .entry((
                "observation",
                outcome_of(step.view_unknown, step.view_new_instance),
            ))
            .or_default() += 1.0;
        perceived += 1;
        searched += 1;
    }
    // Teaching views are perceived like any crop (the session stays open).
    let teaching = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    engine
        .add_teach_views(
            &teaching,
            vec![(crop(NOVEL, 0), None), (crop(NOVEL, 2), None)],
            true,
        )
        .await
        .unwrap();
    perceived += 2;
    engine.forget(TAUGHT[1], None).await.unwrap();

    let after = Scrape::of(&engine).await;
    for source in ["classify", "observation"] {
        for o in ["known", "new_instance", "unknown"] {
            let expected = said.get(&(source, o)).copied().unwrap_or(0.0);
            assert_eq!(
                moved(&before, &after, &outcome(source, o)),
                expected,
                "{source}/{o}: {said:?}"
            );
        }
    }
    assert_eq!(said.values().sum::<f64>(), 9.0);

    for stage in STAGES {
        let count = format!("lore_stage_duration_seconds_count{{stage=\"{stage}\"}}");
        let expected = if stage == "search" {
            searched
        } else {
            perceived
        };
        assert_eq!(
            moved(&before, &after, &count),
            f64::from(expected),
            "{stage}"
        );
        let sum = format!("lore_stage_duration_seconds_sum{{stage=\"{stage}\"}}");
        assert!(moved(&before, &after, &sum) > 0.0, "{stage} took no time");
    }

    // Every perceived crop is one request of one image (no depth), and augmented teaching copies are
    // requests too, so the inference thread saw at least one request per crop, each waited once, and the
    // batches hold exactly the requests' images.
    let requests = moved(&before, &after, "lore_inference_queue_wait_seconds_count");
    assert!(requests >= f64::from(perceived), "{requests} requests");
    assert_eq!(
        moved(&before, &after, "lore_inference_batch_size_sum"),
        requests
    );
    let calls = moved(&before, &after, "lore_inference_batch_size_count");
    assert!(calls >= 1.0 && calls <= requests, "{calls} calls");
    assert_eq!(
        moved(&before, &after, "lore_inference_duration_seconds_count"),
        calls
    );
    assert!(moved(&before, &after, "lore_inference_duration_seconds_sum") > 0.0);
    assert_eq!(after.value("lore_inference_failures_total"), 0.0);
    assert_eq!(after.value("lore_inference_queue_requests"), 0.0);
    assert_eq!(after.value("lore_inference_queue_images"), 0.0);
    assert_eq!(
        after.value("lore_inference_queue_capacity"),
        engine.perceiver().features.config().queue_capacity as f64
    );

    for (kind, at_least) in [("learn", 1.0), ("forget", 1.0)] {
        let count = format!("lore_learner_step_duration_seconds_count{{kind=\"{kind}\"}}");
        assert!(moved(&before, &after, &count) >= at_least, "{kind}");
    }
    // The learn step and the forget step each flushed the store before answering.
    assert!(moved(&before, &after, "lore_store_flush_duration_seconds_count") >= 2.0);

    for kind in ["teaching", "observation"] {
        assert_eq!(
            after.value(&format!("lore_sessions_open{{kind=\"{kind}\"}}")),
            1.0,
            "{kind}"
        );
    }
    engine.shutdown().await;
}
