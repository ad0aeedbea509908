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
