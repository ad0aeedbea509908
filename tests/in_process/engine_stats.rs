//! Stats, the class list and the view store: what they report after learning, and lookups of things
//! that do not exist.

use lore::error::Error;
use lore::store::views::ViewSource;

use crate::support::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stats_and_classes_follow_what_was_learned() {
    let engine = open();
    let empty = engine.stats().unwrap();
    assert_eq!((empty.classes, empty.nodes, empty.stored_views), (0, 0, 0));
    assert_eq!(empty.model_id, engine.model_id());
    assert!(engine.classes().unwrap().is_empty());

    let examples = TAUGHT_VIEWS
        .into_iter()
        .map(|v| (crop("ball", v), instance_label("ball", "red")))
        .chain(TAUGHT_VIEWS.map(|v| (crop("stripes", v), label("stripes"))))
        .collect();
    engine.learn_examples(examples).await.unwrap();
    engine.classify(&crop("ball", 1), None).await.unwrap();

    let stats = engine.stats().unwrap();
    assert_eq!(stats.classes, 2);
    assert_eq!(stats.stored_views, 8);
    assert_eq!(stats.inputs_learned, 8);
    assert!(stats.nodes > 0 && stats.view_bytes > 0);
    assert_eq!(stats.accuracy.classifications, 1);
    let per_class: u64 = stats.per_class.iter().map(|c| c.views).sum();
    assert_eq!(per_class, 8);

    let classes = engine.classes().unwrap();
    let names: Vec<&str> = classes.iter().map(|c| c.category.as_str()).collect();
    assert_eq!(names, ["ball", "stripes"]);
    assert_eq!(classes[0].instances.len(), 1);
    assert_eq!(classes[0].instances[0].instance, "red");
    assert!(classes.iter().all(|c| c.nodes > 0));
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn views_are_listed_by_label_with_thumbnails() {
    let engine = open();
    let examples = TAUGHT_VIEWS
        .into_iter()
        .map(|v| (crop("ball", v), instance_label("ball", "red")))
        .chain([(crop("ball", 1), instance_label("ball", "blue"))])
        .collect();
    engine.learn_examples(examples).await.unwrap();

    let all = engine.list_views("ball", None).unwrap();
    assert_eq!(all.len(), 5);
    assert!(all.iter().all(|v| v.source == ViewSource::Example));
    let red = engine.list_views("ball", Some("red")).unwrap();
    assert_eq!(red.len(), 4);
    assert!(red.iter().all(|v| v.instance.as_deref() == Some("red")));

    let png = engine.view_thumbnail(red[0].id).unwrap();
    let thumbnail = image::load_from_memory_with_format(&png, image::ImageFormat::Png).unwrap();
    assert_eq!(
        (thumbnail.width(), thumbnail.height()),
        (THUMBNAIL_SIDE, THUMBNAIL_SIDE)
    );

    for err in [
        engine.list_views("stripes", None).unwrap_err(),
        engine.list_views("ball", Some("green")).unwrap_err(),
        engine.view_thumbnail(999_999).unwrap_err(),
    ] {
        assert!(matches!(err, Error::NotFound(_)), "{err:?}");
    }
    engine.shutdown().await;
}
