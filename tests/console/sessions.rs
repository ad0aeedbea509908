//! Sessions: an observation session a robot opened shows up for the tutor with who opened it, its views and
//! what it believes so far, and goes when the robot closes it.

use reqwest::blocking::multipart;

use crate::common::eth80_views;
use crate::harness::{self, eth80, part, Browser, Console, MODEL, ROBOT, TUTOR, UI};

#[test]
fn the_sessions_page_lists_a_robots_observation() {
    if !harness::browser_present() || !harness::eth80_present() {
        return;
    }
    let _one = harness::exclusive();
    let console = Console::start(&[]);
    for (category, instance) in [("cup", "cup1"), ("car", "car1")] {
        let views: Vec<_> = eth80_views(category, instance)
            .into_iter()
            .step_by(6)
            .collect();
        console.learn(category, instance, &views);
    }

    let browser = Browser::start(&console);
    browser.sign_in(TUTOR, "tutor");
    browser.page("sessions");
    assert_eq!(
        browser.text("#sessions-empty").as_deref(),
        Some("No open observation sessions.")
    );

    // The robot opens a session and shows it one view of a cup; the open page picks it up by itself.
    let (status, opened) = console.call(ROBOT.1, reqwest::Method::POST, "/v1/observe", None);
    assert_eq!(status, 200, "{opened}");
    let id = opened["id"].as_str().unwrap().to_string();
    let step = console.post_form(
        ROBOT.1,
        &format!("/v1/observe/{id}/views"),
        multipart::Form::new().part("rgb", part(&eth80("cup", "cup1", "cup1-022-090.jpg"))),
    );
    assert_eq!(step["category"], "cup", "{step}");
    assert_eq!(step["views"], 1, "{step}");
    let listed = console.get(ROBOT.1, "/v1/observe");
    assert_eq!(
        listed["sessions"].as_array().map(Vec::len),
        Some(1),
        "the robot sees its own session: {listed}"
    );
    let row = format!("table#observation-sessions tr[data-id='{id}']");
    let text = browser.wait("the robot's session in the table", MODEL, |b| {
        b.text(&row).filter(|t| t.contains("cup"))
    });
    assert!(
        text.contains(ROBOT.0),
        "the row names who opened it: {text:?}"
    );
    assert!(
        browser.count_visible("#sessions-empty") == 0,
        "the empty note goes"
    );
    browser.screenshot("sessions");

    // Closed by the robot, it leaves the page.
    let (status, closed) = console.call(
        ROBOT.1,
        reqwest::Method::DELETE,
        &format!("/v1/observe/{id}"),
        None,
    );
    assert_eq!(status, 200, "{closed}");
    browser.wait("the closed session to leave", UI, |b| {
        (b.count(&row) == 0).then_some(())
    });
    browser.wait("the empty note back", UI, |b| {
        (b.text("#sessions-empty").as_deref() == Some("No open observation sessions.")
            && b.count_visible("#sessions-empty") == 1)
            .then_some(())
    });
    browser.assert_no_faults();
    let listed = console.get(TUTOR.1, "/v1/observe");
    assert_eq!(listed["sessions"].as_array().map(Vec::len), Some(0));
}
