//! Knowledge: what is known, with thumbnails of the stored views; an operator forgets a category after a
//! confirmation that says what goes, and a tutor sees the same page with nothing to forget.

use crate::common::eth80_views;
use crate::harness::{self, Browser, Console, OPERATOR, TUTOR, UI};

#[test]
fn an_operator_forgets_a_category_and_a_tutor_cannot() {
    if !harness::browser_present() || !harness::eth80_present() {
        return;
    }
    let _one = harness::exclusive();
    let console = Console::start(&[]);
    for (category, instance) in [("cup", "cup1"), ("cup", "cup2"), ("car", "car1")] {
        let views: Vec<_> = eth80_views(category, instance)
            .into_iter()
            .step_by(8)
            .collect();
        console.learn(category, instance, &views);
    }
    let cup = category(&console, "cup");
    assert!(
        cup["views"].as_u64().unwrap() > 0,
        "examples keep their views: {cup}"
    );

    let browser = Browser::start(&console);
    browser.sign_in(OPERATOR, "operator");
    assert_eq!(
        browser.nav(),
        [
            "Overview",
            "Knowledge",
            "Ask the tutor",
            "Teach",
            "Sessions"
        ],
        "an operator's pages, Overview first"
    );
    browser.page("knowledge");
    assert_eq!(
        browser.attr("input#knowledge-search", "type").as_deref(),
        Some("search")
    );
    assert_eq!(
        browser.text("label[for=knowledge-search]").as_deref(),
        Some("Search categories and instances")
    );

    // One section per category, one entry per instance, with the stored views as thumbnails.
    let section = "section.category[data-category='cup']";
    for category in ["cup", "car"] {
        let css = format!("section.category[data-category='{category}']");
        assert_eq!(browser.count(&css), 1, "{category} has its section");
        assert_eq!(
            browser.text(&format!("{css} h2")).as_deref(),
            Some(category)
        );
    }
    for instance in ["cup1", "cup2"] {
        let css = format!("{section} li.instance[data-instance='{instance}']");
        assert_eq!(browser.count(&css), 1, "{instance} is listed");
        show_thumbnails(&browser, &css);
        let thumbs = format!("{css} img.thumb");
        browser.wait(&format!("the thumbnails of {instance}"), UI, |b| {
            b.images_loaded(&thumbs).then_some(())
        });
        let views = console.get(TUTOR.1, &format!("/v1/classes/cup/{instance}/views"));
        let stored = views["views"].as_array().map_or(0, Vec::len);
        assert!(stored > 0, "{views}");
        assert_eq!(
            browser.count(&thumbs),
            stored.min(12),
            "a thumbnail per stored view of {instance} (at most 12)"
        );
        let alt = browser.attr(&thumbs, "alt").unwrap();
        assert!(
            alt.starts_with("stored view ") && alt.ends_with(&format!(" of cup/{instance}")),
            "{alt}"
        );
    }
    // Searching filters as one types.
    browser.type_into("input#knowledge-search", "car");
    browser.wait("the search to hide cup", UI, |b| {
        (b.count_visible(section) == 0
            && b.count_visible("section.category[data-category='car']") == 1)
            .then_some(())
    });
    browser.clear("input#knowledge-search");
    browser.js(
        "document.getElementById('knowledge-search').dispatchEvent(new Event('input', {bubbles: true}));",
        vec![],
    );
    browser.wait("every section back", UI, |b| {
        (b.count_visible(section) == 1).then_some(())
    });
    browser.js("window.scrollTo(0, 0);", vec![]);
    browser.screenshot("knowledge");

    // Forgetting asks first, naming what goes; Cancel keeps everything.
    browser.click("section.category[data-category='car'] button.forget-category");
    wait_dialog(&browser, true);
    assert!(
        browser.text("#confirm-message").unwrap().contains("car"),
        "{:?}",
        browser.text("#confirm-message")
    );
    browser.click("#confirm-no");
    wait_dialog(&browser, false);
    assert_eq!(browser.count("section.category[data-category='car']"), 1);
    assert!(console.class_names().contains(&"car".to_string()));

    // One instance first.
    let cup2 = format!("{section} li.instance[data-instance='cup2']");
    browser.click(&format!("{cup2} button.forget-instance"));
    wait_dialog(&browser, true);
    let message = browser.text("#confirm-message").unwrap();
    assert!(
        message.starts_with("Forget instance") && message.contains("cup2"),
        "the dialog names the instance: {message}"
    );
    browser.click("#confirm-yes");
    browser.wait("cup2 to go", UI, |b| (b.count(&cup2) == 0).then_some(()));
    let status = browser.wait_status("Forgot instance", UI);
    assert!(status.contains("cup2"), "{status}");
    let cup = category(&console, "cup");
    let instances: Vec<_> = cup["instances"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["instance"].as_str().unwrap_or_default().to_string())
        .collect();
    assert_eq!(instances, ["cup1"], "{cup}");
    assert_eq!(
        browser.count(&format!("{section} li.instance[data-instance='cup1']")),
        1
    );
    let cup_nodes = cup["nodes"].as_u64().unwrap();
    let cup_views = cup["views"].as_u64().unwrap();
    browser.wait("the cup section's counts to follow", UI, |b| {
        b.text(section).filter(|t| {
            t.contains(&format!("{cup_views} stored view")) && !t.contains("2 instances")
        })
    });

    // Then the whole category.
    browser.click(&format!("{section} button.forget-category"));
    wait_dialog(&browser, true);
    let message = browser.text("#confirm-message").unwrap();
    assert!(
        message.starts_with("Forget category cup"),
        "the dialog names the category: {message}"
    );
    assert!(
        message.contains("1 instance") && message.contains(&format!("{cup_nodes} node")),
        "the dialog says how much goes ({cup_nodes} nodes, 1 instance): {message}"
    );
    assert!(
        message.contains(&format!("{cup_views} stored view")),
        "{message}"
    );
    assert_eq!(browser.text("#confirm-no").as_deref(), Some("Cancel"));
    assert_eq!(browser.text("#confirm-yes").as_deref(), Some("Forget"));
    browser.click("#confirm-yes");
    browser.wait("the cup section to go", UI, |b| {
        (b.count(section) == 0).then_some(())
    });
    browser.wait_status("Forgot category cup.", UI);
    assert_eq!(
        browser.count("section.category[data-category='car']"),
        1,
        "only cup went"
    );

    // The API has forgotten it too.
    assert!(!console.class_names().contains(&"cup".to_string()));
    assert!(console.class_names().contains(&"car".to_string()));
    assert!(!console.knowledge_names().contains(&"cup".to_string()));
    let (status, views) =
        console.call(TUTOR.1, reqwest::Method::GET, "/v1/classes/cup/views", None);
    assert!(
        status == 404 || views["views"].as_array().is_some_and(Vec::is_empty),
        "no views of cup remain: {status} {views}"
    );

    // A tutor sees what is known but has nothing to forget with.
    browser.sign_out();
    browser.sign_in(TUTOR, "tutor");
    browser.page("knowledge");
    assert_eq!(
        browser.count("section.category[data-category='car']"),
        1,
        "the tutor sees car"
    );
    assert_eq!(browser.count(section), 0);
    assert_eq!(
        browser.count("button.forget-category, button.forget-instance"),
        0,
        "no forget buttons for a tutor"
    );
    browser.assert_no_faults();
    assert_eq!(
        browser.count("nav[aria-label=Pages] a[href='#/overview']"),
        0,
        "no Overview for a tutor"
    );
}

/// Brings an instance's thumbnails into view: they load lazily, when their category is visible or opened.
fn show_thumbnails(browser: &Browser, instance: &str) {
    browser.js(
        "const li = document.querySelector(arguments[0]);
         for (let e = li; e; e = e.parentElement) {
           if (e.tagName === 'DETAILS' && !e.open) { e.open = true; }
         }
         li.scrollIntoView({block: 'center'});",
        vec![serde_json::json!(instance)],
    );
}

/// A category's entry in `GET /v1/knowledge`.
fn category(console: &Console, name: &str) -> serde_json::Value {
    let knowledge = console.knowledge();
    knowledge["categories"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["category"] == name)
        .unwrap_or_else(|| panic!("{name} in {knowledge}"))
        .clone()
}

/// Waits until the confirmation dialog is open (or closed).
fn wait_dialog(browser: &Browser, open: bool) {
    browser.wait(&format!("#confirm open: {open}"), UI, |b| {
        (b.js(
            "const d = document.getElementById('confirm'); return !!d && d.open;",
            vec![],
        ) == open)
            .then_some(())
    });
}
