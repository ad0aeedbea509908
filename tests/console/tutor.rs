//! Ask the tutor: crops of an animal never taught wait in the queue; the tutor labels them in the page (one
//! by typing and Enter, one by a guess then the Label button, a third dismissed from the keyboard) and the
//! robot knows the animal afterwards.

use serde_json::Value;

use crate::common::eth80_views;
use crate::harness::{self, eth80, Browser, Console, MODEL, TUTOR, UI};

/// What the grid must show: a crop queued right after a label, without a reload. A change mark that only
/// counts the queue does not move when one crop leaves and another arrives between two of its checks.
const QUEUED_AFTER_A_LABEL: &str =
    "the card of a crop queued right after a label, without a reload";

#[test]
fn a_tutor_labels_unknowns_and_classify_then_knows_them() {
    if !harness::browser_present() || !harness::eth80_present() {
        return;
    }
    let _one = harness::exclusive();
    let console = Console::start(&[]);
    for (category, instance) in [("cup", "cup1"), ("car", "car1")] {
        let views: Vec<_> = eth80_views(category, instance)
            .into_iter()
            .step_by(4)
            .collect();
        console.learn(category, instance, &views);
    }
    // Two views of a horse, a class never taught: each is unknown and waits for a tutor.
    let queued: Vec<u64> = ["horse1-022-180.jpg", "horse1-068-180.jpg"]
        .iter()
        .map(|file| {
            let answer = console.classify(&eth80("horse", "horse1", file));
            assert_eq!(answer["unknown"], true, "{file}: {answer}");
            answer["unknown_id"].as_u64().unwrap()
        })
        .collect();
    let listed = console.get(TUTOR.1, "/v1/unknowns");
    assert_eq!(listed["total"], 2, "{listed}");

    let browser = Browser::start(&console);
    browser.sign_in(TUTOR, "tutor");
    assert_eq!(
        browser.nav(),
        ["Knowledge", "Ask the tutor", "Teach", "Sessions"],
        "a tutor's pages"
    );
    assert_eq!(
        browser.attr("#page", "data-page").as_deref(),
        Some("tutor"),
        "a tutor starts at Ask the tutor"
    );
    browser.page("tutor");

    // Every queued crop has a card with its picture and what the learner guessed.
    for id in &queued {
        let card = format!("ul#unknown-grid li.unknown[data-id='{id}']");
        browser.wait(&format!("card {id} with its crop"), UI, |b| {
            b.images_loaded(&format!("{card} img")).then_some(())
        });
        assert_eq!(
            browser.attr(&format!("{card} img"), "alt"),
            Some(format!("unknown crop {id}"))
        );
        let guesses = browser.texts(&format!("{card} ol.guesses button.guess"));
        assert!(!guesses.is_empty(), "card {id} shows guesses");
        let entry = console.get(TUTOR.1, &format!("/v1/unknowns/{id}"));
        let top = entry["prediction"]["top_k"][0]["category"]
            .as_str()
            .unwrap();
        assert!(
            guesses[0].starts_with(top),
            "card {id}: first guess {:?} is the top guess {top} of {entry}",
            guesses[0]
        );
        assert!(guesses[0].ends_with('%'), "{guesses:?}");
        assert_eq!(
            browser.attr(&format!("{card} input.label-input"), "aria-label"),
            Some(format!("Label for unknown {id}"))
        );
    }
    assert_eq!(browser.count("ul#unknown-grid li.unknown"), 2);
    let orders = browser.js(
        "return [...document.querySelectorAll('select#unknown-order option')].map(o => o.value);",
        vec![],
    );
    assert_eq!(orders, serde_json::json!(["newest", "informative"]));
    assert!(
        browser
            .text("details summary")
            .is_some_and(|t| t.contains("Keyboard shortcuts")),
        "the shortcuts are listed"
    );
    let known = browser.js(
        "return [...document.querySelectorAll('datalist#known-labels option')].map(o => o.value);",
        vec![],
    );
    for label in ["cup", "car", "cup/cup1", "car/car1"] {
        assert!(
            known.as_array().unwrap().contains(&Value::from(label)),
            "{label} is offered as a known label: {known}"
        );
    }
    browser.screenshot("tutor");
    browser.viewport(820, 1180);
    browser.screenshot("tutor-tablet");
    browser.viewport(1280, 800);

    // The first by typing its label and Enter.
    let first = format!("li.unknown[data-id='{}']", queued[0]);
    browser.type_into(
        &format!("{first} input.label-input"),
        "horse/horse1\u{e007}",
    );
    browser.wait("the labelled card to leave", MODEL, |b| {
        (b.count(&first) == 0).then_some(())
    });
    let status = browser.wait_status(
        &format!("Learned unknown {} as horse/horse1", queued[0]),
        UI,
    );
    assert_eq!(browser.attr("#status", "role").as_deref(), Some("status"));
    assert_eq!(
        browser.attr("#status", "aria-live").as_deref(),
        Some("polite")
    );
    assert!(
        status.contains("inserted") || status.contains("updated"),
        "the status says what was learned: {status}"
    );
    // The other card kept its place.
    let second = format!("li.unknown[data-id='{}']", queued[1]);
    assert_eq!(browser.count(&second), 1);

    // While the tutor is typing, a robot queues another crop: the grid shows it without losing the
    // half-typed label or the focus.
    let input = format!("{second} input.label-input");
    browser.type_into(&input, "hor");
    let pear = console.classify(&eth80("pear", "pear1", "pear1-022-180.jpg"));
    assert_eq!(pear["unknown"], true, "{pear}");
    let pear = pear["unknown_id"].as_u64().unwrap();
    let pear_card = format!("li.unknown[data-id='{pear}']");
    // The label just before took one crop off the queue and this puts one on: the page must still see it.
    browser.wait(QUEUED_AFTER_A_LABEL, UI, |b| {
        (b.count(&pear_card) == 1).then_some(())
    });
    assert_eq!(browser.value(&input), "hor", "the typed text survives");
    assert_eq!(
        browser.js(
            "return document.activeElement === document.querySelector(arguments[0]);",
            vec![serde_json::json!(input)],
        ),
        true,
        "the input keeps the focus"
    );

    // The second: a guess fills the input, the tutor overwrites it and presses Label.
    browser.click(&format!("{second} button.guess"));
    let filled = browser.value(&input);
    let guess = browser.text(&format!("{second} button.guess")).unwrap();
    assert!(
        !filled.is_empty() && guess.starts_with(&filled),
        "the guess {guess:?} fills the input: {filled:?}"
    );
    browser.clear(&input);
    browser.type_into(&input, "horse/horse1");
    browser.click(&format!("{second} button.label-submit"));
    browser.wait("the second card to leave", MODEL, |b| {
        (b.count(&second) == 0).then_some(())
    });
    browser.wait_status(
        &format!("Learned unknown {} as horse/horse1", queued[1]),
        UI,
    );

    // The pear is dismissed from the keyboard: its card focused, then x.
    browser.js(
        "document.querySelector(arguments[0]).focus();",
        vec![serde_json::json!(pear_card)],
    );
    browser.type_into(&pear_card, "x");
    browser.wait("the dismissed card to leave", UI, |b| {
        (b.count(&pear_card) == 0).then_some(())
    });
    browser.wait("the empty queue's note", UI, |b| {
        (b.text("#unknown-empty").as_deref() == Some("Nothing waits for a tutor.")).then_some(())
    });

    browser.assert_no_faults();

    // The API agrees: the queue is empty, the horse is a class, and the robot recognises another view.
    let listed = console.get(TUTOR.1, "/v1/unknowns");
    assert_eq!(listed["total"], 0, "{listed}");
    let stats = console.stats();
    assert_eq!(stats["accuracy"]["unknowns_labelled"], 2, "{stats}");
    assert_eq!(stats["accuracy"]["unknowns_dismissed"], 1, "{stats}");
    assert!(console.class_names().contains(&"horse".to_string()));
    // Answers describe the labels once the held-out model has caught up with them.
    console.settle();
    let answer = console.classify(&eth80("horse", "horse1", "horse1-022-180.jpg"));
    assert_eq!(answer["category"], "horse", "{answer}");
    assert_eq!(
        answer["unknown"], false,
        "a labelled crop is known: {answer}"
    );
    // A view between the two labelled ones is a horse too (still novel enough, after two views, to be
    // worth asking about again: only its category is checked).
    let answer = console.classify(&eth80("horse", "horse1", "horse1-045-180.jpg"));
    assert_eq!(answer["category"], "horse", "{answer}");
}
