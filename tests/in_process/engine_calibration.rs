//! Calibration: the report over held-out evidence, a fit refused on too little evidence (changing
//! nothing), and a fit applied and kept across a restart.

use lore::error::Error;

use crate::support::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fresh_engine_reports_no_evidence_and_refuses_to_fit() {
    let engine = taught_with(|c| c.calibration_capacity = 100).await;
    let report = engine.calibration();
    assert_eq!(report.evidence, 0);
    assert_eq!(report.capacity, 100);
    assert_eq!(report.mistakes, 0);
    assert!(report.fitted_temperature.is_none());

    let temperature = engine.temperature();
    let err = engine.fit_calibration().await.unwrap_err();
    assert!(matches!(err, Error::Conflict(_)), "{err:?}");
    assert_eq!(engine.temperature(), temperature);
    assert!(!engine.temperature_fitted());
    engine.shutdown().await;
}

/// Corrections of views the network knows: each is scored before it is learned, so each is evidence.
async fn correct_views(engine: &TestEngine, views: std::ops::Range<u32>) {
    for view in views {
        let category = TAUGHT[view as usize % 2];
        engine
            .correct(crop(category, view), label(category), None)
            .await
            .unwrap();
    }
}

/// Corrections claiming the other taught category, until the evidence holds `mistakes` wrong answers:
/// each one learned makes the next view of its pattern likelier to be answered "right".
async fn mislabel_views(engine: &TestEngine, mistakes: usize) {
    for view in 200..260u32 {
        if engine.calibration().mistakes >= mistakes {
            return;
        }
        let k = view as usize % 2;
        engine
            .correct(crop(TAUGHT[k], view), label(TAUGHT[1 - k]), None)
            .await
            .unwrap();
    }
    panic!("{mistakes} mistakes never came: {:?}", engine.calibration());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrections_become_evidence_but_too_few_mistakes_refuse_a_fit() {
    let engine = taught().await;
    correct_views(&engine, 100..124).await;
    let report = engine.calibration();
    assert!(report.evidence >= 20, "{report:?}");
    assert_eq!(report.sources.corrections, report.evidence);
    let err = engine.fit_calibration().await.unwrap_err();
    assert!(matches!(err, Error::Conflict(_)), "{err:?}");
    assert!(!engine.temperature_fitted());
    engine.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fitted_temperature_is_applied_and_survives_a_restart() {
    let engine = taught().await;
    correct_views(&engine, 100..120).await;
    mislabel_views(&engine, 3).await;
    let report = engine.calibration();
    assert!(report.mistakes >= 3, "{report:?}");
    let fit = engine.fit_calibration().await.unwrap();
    assert!(fit.temperature.is_finite() && fit.temperature > 0.0);
    assert_eq!(fit.evidence, report.evidence);
    assert!(engine.temperature_fitted());
    assert_eq!(engine.temperature(), fit.temperature);
    assert_eq!(engine.category_temperature(), (fit.temperature, "fitted"));

    let dir = engine.shutdown().await;
    let engine = wrap(reopen(&dir, |_| {}), dir);
    assert!(engine.temperature_fitted());
    assert_eq!(engine.temperature(), fit.temperature);
    engine.shutdown().await;
}
