//! The web console end to end: the real `lore serve` (real feature model, real store, a key per role) and a
//! headless Chromium driven over WebDriver, doing what a tutor or an operator does in the pages, then checking
//! what the page shows against what the API answers. Tests skip with a message when Chromium, chromedriver
//! or the images are absent. Each test runs its own server and browser, one test at a time. Screenshots of
//! every page go to the directory `LORE_CONSOLE_SCREENSHOTS` names (else the build's scratch directory).

#[path = "../common/mod.rs"]
mod common;

mod harness;

mod knowledge;
mod overview;
mod refusal;
mod sessions;
mod teach;
mod tutor;
