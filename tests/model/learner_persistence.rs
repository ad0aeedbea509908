//! The learner's durability: journal plus checkpoints on a real sled store reproduce the network exactly.

use lore::engine::learner::{LearnItem, Learner};
use lore::store::learner::LearnerStore;
use lore::store::Store;
use lore_learner::{Label, SoinnConfig};
use rand::{Rng, SeedableRng};

const DIM: usize = 24;

/// Clustered unit vectors: `classes` centres, views scattered around each.
fn stream(seed: u64, classes: usize, per_class: usize) -> Vec<(Vec<f32>, Label)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let centres: Vec<Vec<f32>> = (0..classes)
        .map(|_| (0..DIM).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect();
    let mut out = Vec::new();
    for (c, centre) in centres.iter().enumerate() {
        for _ in 0..per_class {
            let mut v: Vec<f32> = centre
                .iter()
                .map(|x| x + rng.random_range(-0.3..0.3))
                .collect();
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
            out.push((
                v,
                Label::instance(format!("cat{}", c % 3), format!("obj{c}")),
            ));
        }
    }
    out
}

fn open(dir: &std::path::Path, checkpoint_every: usize) -> Learner {
    let store = Store::open(dir).unwrap();
    Learner::open(
        LearnerStore::open(&store).unwrap(),
        DIM,
        SoinnConfig::default(),
        checkpoint_every,
        None,
    )
    .unwrap()
}

fn learn_all(runtime: &tokio::runtime::Runtime, learner: &Learner, items: &[(Vec<f32>, Label)]) {
    for chunk in items.chunks(4) {
        let batch = chunk
            .iter()
            .map(|(v, l)| LearnItem {
                vector: v.clone(),
                label: l.clone(),
                view: None,
            })
            .collect();
        runtime.block_on(learner.learn(batch)).unwrap();
    }
}

#[test]
fn learn_restart_learn_equals_learning_without_restart() {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let first = stream(1, 6, 30);
    let second = stream(2, 6, 30);

    let straight_dir = tempfile::tempdir().unwrap();
    let straight = open(straight_dir.path(), 7);
    learn_all(&runtime, &straight, &first);
    learn_all(&runtime, &straight, &second);
    let expected = straight.read().snapshot();

    let restarted_dir = tempfile::tempdir().unwrap();
    {
        let learner = open(restarted_dir.path(), 7);
        learn_all(&runtime, &learner, &first);
        learner.shutdown();
    }
    let learner = open(restarted_dir.path(), 7);
    learn_all(&runtime, &learner, &second);
    assert!(expected.nodes.len() >= 6, "every class has nodes");
    assert_eq!(learner.read().snapshot(), expected);
}

/// Copies a live store directory file by file: what a crash leaves on disk once writes were acknowledged.
fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn acknowledged_learning_survives_a_crash_without_shutdown() {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let items = stream(3, 4, 25);
    let dir = tempfile::tempdir().unwrap();
    let learner = open(dir.path(), 30);
    learn_all(&runtime, &learner, &items);
    let expected = learner.read().snapshot();
    // The copy is taken while the learner still runs: a checkpoint plus journal entries, never a clean stop.
    let crashed = tempfile::tempdir().unwrap();
    copy_dir(dir.path(), crashed.path());
    assert!(
        learner.store().journal_len() > 0,
        "some entries are only in the journal"
    );
    let recovered = open(crashed.path(), 30);
    assert_eq!(recovered.read().snapshot(), expected);
}

#[test]
fn invalid_items_are_refused_and_change_nothing() {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let learner = open(dir.path(), 1000);
    learn_all(&runtime, &learner, &stream(4, 3, 10));
    let before = learner.read().snapshot();
    let journal_before = learner.store().journal_len();

    let good = stream(5, 1, 1).remove(0);
    let cases: Vec<(Vec<f32>, Label, &str)> = vec![
        (vec![0.5; DIM - 1], good.1.clone(), "invalid_vector"),
        (
            {
                let mut v = good.0.clone();
                v[3] = f32::NAN;
                v
            },
            good.1.clone(),
            "invalid_vector",
        ),
        (vec![0.0; DIM], good.1.clone(), "invalid_vector"),
        (good.0.clone(), Label::category(""), "invalid_label"),
        (good.0.clone(), Label::instance("cat", " "), "invalid_label"),
    ];
    for (vector, label, code) in cases {
        // A bad item anywhere in a batch refuses the whole batch.
        let batch = vec![
            LearnItem {
                vector: good.0.clone(),
                label: good.1.clone(),
                view: None,
            },
            LearnItem {
                vector,
                label,
                view: None,
            },
        ];
        let err = runtime.block_on(learner.learn(batch)).unwrap_err();
        assert_eq!(err.code(), code);
    }
    let err = runtime
        .block_on(learner.forget("no-such-class".into(), None))
        .unwrap_err();
    assert_eq!(err.code(), "not_found");
    assert_eq!(learner.read().snapshot(), before);
    assert_eq!(learner.store().journal_len(), journal_before);
}
