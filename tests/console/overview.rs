//! Overview: the operator's numbers are the statistics the API reports, the charts are drawn, and the page
//! follows learning as it happens, without a reload.

use serde_json::Value;

use crate::common::eth80_views;
use crate::harness::{self, numbers, Browser, Console, MODEL, OPERATOR, UI};

/// The figure an overview element shows.
fn shown(browser: &Browser, id: &str) -> Option<u64> {
    browser
        .text(&format!("#{id}"))
        .and_then(|t| t.replace([',', ' ', '\u{a0}', '\u{202f}'], "").parse().ok())
}

/// Waits until the overview shows `stats`' classes, labels, nodes and stored views.
fn shows(browser: &Browser, stats: &Value) {
    let want = [
        ("overview-classes", stats["classes"].as_u64()),
        ("overview-labels", stats["labels"].as_u64()),
        ("overview-nodes", stats["nodes"].as_u64()),
        ("overview-views", stats["stored_views"].as_u64()),
    ];
    browser.wait(&format!("the overview to show {want:?}"), UI, |b| {
        want.iter()
            .all(|(id, value)| shown(b, id) == *value)
            .then_some(())
    });
}

#[test]
fn the_overview_shows_the_statistics_and_follows_learning_live() {
    if !harness::browser_present() || !harness::eth80_present() {
        return;
    }
    let _one = harness::exclusive();
    let console = Console::start(&[]);
    for (category, instance) in [("cup", "cup1"), ("pear", "pear1")] {
        let views: Vec<_> = eth80_views(category, instance)
            .into_iter()
            .step_by(6)
            .collect();
        console.learn(category, instance, &views);
    }
    console.settle();
    let before = console.stats();

    let browser = Browser::start(&console);
    browser.sign_in(OPERATOR, "operator");
    assert_eq!(
        browser.attr("#page", "data-page").as_deref(),
        Some("overview"),
        "an operator starts at the overview"
    );
    browser.page("overview");
    shows(&browser, &before);
    let unknowns = numbers(&browser.text("#overview-unknowns").unwrap_or_default());
    assert_eq!(
        unknowns,
        [
            before["unknowns"]["queued"].as_u64().unwrap(),
            before["unknowns"]["capacity"].as_u64().unwrap()
        ],
        "#overview-unknowns is queued/capacity"
    );
    for id in ["overview-view-bytes", "overview-disk-bytes"] {
        assert!(
            browser
                .text(&format!("#{id}"))
                .is_some_and(|t| !t.is_empty()),
            "#{id} is shown"
        );
    }
    for chart in ["svg#growth-chart", "svg#reliability-diagram"] {
        browser.wait(&format!("{chart} to be drawn"), UI, |b| {
            (b.js(
                "const s = document.querySelector(arguments[0]); return !!s && s.childElementCount > 0;",
                vec![serde_json::json!(chart)],
            ) == true)
                .then_some(())
        });
    }
    let ece = browser.text("#calibration-ece").unwrap_or_default();
    assert!(
        ece.chars().any(|c| c.is_ascii_digit()),
        "ECE is shown: {ece:?}"
    );
    for category in ["cup", "pear"] {
        assert_eq!(
            browser.count(&format!(
                "table#class-accuracy tr[data-category='{category}']"
            )),
            1,
            "{category} has a row in the accuracy table"
        );
    }
    let counters = browser.text("#learner-counters").unwrap_or_default();
    assert!(
        counters.contains(&before["learner"]["inserted"].to_string()),
        "#learner-counters shows inserted {}: {counters:?}",
        before["learner"]["inserted"]
    );
    browser.wait("the live connection", UI, |b| {
        (b.text("#live").as_deref() == Some("live")).then_some(())
    });
    browser.screenshot("overview");

    // Something is learned behind the page's back; it follows without being reloaded.
    browser.js("window.loreNotReloaded = true;", vec![]);
    let nodes_before = shown(&browser, "overview-nodes");
    let views: Vec<_> = eth80_views("car", "car1").into_iter().step_by(6).collect();
    console.learn("car", "car1", &views);
    let after = console.stats();
    assert_ne!(after["nodes"], before["nodes"]);
    browser.wait("#overview-nodes to follow the learning", MODEL, |b| {
        (shown(b, "overview-nodes") == after["nodes"].as_u64()).then_some(())
    });
    assert_ne!(shown(&browser, "overview-nodes"), nodes_before);
    shows(&browser, &console.stats());
    browser.wait("a row for the new category", UI, |b| {
        (b.count("table#class-accuracy tr[data-category='car']") == 1).then_some(())
    });
    assert_eq!(
        browser.js("return window.loreNotReloaded === true;", vec![]),
        true,
        "the page was updated in place, not reloaded"
    );
    assert_eq!(
        browser.attr("#page", "data-page").as_deref(),
        Some("overview")
    );
    browser.assert_no_faults();

    // A reload stays signed in: the key is kept for the tab.
    browser.reload();
    browser.wait("the overview after a reload", UI, |b| {
        (b.text("#whoami").as_deref() == Some("alice · operator")
            && b.attr("#page[data-loaded=true]", "data-page").as_deref() == Some("overview"))
        .then_some(())
    });
    assert_eq!(browser.count_visible("input#login-key"), 0);

    // History covers the learning: the server samples it, and the chart draws what it returns.
    let history = console.get(OPERATOR.1, "/v1/stats/history?since=0");
    assert!(
        history["points"].as_array().is_some_and(|p| !p.is_empty()),
        "{history}"
    );
}
