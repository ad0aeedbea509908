//! Teaching sessions: views offered one at a time, commit learns and keeps only the selected ones, abort
//! leaves no trace, and refused input (policy, views, labels) changes nothing.

use lore::error::Error;
use lore::store::views::ViewSource;
use lore::teach::{SessionState, TeachPolicy};
use lore_vision::AugmentOptions;

use crate::support::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_committed_session_keeps_only_the_views_it_selected() {
    let engine = taught().await;
    let nodes_before = engine.stats().unwrap().nodes;
    let opened = engine.open_teach(label(NOVEL), None, None).unwrap();
    assert_eq!(opened.report.state, SessionState::Capturing);
    assert!(opened.report.capture_more);

    let mut status = opened;
    for view in 0..8 {
        status = engine
            .add_teach_views(&status.id, vec![(crop(NOVEL, view), None)], true)
            .await
            .unwrap();
        assert_eq!(status.report.captured, view as usize + 1);
        if !status.report.capture_more {
            break;
        }
    }
    let captured = status.report.captured;
    let selected = status.report.selected;
    assert!((1..=captured).contains(&selected), "{status:?}");
    assert_eq!(
        engine.teach_status(&status.id).unwrap().report.captured,
        captured
    );

    let committed = engine.commit_teach(&status.id).await.unwrap();
    assert_eq!(committed.captured, captured);
    assert_eq!(committed.stored, selected);
    assert_eq!(committed.discarded, captured - selected);
    assert_eq!(committed.augmented, 0);
    assert!(committed.nodes > nodes_before);

    let views = engine.list_views(NOVEL, None).unwrap();
    let mut ids: Vec<u64> = views.iter().map(|v| v.id).collect();
    ids.sort_unstable();
    let mut committed_ids = committed.view_ids.clone();
    committed_ids.sort_unstable();
    assert_eq!(ids, committed_ids);
    assert!(views
        .iter()
        .all(|v| matches!(&v.source, ViewSource::Teach { session, .. } if *session == status.id)));

    let answer = engine.classify(&crop(NOVEL, 1), None).await.unwrap();
    assert_eq!(answer.category, NOVEL, "{answer:?}");

    for err in [
        engine.teach_status(&status.id).unwrap_err(),
        engine.commit_teach(&status.id).await.unwrap_err(),
        engine.abort_teach(&status.id).unwrap_err(),
    ] {
        assert!(matches!(err, Error::NotFound(_)), "{err:?}");
    }
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_aborted_session_leaves_no_trace() {
    let engine = taught().await;
    let before = engine.stats().unwrap();
    let id = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    engine
        .add_teach_views(
            &id,
            vec![(crop(NOVEL, 0), None), (crop(NOVEL, 1), None)],
            true,
        )
        .await
        .unwrap();
    let aborted = engine.abort_teach(&id).unwrap();
    assert_eq!(aborted.report.state, SessionState::Aborted);
    assert_eq!(aborted.report.captured, 2);

    let after = engine.stats().unwrap();
    assert_eq!(after.nodes, before.nodes);
    assert_eq!(after.stored_views, before.stored_views);
    assert_eq!(after.calibration.evidence, before.calibration.evidence);
    assert!(engine.list_views(NOVEL, None).is_err());
    assert!(engine.teaching().is_empty());
    let err = engine
        .add_teach_views(&id, vec![(crop(NOVEL, 2), None)], true)
        .await
        .unwrap_err();
    assert!(matches!(err, Error::NotFound(_)), "{err:?}");
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn invalid_policies_augmentations_and_labels_open_no_session() {
    let engine = taught().await;
    let bad_policies = [
        TeachPolicy {
            patience: 0,
            ..TeachPolicy::default()
        },
        TeachPolicy {
            margin: 1.0,
            ..TeachPolicy::default()
        },
        TeachPolicy {
            min_views: 3,
            max_views: Some(2),
            ..TeachPolicy::default()
        },
    ];
    for policy in bad_policies {
        let err = engine
            .open_teach(label(NOVEL), Some(policy), None)
            .unwrap_err();
        assert!(matches!(err, Error::InvalidRequest(_)), "{err:?}");
    }
    let err = engine
        .open_teach(
            label(NOVEL),
            None,
            Some(AugmentOptions {
                copies: 100,
                ..AugmentOptions::default()
            }),
        )
        .unwrap_err();
    assert!(matches!(err, Error::InvalidRequest(_)), "{err:?}");
    let err = engine.open_teach(label(""), None, None).unwrap_err();
    assert!(matches!(err, Error::InvalidLabel(_)), "{err:?}");
    assert!(engine.teaching().is_empty());
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_views_leave_the_session_unchanged() {
    let engine = taught().await;
    let id = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    engine
        .add_teach_views(&id, vec![(crop(NOVEL, 0), None)], true)
        .await
        .unwrap();

    let err = engine
        .add_teach_views(&id, Vec::new(), true)
        .await
        .unwrap_err();
    assert!(matches!(err, Error::InvalidRequest(_)), "{err:?}");
    // A bad crop after a good one: neither is captured.
    let err = engine
        .add_teach_views(
            &id,
            vec![(crop(NOVEL, 1), None), (garbage_crop(), None)],
            true,
        )
        .await
        .unwrap_err();
    assert!(matches!(err, Error::InvalidImage(_)), "{err:?}");
    let err = engine
        .add_teach_views(
            &id,
            vec![(
                crop(NOVEL, 1),
                Some(lore::observe::Viewpoint::new(f32::NAN, 0.0)),
            )],
            true,
        )
        .await
        .unwrap_err();
    assert!(matches!(err, Error::InvalidRequest(_)), "{err:?}");
    let err = engine
        .add_teach_views("no-such-session", vec![(crop(NOVEL, 1), None)], true)
        .await
        .unwrap_err();
    assert!(matches!(err, Error::NotFound(_)), "{err:?}");

    assert_eq!(engine.teach_status(&id).unwrap().report.captured, 1);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commit_waits_for_views_accepted_without_waiting() {
    let engine = taught().await;
    let id = engine.open_teach(label(NOVEL), None, None).unwrap().id;
    for view in 0..3 {
        engine
            .add_teach_views(&id, vec![(crop(NOVEL, view), None)], false)
            .await
            .unwrap();
    }
    let committed = engine.commit_teach(&id).await.unwrap();
    assert_eq!(committed.captured, 3);
    assert!(committed.stored >= 1);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn augmented_commits_learn_copies_but_store_only_views() {
    let engine = taught().await;
    let augment = AugmentOptions {
        copies: 2,
        ..AugmentOptions::default()
    };
    let id = engine
        .open_teach(label(NOVEL), None, Some(augment.clone()))
        .unwrap()
        .id;
    engine
        .add_teach_views(
            &id,
            vec![(crop(NOVEL, 0), None), (crop(NOVEL, 1), None)],
            true,
        )
        .await
        .unwrap();
    let committed = engine.commit_teach(&id).await.unwrap();
    assert_eq!(committed.augmented, 2 * committed.stored);
    let views = engine.list_views(NOVEL, None).unwrap();
    assert_eq!(views.len(), committed.stored);
    assert!(views.iter().all(
        |v| matches!(&v.source, ViewSource::TeachAugmented { augment: a, .. } if *a == augment)
    ));
    engine.shutdown().await;
}
