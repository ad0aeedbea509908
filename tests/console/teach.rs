//! Teach: a tutor opens a session for a new object and chooses RGB, depth and mask files of several views at
//! once (RGB-D Object Dataset, Lai, Bo, Ren & Fox 2011); the page groups them into views, offers them one at a
//! time until the session stops, and commits; the robot then recognises a view the page never sent.

use std::path::{Path, PathBuf};

use reqwest::blocking::multipart;

use crate::common;
use crate::harness::{self, part, Browser, Console, MODEL, ROBOT, TUTOR, UI};

/// The RGB crops of one object's first turntable sequence, in name order.
fn sequence(root: &Path, category: &str, object: &str) -> Vec<PathBuf> {
    let dir = root.join(category).join(object);
    let prefix = format!("{object}_1_");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with(&prefix) && name.ends_with("_crop.png")
        })
        .collect();
    files.sort();
    files
}

/// A crop's depth and mask files beside it.
fn companions(rgb: &Path) -> [PathBuf; 2] {
    let stem = rgb
        .to_string_lossy()
        .trim_end_matches("_crop.png")
        .to_string();
    [
        PathBuf::from(format!("{stem}_depthcrop.png")),
        PathBuf::from(format!("{stem}_maskcrop.png")),
    ]
}

/// Rows of the offered-views table (header rows aside).
const VIEW_ROWS: &str = "table#teach-views tr:not(thead tr):not(:has(th))";

