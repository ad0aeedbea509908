//! The unknown queue: what classify queues, paging, the crop, labelling, dismissing, the bound.
//!
//! A learner that knows nothing calls every crop unknown, which makes queueing deterministic here; the
//! synthetic features separate the generated categories too widely for a novelty threshold to be
//! tested with them.

use lore::engine::unknowns::SourceInfo;
use lore::error::Error;

use crate::support::*;

/// Classifies view `view` of a category the learner does not know; the id it was queued under.
async fn queue_novel(engine: &TestEngine, view: u32) -> u64 {
    let answer = engine.classify(&crop(NOVEL, view), None).await.unwrap();
    assert!(answer.unknown, "{answer:?}");
    answer.unknown_id.expect("an unknown answer is queued")
}

fn png_side(png: &[u8]) -> (u32, u32) {
    let image = image::load_from_memory_with_format(png, image::ImageFormat::Png).unwrap();
    (image.width(), image.height())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn classify_queues_what_it_calls_unknown_once_per_crop() {
    let engine = open();
    let id = queue_novel(&engine, 0).await;
    let again = queue_novel(&engine, 0).await;
    assert_eq!(id, again, "the same crop is one entry");
    let unknown = engine.unknown(id).unwrap();
    assert_eq!(unknown.seen, 2);
    assert!(matches!(unknown.source, SourceInfo::Classify));
    assert_eq!(unknown.model_id, engine.model_id());
    assert!(unknown.bytes > 0);

    let page = engine.list_unknowns(None, None).unwrap();
    assert_eq!(page.total, 1);
    assert_eq!(page.unknowns[0].id, id);
    assert!(page.next_cursor.is_none());

    let (width, height) = png_side(&engine.unknown_crop_png(id).unwrap());
    assert_eq!((width, height), (THUMBNAIL_SIDE, THUMBNAIL_SIDE));
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pages_run_newest_first_without_gaps_or_repeats() {
    let engine = open();
    let mut queued = Vec::new();
    for view in 0..5 {
        queued.push(queue_novel(&engine, view).await);
    }
    let mut seen = Vec::new();
    let mut cursor = None;
    loop {
        let page = engine.list_unknowns(Some(2), cursor).unwrap();
        assert_eq!(page.total, 5);
        assert!(page.unknowns.len() <= 2);
        seen.extend(page.unknowns.iter().map(|u| u.id));
        match page.next_cursor {
            Some(next) => cursor = Some(next),
            None => break,
        }
    }
    queued.reverse();
    assert_eq!(seen, queued);

    for bad in [0, 501] {
        let err = engine.list_unknowns(Some(bad), None).unwrap_err();
        assert!(matches!(err, Error::InvalidRequest(_)), "{err:?}");
    }
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn labelling_learns_the_crop_and_takes_it_off_the_queue() {
    let engine = open();
    let id = queue_novel(&engine, 0).await;
    let others = TAUGHT_VIEWS.map(|v| (crop("stripes", v), label("stripes")));
    engine.learn_examples(others.into()).await.unwrap();

    let err = engine.label_unknown(id, label("")).await.unwrap_err();
    assert!(matches!(err, Error::InvalidLabel(_)), "{err:?}");
    assert!(
        engine.unknown(id).is_ok(),
        "a refused label keeps the entry"
    );

    let labelled = engine.label_unknown(id, label(NOVEL)).await.unwrap();
    assert_eq!(labelled.id, id);
    assert!(labelled.learned.new_class);
    assert_eq!(engine.list_unknowns(None, None).unwrap().total, 0);
    let stats = engine.stats().unwrap();
    assert_eq!(stats.accuracy.unknowns_labelled, 1);
    assert_eq!(stats.accuracy.corrected_to.get(NOVEL), Some(&1));
    let views = engine.list_views(NOVEL, None).unwrap();
    assert_eq!(views.len(), 1);
    assert!(matches!(
        views[0].source,
        lore::store::views::ViewSource::Unknown { id: v } if v == id
    ));

    let answer = engine.classify(&crop(NOVEL, 0), None).await.unwrap();
    assert_eq!(answer.category, NOVEL, "{answer:?}");

    let err = engine.label_unknown(id, label(NOVEL)).await.unwrap_err();
    assert!(matches!(err, Error::UnknownNotFound(_)), "{err:?}");
    assert_eq!(engine.list_views(NOVEL, None).unwrap().len(), 1);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dismissing_drops_the_entry_and_learns_nothing() {
    let engine = open();
    let id = queue_novel(&engine, 0).await;
    let nodes = engine.stats().unwrap().nodes;
    let dismissed = engine.dismiss_unknown(id).unwrap();
    assert_eq!(dismissed.id, id);
    let stats = engine.stats().unwrap();
    assert_eq!(stats.nodes, nodes);
    assert_eq!(stats.accuracy.unknowns_dismissed, 1);
    assert_eq!(stats.unknowns.queued, 0);

    for err in [
        engine.dismiss_unknown(id).unwrap_err(),
        engine.unknown(id).unwrap_err(),
        engine.unknown_crop_png(id).unwrap_err(),
        engine.label_unknown(id, label(NOVEL)).await.unwrap_err(),
    ] {
        assert!(matches!(err, Error::UnknownNotFound(_)), "{err:?}");
        assert_eq!(err.code(), "unknown_not_found");
    }
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_evicts_its_oldest_entry() {
    let engine = open_with(|c| c.unknown_capacity = 2);
    let first = queue_novel(&engine, 0).await;
    let second = queue_novel(&engine, 1).await;
    let third = queue_novel(&engine, 2).await;
    let page = engine.list_unknowns(None, None).unwrap();
    let ids: Vec<u64> = page.unknowns.iter().map(|u| u.id).collect();
    assert_eq!(ids, [third, second]);
    assert_eq!((page.total, page.capacity), (2, 2));
    assert!(matches!(
        engine.unknown(first).unwrap_err(),
        Error::UnknownNotFound(_)
    ));
    assert_eq!(engine.stats().unwrap().accuracy.unknowns_evicted, 1);
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_zero_capacity_disables_the_queue() {
    let engine = open_with(|c| c.unknown_capacity = 0);
    let answer = engine.classify(&crop(NOVEL, 0), None).await.unwrap();
    assert!(answer.unknown);
    assert!(answer.unknown_id.is_none());
    assert_eq!(engine.list_unknowns(None, None).unwrap().total, 0);
    engine.shutdown().await;
}
