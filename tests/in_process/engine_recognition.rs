//! Recognition: classify, learn examples, correct, forget; refused input changes nothing.

use lore::error::Error;

use crate::support::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn learns_and_classifies_generated_views() {
    let engine = open();
    assert!(engine.model_id().starts_with("synthetic-v1"));
    let examples = TAUGHT
        .into_iter()
        .flat_map(|c| TAUGHT_VIEWS.map(|view| (crop(c, view), label(c))))
        .collect();
    let learned = engine.learn_examples(examples).await.unwrap();
    assert_eq!(learned.len(), 8);
    assert!(learned[0].new_class, "{:?}", learned[0]);
    assert!(!learned[1].new_class, "{:?}", learned[1]);
    assert!(learned.iter().all(|l| l.view_id.is_some()));

    for category in TAUGHT {
        for view in [1, 5] {
            let answer = engine.classify(&crop(category, view), None).await.unwrap();
            assert_eq!(answer.category, category, "{answer:?}");
            assert_eq!(answer.top_k[0].category, category);
            assert!(!answer.unknown, "{answer:?}");
            assert!(answer.unknown_id.is_none());
            assert!(answer.confidence > 0.5, "{answer:?}");
        }
    }
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_empty_learner_answers_unknown_with_nothing_ranked() {
    let engine = open();
    let answer = engine.classify(&crop("ball", 0), None).await.unwrap();
    assert!(answer.unknown);
    assert!(answer.category.is_empty());
    assert!(answer.top_k.is_empty());
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn top_k_limits_the_ranking_and_bad_values_are_refused() {
    let engine = taught().await;
    let one = engine.classify(&crop("ball", 1), Some(1)).await.unwrap();
    assert_eq!(one.top_k.len(), 1);
    let before = engine.stats().unwrap().accuracy.classifications;
    for bad in [0, 10_000] {
        let err = engine
            .classify(&crop("ball", 1), Some(bad))
            .await
            .unwrap_err();
        assert!(matches!(err, Error::InvalidRequest(_)), "{err:?}");
        assert_eq!(err.code(), "invalid_request");
    }
    assert_eq!(engine.stats().unwrap().accuracy.classifications, before);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_undecodable_image_is_invalid_and_queues_nothing() {
    let engine = taught().await;
    let err = engine.classify(&garbage_crop(), None).await.unwrap_err();
    assert!(matches!(err, Error::InvalidImage(_)), "{err:?}");
    assert_eq!(engine.list_unknowns(None, None).unwrap().total, 0);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_examples_learn_nothing() {
    let engine = open_with(|c| c.max_examples_per_request = 3);
    let err = engine.learn_examples(Vec::new()).await.unwrap_err();
    assert!(matches!(err, Error::InvalidRequest(_)), "{err:?}");

    let four = (0..4).map(|v| (crop("ball", v), label("ball"))).collect();
    let err = engine.learn_examples(four).await.unwrap_err();
    assert!(matches!(err, Error::PayloadTooLarge(_)), "{err:?}");

    for bad in [label(""), instance_label("ball", "")] {
        let err = engine
            .learn_examples(vec![
                (crop("ball", 0), label("ball")),
                (crop("ball", 1), bad),
            ])
            .await
            .unwrap_err();
        assert!(matches!(err, Error::InvalidLabel(_)), "{err:?}");
    }

    // A bad crop after a good one: the good one is not learned either.
    let err = engine
        .learn_examples(vec![
            (crop("ball", 0), label("ball")),
            (garbage_crop(), label("ball")),
        ])
        .await
        .unwrap_err();
    assert!(matches!(err, Error::InvalidImage(_)), "{err:?}");

    let stats = engine.stats().unwrap();
    assert_eq!((stats.nodes, stats.stored_views, stats.classes), (0, 0, 0));
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_correction_is_learned_and_counted_against_the_prediction() {
    let engine = taught().await;
    let views_before = engine.stats().unwrap().stored_views;
    let learned = engine
        .correct(crop("checker", 0), label("checker"), Some(label("ball")))
        .await
        .unwrap();
    assert!(learned.new_class);
    assert!(learned.view_id.is_some());

    let stats = engine.stats().unwrap();
    assert_eq!(stats.stored_views, views_before + 1);
    assert_eq!(stats.accuracy.corrections, 1);
    assert_eq!(stats.accuracy.corrected_to.get("checker"), Some(&1));
    assert_eq!(stats.accuracy.mistaken_for.get("ball"), Some(&1));
    let answer = engine.classify(&crop("checker", 1), None).await.unwrap();
    assert_eq!(answer.category, "checker", "{answer:?}");
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_correction_changes_nothing() {
    let engine = taught().await;
    let before = engine.stats().unwrap();
    let err = engine
        .correct(crop("ball", 1), label(""), Some(label("stripes")))
        .await
        .unwrap_err();
    assert!(matches!(err, Error::InvalidLabel(_)), "{err:?}");
    let err = engine
        .correct(garbage_crop(), label("ball"), None)
        .await
        .unwrap_err();
    assert!(matches!(err, Error::InvalidImage(_)), "{err:?}");
    let after = engine.stats().unwrap();
    assert_eq!(after.nodes, before.nodes);
    assert_eq!(after.stored_views, before.stored_views);
    assert_eq!(after.accuracy.corrections, 0);
    assert_eq!(engine.calibration().evidence, before.calibration.evidence);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forgetting_a_class_removes_its_nodes_and_views() {
    let engine = taught().await;
    let forgotten = engine.forget("ball", None).await.unwrap();
    assert!(forgotten.nodes_removed > 0);
    assert_eq!(forgotten.views_removed, TAUGHT_VIEWS.len());

    let classes: Vec<String> = engine
        .classes()
        .unwrap()
        .into_iter()
        .map(|c| c.category)
        .collect();
    assert_eq!(classes, ["stripes"]);
    assert_eq!(
        engine.list_views("ball", None).unwrap_err().code(),
        "not_found"
    );
    let answer = engine.classify(&crop("ball", 1), None).await.unwrap();
    assert_ne!(answer.category, "ball");

    let err = engine.forget("ball", None).await.unwrap_err();
    assert!(matches!(err, Error::NotFound(_)), "{err:?}");
    let err = engine.forget("", None).await.unwrap_err();
    assert!(matches!(err, Error::InvalidLabel(_)), "{err:?}");
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forgetting_an_instance_keeps_the_rest_of_its_category() {
    let engine = open();
    let examples = [("red", "ball"), ("green", "stripes")]
        .into_iter()
        .flat_map(|(instance, pattern)| {
            TAUGHT_VIEWS.map(|v| (crop(pattern, v), instance_label("toy", instance)))
        })
        .collect();
    engine.learn_examples(examples).await.unwrap();
    let classes = engine.classes().unwrap();
    assert_eq!(classes.len(), 1);
    assert_eq!(classes[0].instances.len(), 2, "{classes:?}");

    let forgotten = engine.forget("toy", Some("red")).await.unwrap();
    assert_eq!(forgotten.views_removed, TAUGHT_VIEWS.len());
    let classes = engine.classes().unwrap();
    assert_eq!(classes[0].instances.len(), 1, "{classes:?}");
    assert_eq!(classes[0].instances[0].instance, "green");
    assert_eq!(engine.list_views("toy", Some("green")).unwrap().len(), 4);
    let err = engine.forget("toy", Some("red")).await.unwrap_err();
    assert!(matches!(err, Error::NotFound(_)), "{err:?}");
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn what_was_learned_survives_a_restart() {
    let engine = taught().await;
    let nodes = engine.stats().unwrap().nodes;
    let dir = engine.shutdown().await;

    let engine = wrap(reopen(&dir, |_| {}), dir);
    let stats = engine.stats().unwrap();
    assert_eq!(stats.nodes, nodes);
    assert_eq!(stats.stored_views, 8);
    let answer = engine.classify(&crop("stripes", 3), None).await.unwrap();
    assert_eq!(answer.category, "stripes", "{answer:?}");
    engine.shutdown().await;
}