#[test]
fn a_tutor_teaches_an_object_from_files_and_the_robot_knows_it() {
    if !harness::browser_present() {
        return;
    }
    let Some(root) = common::data_set("rgbd-washington") else {
        return;
    };
    let _one = harness::exclusive();
    let console = Console::start(&[]);
    // Two other objects are known already, so the session has something to tell the new one from.
    for (category, object) in [("apple", "apple_1"), ("banana", "banana_1")] {
        let views: Vec<_> = sequence(&root, category, object)
            .into_iter()
            .step_by(8)
            .collect();
        console.learn(category, object, &views);
    }

    // Every sixth frame of the ball's first sequence, with its depth and mask; the frames between are
    // held back to ask about afterwards.
    let frames = sequence(&root, "ball", "ball_1");
    let offered: Vec<PathBuf> = frames.iter().step_by(6).take(8).cloned().collect();
    let held_back = frames[3].clone();
    let mut files = Vec::new();
    for rgb in &offered {
        files.push(rgb.clone());
        for companion in companions(rgb) {
            assert!(companion.is_file(), "{}", companion.display());
            files.push(companion);
        }
    }

    let browser = Browser::start(&console);
    browser.sign_in(TUTOR, "tutor");
    browser.page("teach");
    browser.type_into("form#teach-open input#teach-category", "ball");
    browser.type_into("form#teach-open input#teach-instance", "ball_1");
    browser.click("form#teach-open [type=submit]");
    browser.wait("the file input of the open session", UI, |b| {
        (b.count("input#teach-files[type=file][multiple]") == 1
            && console.get(TUTOR.1, "/v1/teach")["sessions"]
                .as_array()
                .is_some_and(|s| s.len() == 1))
        .then_some(())
    });
    let opened = console.get(TUTOR.1, "/v1/teach")["sessions"][0].clone();
    assert_eq!(opened["label"]["category"], "ball", "{opened}");
    assert_eq!(opened["label"]["instance"], "ball_1", "{opened}");
    let id = opened["id"].as_str().unwrap().to_string();

    assert_eq!(
        browser.attr("input#teach-files", "accept").as_deref(),
        Some("image/png,image/jpeg")
    );
    assert_eq!(
        browser.text("label[for=teach-files]").as_deref(),
        Some("Image files")
    );
    assert_eq!(browser.count("#teach-drop"), 1, "a drop zone");
    browser.choose_files("input#teach-files", &files);
    // The page offers view after view until the session stops wanting more or the views run out.
    let rows = browser.wait(
        "the session to stop or every view to be offered",
        MODEL,
        |b| {
            let rows = b.count(VIEW_ROWS);
            let state = b.text("#teach-state").unwrap_or_default();
            let status = console.get(TUTOR.1, &format!("/v1/teach/{id}"));
            let done = status["capture_more"] == false || rows == offered.len();
            (done && status["captured"] == rows && rows > 0 && !state.is_empty()).then_some(rows)
        },
    );
    let status = console.get(TUTOR.1, &format!("/v1/teach/{id}"));
    let state = browser.text("#teach-state").unwrap();
    if status["capture_more"] == false {
        assert!(
            state.starts_with("stopped"),
            "#teach-state says the session stopped: {state:?} ({status})"
        );
        assert!(
            !browser
                .text("#teach-stop-reason")
                .unwrap_or_default()
                .is_empty(),
            "the stop reason is shown"
        );
    } else {
        assert!(
            state.contains("capture more"),
            "#teach-state says more views would help: {state:?} ({status})"
        );
    }
    // One row per offered view, in name order, each saying whether the session kept it.
    let texts = browser.texts(VIEW_ROWS);
    for (row, rgb) in texts.iter().zip(&offered) {
        let name = rgb.file_name().unwrap().to_string_lossy();
        let base = name.trim_end_matches("_crop.png");
        assert!(row.contains(base), "row {row:?} names {name}");
        assert!(
            row.contains("yes") || row.contains("no"),
            "row {row:?} says whether it was selected"
        );
    }
    let selected = texts.iter().filter(|r| r.contains("yes")).count();
    assert_eq!(
        selected as u64,
        status["selected"].as_u64().unwrap(),
        "the table's selected views are the session's: {texts:?} {status}"
    );
    assert_eq!(status["curve"].as_array().unwrap().len(), rows);
    assert!(
        browser.js(
            "const s = document.querySelector('svg#teach-curve'); return !!s && s.childElementCount > 0;",
            vec![]
        ) == true,
        "the curve is drawn"
    );
    // The open-sessions list follows the session too.
    let captured = status["captured"].as_u64().unwrap();
    browser.wait("ul#teach-sessions to show the session's views", UI, |b| {
        b.texts("ul#teach-sessions li")
            .into_iter()
            .find(|t| t.contains("ball/ball_1") && harness::numbers(t).contains(&captured))
    });
    assert_eq!(browser.count("ul#teach-sessions li button.watch"), 1);
    browser.screenshot("teach");

    browser.click("#teach-commit");
    let said = browser.wait_status(" of ball/ball_1", MODEL);
    let committed = said
        .split("Committed ")
        .nth(1)
        .and_then(|rest| harness::numbers(rest).first().copied())
        .unwrap_or_else(|| panic!("#status says how many views were committed: {said:?}"));
    browser.assert_no_faults();
    let sessions = console.get(TUTOR.1, "/v1/teach");
    assert_eq!(
        sessions["sessions"].as_array().unwrap().len(),
        0,
        "{sessions}"
    );

    // The API knows the ball now, and the robot recognises a frame the page never sent.
    let classes = console.get(TUTOR.1, "/v1/classes");
    let ball = classes["classes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["category"] == "ball")
        .unwrap_or_else(|| panic!("ball in {classes}"));
    assert!(
        ball["instances"]
            .as_array()
            .unwrap()
            .iter()
            .any(|i| i["instance"] == "ball_1"),
        "{ball}"
    );
    let views = console.get(TUTOR.1, "/v1/classes/ball/ball_1/views");
    let stored = views["views"].as_array().unwrap().len() as u64;
    assert_eq!(
        stored,
        status["selected"].as_u64().unwrap(),
        "the kept views are stored: {views}"
    );
    assert_eq!(committed, stored, "#status: {said:?}");
    let [depth, mask] = companions(&held_back);
    let answer = console.post_form(
        ROBOT.1,
        "/v1/classify",
        multipart::Form::new()
            .part("rgb", part(&held_back))
            .part("depth", part(&depth))
            .part("mask", part(&mask)),
    );
    assert_eq!(answer["category"], "ball", "{answer}");
    assert_eq!(answer["instance"], "ball_1", "{answer}");
}
