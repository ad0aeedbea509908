//! The session registries: bounded in number, per kind, and dropped after their idle time.

use lore::error::Error;

use crate::support::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_kind_of_session_is_bounded_separately() {
    let engine = taught_with(|c| c.max_sessions = 2).await;
    let first = engine.open_observation(None).unwrap().id;
    engine.open_observation(None).unwrap();
    let err = engine.open_observation(None).unwrap_err();
    assert!(matches!(err, Error::Overloaded(_)), "{err:?}");
    assert_eq!(err.code(), "overloaded");

    // Teaching sessions have their own bound.
    let teaching = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    engine.open_teach(label(NOVEL), None, None).unwrap();
    let err = engine.open_teach(label(NOVEL), None, None).unwrap_err();
    assert!(matches!(err, Error::Overloaded(_)), "{err:?}");

    engine.close_observation(&first).unwrap();
    engine.open_observation(None).unwrap();
    engine.abort_teach(&teaching).unwrap();
    engine.open_teach(label(NOVEL), None, None).unwrap();
    assert_eq!(
        (engine.observations().len(), engine.teaching().len()),
        (2, 2)
    );
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_teaching_sessions_expire_without_learning() {
    let engine = taught_with(|c| c.session_idle_secs = 1).await;
    let nodes = engine.stats().unwrap().nodes;
    let id = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    engine
        .add_teach_views(&id, vec![(crop(NOVEL, 0), None)], true)
        .await
        .unwrap();
    tokio::time::sleep(std::time::Duration::from_millis(1100)).await;
    engine.sweep_sessions();
    assert!(engine.teaching().is_empty());
    let err = engine.commit_teach(&id).await.unwrap_err();
    assert!(matches!(err, Error::NotFound(_)), "{err:?}");
    assert_eq!(engine.stats().unwrap().nodes, nodes);
    assert!(engine.list_views(NOVEL, None).is_err());
    engine.shutdown().await;
}

/// Bytes of one generated crop as raw pixels.
const CROP_BYTES: u64 = (SIDE * SIDE * 3) as u64;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn session_memory_counts_what_sessions_hold_and_gets_it_back() {
    let engine = taught().await;
    let memory = engine.session_memory().clone();
    assert_eq!(memory.held(), 0);

    // Teaching: the probe on open, each view's crop and vectors as it is captured, all of it on commit.
    let id = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    let probe = memory.held();
    assert!(probe > 0, "the interference probe is held");
    let mut before = probe;
    for view in 0..3 {
        engine
            .add_teach_views(&id, vec![(crop(NOVEL, view), None)], true)
            .await
            .unwrap();
        assert!(memory.held() >= before + CROP_BYTES, "view {view}");
        before = memory.held();
    }
    assert_eq!(engine.gauges().session_memory_bytes, memory.held());
    assert_eq!(engine.stats().unwrap().sessions.memory_bytes, memory.held());
    engine.commit_teach(&id).await.unwrap();
    assert_eq!(memory.held(), 0);

    // A refused view (it does not decode) holds nothing afterwards.
    let id = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    assert!(engine
        .add_teach_views(&id, vec![(garbage_crop(), None)], true)
        .await
        .is_err());
    assert_eq!(memory.held(), probe);
    engine.abort_teach(&id).unwrap();
    assert_eq!(memory.held(), 0);

    // Observation: the most informative view's crop and vector, and a little per view.
    let id = engine.open_observation(None).unwrap().id;
    assert_eq!(memory.held(), 0);
    engine
        .observe_view(&id, &crop(NOVEL, 0), None)
        .await
        .unwrap();
    let one = memory.held();
    assert!(one >= CROP_BYTES);
    for view in 1..4 {
        engine
            .observe_view(&id, &crop(NOVEL, view), None)
            .await
            .unwrap();
    }
    // One candidate at a time: the views before it gave their crops back.
    assert!(
        memory.held() < one + CROP_BYTES,
        "{} vs {one}",
        memory.held()
    );
    engine.close_observation(&id).unwrap();
    assert_eq!(memory.held(), 0);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn views_beyond_the_session_memory_budget_are_refused_and_change_nothing() {
    // Room for the probes and about three views.
    let engine = taught_with(|c| c.session_memory_bytes = 3 * CROP_BYTES + 20_000).await;
    let memory = engine.session_memory().clone();
    let a = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    let b = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    let opened = memory.held();

    // A request that could never fit: 413, nothing held.
    let many = (0..5).map(|v| (crop(NOVEL, v), None)).collect();
    let err = engine.add_teach_views(&a, many, true).await.unwrap_err();
    assert!(matches!(err, Error::PayloadTooLarge(_)), "{err:?}");
    assert_eq!(memory.held(), opened);

    let mut captured = 0;
    let err = loop {
        match engine
            .add_teach_views(&a, vec![(crop(NOVEL, captured), None)], true)
            .await
        {
            Ok(_) => captured += 1,
            Err(e) => break e,
        }
        assert!(captured < 5, "the budget never filled");
    };
    assert!(captured >= 1);
    assert_eq!(err.code(), "session_memory_exhausted");
    assert!(
        matches!(err, Error::SessionMemoryExhausted { retry_after_secs, .. } if retry_after_secs > 0),
        "{err:?}"
    );
    let full = memory.held();
    assert_eq!(
        engine.teach_status(&a).unwrap().report.captured,
        captured as usize
    );
    // The budget is shared: the other session and observations are refused too, and hold nothing more.
    let err = engine
        .add_teach_views(&b, vec![(crop(NOVEL, 0), None)], true)
        .await
        .unwrap_err();
    assert_eq!(err.code(), "session_memory_exhausted");
    let observation = engine.open_observation(None).unwrap().id;
    let err = engine
        .observe_view(&observation, &crop(NOVEL, 0), None)
        .await
        .unwrap_err();
    assert_eq!(err.code(), "session_memory_exhausted");
    assert_eq!(engine.observation(&observation).unwrap().views, 0);
    assert_eq!(memory.held(), full);

    // Aborting frees the session's share; the other can capture again.
    engine.abort_teach(&a).unwrap();
    assert!(memory.held() < opened);
    engine
        .add_teach_views(&b, vec![(crop(NOVEL, 0), None)], true)
        .await
        .unwrap();
    engine.abort_teach(&b).unwrap();
    engine.close_observation(&observation).unwrap();
    assert_eq!(memory.held(), 0);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn expired_sessions_give_their_memory_back() {
    let engine = taught_with(|c| c.session_idle_secs = 1).await;
    let teaching = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    engine
        .add_teach_views(&teaching, vec![(crop(NOVEL, 0), None)], true)
        .await
        .unwrap();
    let observation = engine.open_observation(None).unwrap().id;
    engine
        .observe_view(&observation, &crop(NOVEL, 1), None)
        .await
        .unwrap();
    assert!(engine.session_memory().held() > 2 * CROP_BYTES);
    tokio::time::sleep(std::time::Duration::from_millis(1100)).await;
    engine.sweep_sessions();
    assert_eq!(engine.session_memory().held(), 0);
    engine.shutdown().await;
}
