//! Keys the console is not for: a robot's (or a monitor's) key signs nobody in, shows no page and is forgotten, and the API
//! refuses it every call a page would make; a wrong key is told so.

use serde_json::Value;

use crate::harness::{self, Browser, Console, MONITOR, ROBOT, UI};

const ROBOT_REFUSED: &str = "This key belongs to a robot: the console is for tutors and operators.";

#[test]
fn a_robot_key_opens_no_page_and_the_pages_calls_refuse_it() {
    if !harness::browser_present() {
        return;
    }
    let _one = harness::exclusive();
    let console = Console::start(&[]);
    let browser = Browser::start(&console);

    // A key nobody issued.
    browser.open_login();
    browser.watch_for_faults();
    browser.submit_key("lore_notakey");
    browser.wait("#login-error for a wrong key", UI, |b| {
        (b.text("#login-error").as_deref() == Some("The key was not accepted.")).then_some(())
    });

    // The robot's key is valid, but not for the console.
    browser.submit_key(ROBOT.1);
    browser.wait("#login-error for a robot key", UI, |b| {
        (b.text("#login-error").as_deref() == Some(ROBOT_REFUSED)).then_some(())
    });
    assert_eq!(
        browser.attr("#login-error", "role").as_deref(),
        Some("alert")
    );
    assert!(
        browser.nav().is_empty(),
        "no page links for a robot: {:?}",
        browser.nav()
    );
    let page = browser.js(
        "const p = document.getElementById('page');
         return p === null || p.getClientRects().length === 0 || p.children.length === 0;",
        vec![],
    );
    assert_eq!(page, true, "#page is absent, hidden or empty for a robot");
    assert_eq!(
        browser.count_visible("form#login input#login-key"),
        1,
        "the login form stays"
    );
    assert_eq!(
        browser.js("return sessionStorage.getItem('lore.key');", vec![]),
        Value::Null,
        "the robot's key is forgotten"
    );
    browser.screenshot("login-robot");
    browser.assert_no_faults();

    // A monitor's key neither.
    browser.submit_key(MONITOR.1);
    browser.wait("#login-error for a monitor key", UI, |b| {
        b.text("#login-error")
            .filter(|t| t.starts_with("This key belongs to a monitor:"))
    });
    assert!(browser.nav().is_empty());

    // A reload stays signed out: nothing was kept.
    browser.goto("/console");
    browser.wait("the login form after a reload", UI, |b| {
        (b.count_visible("input#login-key") == 1).then_some(())
    });
    assert!(browser.nav().is_empty());

    // The API says the same: the robot may ask who it is, and nothing a page shows.
    let whoami = console.get(ROBOT.1, "/v1/whoami");
    assert_eq!(whoami["role"], "robot", "{whoami}");
    assert_eq!(whoami["actor"], ROBOT.0, "{whoami}");
    assert_eq!(whoami["authenticated"], true, "{whoami}");
    let may: Vec<&str> = whoami["may"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_str().unwrap())
        .collect();
    assert!(may.contains(&"classify"), "{whoami}");
    for tutor_only in ["unknowns", "teach", "list_classes", "forget", "stats"] {
        assert!(!may.contains(&tutor_only), "{tutor_only}: {whoami}");
    }
    for path in [
        "/v1/knowledge",
        "/v1/classes",
        "/v1/unknowns",
        "/v1/teach",
        "/v1/events",
        "/v1/stats",
        "/v1/stats/history",
        "/v1/audit",
    ] {
        assert_eq!(
            console.get_status(ROBOT.1, path),
            403,
            "GET {path} with a robot key"
        );
    }
    // Unauthenticated, whoami says a key is needed: that is what shows the login form.
    let anonymous = console
        .http
        .get(console.url("/v1/whoami"))
        .send()
        .unwrap()
        .status()
        .as_u16();
    assert_eq!(anonymous, 401);
    // The assets are public: they hold no data.
    let page = console.http.get(console.url("/console")).send().unwrap();
    assert_eq!(page.status().as_u16(), 200);
    let policy = page.headers()["content-security-policy"]
        .to_str()
        .unwrap()
        .to_string();
    assert!(policy.contains("script-src 'self'"), "{policy}");
    assert!(policy.contains("frame-ancestors 'none'"), "{policy}");
}
