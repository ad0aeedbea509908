use super::*;
use lore_learner::{Metric, SoinnConfig};

const DIM: usize = 8;

/// A point near axis `axis`, jittered deterministically by `k`.
fn view(axis: usize, k: usize, spread: f32) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64((axis * 1000 + k) as u64);
    let mut v: Vec<f32> = (0..DIM)
        .map(|_| spread * (rng.random::<f32>() - 0.5))
        .collect();
    v[axis] += 1.0;
    v
}

fn live() -> Soinn {
    let cfg = SoinnConfig {
        metric: Metric::Cosine,
        ..SoinnConfig::default()
    };
    let mut net = Soinn::new(DIM, cfg).unwrap();
    for k in 0..20 {
        net.learn(&view(0, k, 0.6), &Label::instance("cup", "a"))
            .unwrap();
        net.learn(&view(1, k, 0.6), &Label::instance("box", "a"))
            .unwrap();
    }
    net
}

/// A new cup between the known cup and box, with a third direction of its own: some views look like a box.
fn views(n: usize) -> Vec<Vec<f32>> {
    (0..n)
        .map(|k| {
            let mut v = view(2, k + 100, 1.2);
            v[0] += 0.6;
            v[1] += 0.3 * ((k % 5) as f32);
            v
        })
        .collect()
}

/// Offers views one at a time, as a robot does, until the session says to stop or they run out.
fn run(policy: TeachPolicy, seed: u64, live: &Soinn, n: usize) -> TeachSession {
    let mut s = TeachSession::new(Label::instance("cup", "b"), policy, seed).unwrap();
    let probe = (0..10)
        .map(|k| (view(1, k, 0.6), Label::instance("box", "a")))
        .collect();
    s.set_probe(probe).unwrap();
    for v in views(n) {
        s.offer(vec![(v, None)], live).unwrap();
        if !s.capture_more() {
            break;
        }
    }
    s
}

#[test]
fn sessions_are_deterministic_given_a_seed() {
    let net = live();
    for selection in [Selection::Random, Selection::HardestFirst] {
        let policy = TeachPolicy {
            selection,
            ..TeachPolicy::default()
        };
        let a = run(policy.clone(), 7, &net, 30);
        let b = run(policy, 7, &net, 30);
        assert_eq!(a.selected(), b.selected());
        assert_eq!(a.curve(), b.curve());
    }
}

#[test]
fn each_arrival_is_tested_before_it_is_learned() {
    let net = live();
    let mut s = TeachSession::new(Label::instance("cup", "b"), TeachPolicy::default(), 1).unwrap();
    assert_eq!(s.state(), SessionState::Capturing);
    assert!(s.capture_more());
    let first = views(1).remove(0);
    s.offer(vec![(first, None)], &net).unwrap();
    let p = &s.curve()[0];
    // The label is new, so its first view cannot be recognised as it: it is learned.
    assert!(!p.recognised && p.arrival_margin < 0.0);
    assert_eq!((p.captured, p.selected), (1, 1));
    assert!(s.capture_more(), "one view says nothing about the next");
    // The answer reflects the state after the view was processed.
    let r = s.report();
    assert_eq!(
        (r.captured, r.selected, r.state),
        (1, 1, SessionState::Training)
    );
}

#[test]
fn stops_once_arrivals_are_recognised_and_keeps_only_learned_views() {
    let net = live();
    let policy = TeachPolicy::default();
    let s = run(policy.clone(), 3, &net, 60);
    assert_eq!(s.state(), SessionState::Plateaued);
    assert_eq!(s.stop_reason(), Some(TeachingStop::Plateau));
    let curve = s.curve();
    assert!(curve.len() < 60, "stopped before the views ran out");
    let tail = &curve[curve.len() - policy.patience..];
    assert!(
        tail.iter().all(|p| p.recognised),
        "the last arrivals were recognised"
    );
    assert!(s.selected().len() < s.captured());
    assert!(!s.capture_more());
}

