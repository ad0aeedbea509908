//! Observation sessions: views fused into one belief, refused views leave the session as it was, and a
//! session that ends unsure (closed or expired before its stopping rule said done) queues its most
//! informative view once.

use lore::engine::unknowns::SourceInfo;
use lore::error::Error;
use lore::observe::{ObservePolicy, Viewpoint};

use crate::support::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn views_of_a_known_object_fuse_into_its_category() {
    let engine = taught().await;
    let policy = ObservePolicy {
        confidence_threshold: 0.9,
        ..ObservePolicy::default()
    };
    let opened = engine.open_observation(Some(policy.clone())).unwrap();
    assert_eq!(opened.policy, policy);
    for (k, view) in [1, 3, 5].into_iter().enumerate() {
        let step = engine
            .observe_view(
                &opened.id,
                &crop("stripes", view),
                Some(Viewpoint::new(30.0 * k as f32, 10.0)),
            )
            .await
            .unwrap();
        assert_eq!(step.view_category, "stripes");
        assert_eq!(step.belief.views, k + 1);
    }
    let belief = engine.observation(&opened.id).unwrap();
    assert_eq!(belief.views, 3);
    assert_eq!(belief.category, "stripes");
    assert!(!belief.unknown);
    assert!(belief.done, "{belief:?}");

    let closed = engine.close_observation(&opened.id).unwrap();
    assert_eq!(closed.belief.category, "stripes");
    assert!(closed.unknown_id.is_none(), "{closed:?}");
    assert_eq!(engine.list_unknowns(None, None).unwrap().total, 0);
    for err in [
        engine.observation(&opened.id).unwrap_err(),
        engine.close_observation(&opened.id).unwrap_err(),
    ] {
        assert!(matches!(err, Error::NotFound(_)), "{err:?}");
    }
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_invalid_policy_opens_no_session() {
    let engine = taught().await;
    for policy in [
        ObservePolicy {
            max_views: 0,
            ..ObservePolicy::default()
        },
        ObservePolicy {
            confidence_threshold: 1.5,
            ..ObservePolicy::default()
        },
        ObservePolicy {
            unknown_weight: 0.0,
            ..ObservePolicy::default()
        },
    ] {
        let err = engine.open_observation(Some(policy)).unwrap_err();
        assert!(matches!(err, Error::InvalidRequest(_)), "{err:?}");
    }
    assert!(engine.observations().is_empty());
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_views_leave_the_session_unchanged() {
    let engine = taught().await;
    let id = engine.open_observation(None).unwrap().id;
    engine
        .observe_view(&id, &crop("ball", 1), None)
        .await
        .unwrap();
    let before = engine.observation(&id).unwrap();

    let err = engine
        .observe_view(&id, &crop("ball", 3), Some(Viewpoint::new(0.0, 120.0)))
        .await
        .unwrap_err();
    assert!(matches!(err, Error::InvalidRequest(_)), "{err:?}");
    let err = engine
        .observe_view(&id, &garbage_crop(), None)
        .await
        .unwrap_err();
    assert!(matches!(err, Error::InvalidImage(_)), "{err:?}");
    let err = engine
        .observe_view("no-such-session", &crop("ball", 3), None)
        .await
        .unwrap_err();
    assert!(matches!(err, Error::NotFound(_)), "{err:?}");

    let after = engine.observation(&id).unwrap();
    assert_eq!(after.views, before.views);
    assert_eq!(after.confidence, before.confidence);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nothing_learned_means_nothing_to_observe() {
    let engine = open();
    let id = engine.open_observation(None).unwrap().id;
    let err = engine
        .observe_view(&id, &crop("ball", 0), None)
        .await
        .unwrap_err();
    assert!(matches!(err, Error::NotFound(_)), "{err:?}");
    assert_eq!(engine.observation(&id).unwrap().views, 0);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn closing_unsure_queues_one_view_of_the_session() {
    let engine = taught().await;
    // A stopping rule three clear views cannot meet, so the session is still unsure when it is closed.
    let policy = ObservePolicy {
        confidence_threshold: 1.0,
        entropy_threshold: 0.0,
        ..ObservePolicy::default()
    };
    let id = engine.open_observation(Some(policy)).unwrap().id;
    for view in [1, 3, 5] {
        engine
            .observe_view(&id, &crop("ball", view), None)
            .await
            .unwrap();
    }
    let closed = engine.close_observation(&id).unwrap();
    assert!(!closed.belief.done, "{closed:?}");
    let unknown_id = closed.unknown_id.expect("an unsure session queues a view");
    let page = engine.list_unknowns(None, None).unwrap();
    assert_eq!(page.total, 1, "one entry per session, not one per view");
    match &engine.unknown(unknown_id).unwrap().source {
        SourceInfo::Observation { session, view } => {
            assert_eq!(session, &id);
            assert!(*view < 3);
        }
        other => panic!("queued from {other:?}"),
    }
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_expired_unsure_session_queues_its_view() {
    let engine = taught_with(|c| c.session_idle_secs = 1).await;
    let id = engine.open_observation(None).unwrap().id;
    engine
        .observe_view(&id, &crop("ball", 1), None)
        .await
        .unwrap();
    tokio::time::sleep(std::time::Duration::from_millis(1100)).await;
    assert_eq!(engine.list_unknowns(None, None).unwrap().total, 0);
    engine.sweep_sessions();
    assert!(engine.observations().is_empty());
    let err = engine.observation(&id).unwrap_err();
    assert!(matches!(err, Error::NotFound(_)), "{err:?}");
    let page = engine.list_unknowns(None, None).unwrap();
    assert_eq!(page.total, 1);
    assert!(matches!(
        &page.unknowns[0].source,
        SourceInfo::Observation { session, .. } if session == &id
    ));
    engine.shutdown().await;
}
