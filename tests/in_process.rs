//! The library in one process on the synthetic feature backend: no model files, no shared data, and
//! milliseconds per test, so the layers above the features can be tested on every build.

mod engine {
    use lore::config::Config;
    use lore::engine::{CropInput, Engine};
    use lore::features::synthetic_service;
    use lore::soinn::Label;
    use lore::vision::ImageInput;

    const SIDE: u32 = 64;

    /// View `view` of a generated object: `ball` is a red disc on blue, `stripes` green and yellow
    /// bands; each view shifts the pattern and the brightness a little, as a robot's views would.
    fn crop(category: &str, view: u32) -> CropInput {
        let shift = i64::from(view % 4) * 2 - 3;
        let brightness = (view % 3) as u8 * 4;
        let mut data = Vec::with_capacity((SIDE * SIDE * 3) as usize);
        for y in 0..i64::from(SIDE) {
            for x in 0..i64::from(SIDE) {
                let px: [u8; 3] = match category {
                    "ball" => {
                        let (dx, dy) = (x - 32 - shift, y - 32 + shift);
                        if dx * dx + dy * dy < 18 * 18 {
                            [220, 30, 40]
                        } else {
                            [20, 40, 200]
                        }
                    }
                    _ => {
                        if ((y + shift).rem_euclid(16)) < 8 {
                            [30, 180, 50]
                        } else {
                            [230, 220, 40]
                        }
                    }
                };
                data.extend(px.map(|v| v.saturating_add(brightness)));
            }
        }
        CropInput {
            rgb: ImageInput::Raw {
                width: SIDE,
                height: SIDE,
                channels: 3,
                data,
            },
            depth: None,
            mask: None,
        }
    }

    fn label(category: &str) -> Label {
        Label {
            category: category.to_owned(),
            instance: None,
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn learns_and_classifies_generated_views() {
        let dir = tempfile::tempdir().unwrap();
        let config = Config::with_data_dir(dir.path());
        let engine = Engine::open_with_features(config, synthetic_service(64).unwrap()).unwrap();
        assert!(engine.model_id().starts_with("synthetic-v1"));

        let examples = ["ball", "stripes"]
            .into_iter()
            .flat_map(|c| [0, 2, 4, 6].map(|view| (crop(c, view), label(c))))
            .collect();
        let learned = engine.learn_examples(examples).await.unwrap();
        assert_eq!(learned.len(), 8);

        for category in ["ball", "stripes"] {
            let answer = engine.classify(&crop(category, 5), None).await.unwrap();
            assert_eq!(answer.category, category, "{answer:?}");
            assert_eq!(answer.top_k[0].category, category);
            assert!(!answer.unknown, "{answer:?}");
        }

        tokio::task::spawn_blocking(move || engine.shutdown())
            .await
            .unwrap()
            .unwrap();
    }
}