#[test]
fn an_unrecognised_view_reopens_a_plateaued_session() {
    let net = live();
    let mut s = run(TeachPolicy::default(), 3, &net, 60);
    assert_eq!(s.state(), SessionState::Plateaued);
    let learned = s.selected().len();
    // A view of the box-like side nobody captured yet.
    let mut odd = view(1, 999, 0.1);
    odd[0] += 0.2;
    s.offer(vec![(odd, None)], &net).unwrap();
    assert_eq!(s.state(), SessionState::Training);
    assert!(s.capture_more());
    assert_eq!(s.selected().len(), learned + 1);
}

#[test]
fn commit_reproduces_the_private_network() {
    let net = live();
    for replay_passes in [0, 2] {
        let policy = TeachPolicy {
            replay_passes,
            ..TeachPolicy::default()
        };
        let mut s = run(policy, 3, &net, 30);
        let private = s.network().unwrap().snapshot();
        let selected = s.selected().to_vec();
        let plan = s.commit().unwrap();
        assert_eq!(plan.captured_indices, selected);
        assert_eq!(
            plan.learn_order.len(),
            selected.len() + replay_passes * selected.len() * (selected.len() + 1) / 2
        );
        let mut committed = net.clone();
        plan.apply(&mut committed).unwrap();
        assert_eq!(committed.snapshot(), private);
        assert_eq!(s.state(), SessionState::Committed);
        assert!(s.network().is_none());
        assert!(s
            .offer(views(1).into_iter().map(|v| (v, None)).collect(), &net)
            .is_err());
        assert!(s.commit().is_err());
    }
}

#[test]
fn the_live_network_never_sees_a_half_taught_label() {
    let net = live();
    let before = net.snapshot();
    let mut s = TeachSession::new(Label::instance("cup", "b"), TeachPolicy::default(), 1).unwrap();
    s.offer(views(3).into_iter().map(|v| (v, None)).collect(), &net)
        .unwrap();
    assert!(s
        .network()
        .unwrap()
        .classes()
        .contains(&Label::instance("cup", "b")));
    assert!(!net.classes().contains(&Label::instance("cup", "b")));
    s.abort().unwrap();
    assert_eq!(net.snapshot(), before);
    assert!(s.offer(vec![(views(1).remove(0), None)], &net).is_err());
}

#[test]
fn max_views_and_the_comparison_rule() {
    let net = live();
    let capped = run(
        TeachPolicy {
            max_views: Some(2),
            margin: 0.9,
            ..TeachPolicy::default()
        },
        1,
        &net,
        30,
    );
    assert_eq!(capped.selected().len(), 2);
    assert_eq!(capped.stop_reason(), Some(TeachingStop::MaxViews));
    // The comparison rule learns one view per arrival and stops when captured accuracy stops improving,
    // which happens almost at once.
    let paper = run(TeachPolicy::paper(), 1, &net, 30);
    assert_eq!(paper.stop_reason(), Some(TeachingStop::Plateau));
    assert!(paper.captured() <= 1 + TeachPolicy::paper().patience + 1);
}

#[test]
fn viewpoints_give_next_view_advice() {
    let net = live();
    let mut s = TeachSession::new(Label::instance("cup", "b"), TeachPolicy::default(), 1).unwrap();
    assert_eq!(s.report().next_view, None);
    s.offer(
        vec![(views(1).remove(0), Some(Viewpoint::new(0.0, 0.0)))],
        &net,
    )
    .unwrap();
    let next = s
        .report()
        .next_view
        .expect("advice once a viewpoint is known");
    assert!(next.angle_to(&Viewpoint::new(0.0, 0.0)) > 45.0);
}

#[test]
fn bad_views_are_rejected_and_change_nothing() {
    let net = live();
    let mut s = TeachSession::new(Label::instance("cup", "b"), TeachPolicy::default(), 1).unwrap();
    for bad in [vec![0.0; DIM], vec![f32::NAN; DIM], vec![1.0; DIM + 1]] {
        let good = views(1).remove(0);
        assert!(s.offer(vec![(good, None), (bad, None)], &net).is_err());
        assert_eq!(s.captured(), 0, "a batch with a bad view is refused whole");
    }
    assert!(TeachSession::new(Label::category(" "), TeachPolicy::default(), 1).is_err());
}
