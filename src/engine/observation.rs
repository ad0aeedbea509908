//! Observation sessions as the service runs them: each posted view is perceived, scored by the live network
//! with calibrated probabilities, and fused with the session's earlier views (`observe::ObservationSession`).

use serde::Serialize;

use super::observe::{BeliefReport, ObservationSession, ObservePolicy, ViewEvidence, Viewpoint};
use super::perceive::{ms, CropInput};
use super::Engine;
use crate::error::{Error, Result};

#[derive(Debug, Clone, Serialize)]
pub struct ObservationOpened {
    pub id: String,
    pub policy: ObservePolicy,
}

#[derive(Debug, Clone, Serialize)]
pub struct ObservationStep {
    pub id: String,
    #[serde(flatten)]
    pub belief: BeliefReport,
    /// The view's own (unfused) best category and whether the learner called it unknown.
    pub view_category: String,
    pub view_unknown: bool,
    pub total_ms: f64,
}

fn check_viewpoint(v: &Viewpoint) -> Result<()> {
    if !(v.azimuth_deg.is_finite() && v.elevation_deg.is_finite()) {
        return Err(Error::InvalidRequest(
            "viewpoint angles must be finite".into(),
        ));
    }
    if !(-90.0..=90.0).contains(&v.elevation_deg) {
        return Err(Error::InvalidRequest(format!(
            "elevation {} is outside -90..=90 degrees",
            v.elevation_deg
        )));
    }
    Ok(())
}

impl Engine {
    pub fn open_observation(&self, policy: Option<ObservePolicy>) -> Result<ObservationOpened> {
        let policy = policy.unwrap_or_default();
        policy.validate().map_err(Error::InvalidRequest)?;
        let id = self
            .observations()
            .insert(ObservationSession::new(policy.clone()))?;
        Ok(ObservationOpened { id, policy })
    }

    /// Adds one view to a session. A refused view (bad image, bad viewpoint) leaves the session as it was.
    pub async fn observe_view(
        &self,
        id: &str,
        crop: &CropInput,
        viewpoint: Option<Viewpoint>,
    ) -> Result<ObservationStep> {
        let started = std::time::Instant::now();
        if let Some(v) = &viewpoint {
            check_viewpoint(v)?;
        }
        // Fail fast on an unknown id before spending inference on the crop.
        self.observations().get(id)?;
        let perceived = self.perceive(crop).await?;
        let (evidence, view_category, view_unknown) = {
            let network = self.learner().read();
            if network.node_count() == 0 {
                return Err(Error::NotFound(
                    "nothing has been learned yet, so there is nothing to recognise".into(),
                ));
            }
            let (prediction, probabilities) = network
                .classify_with_probabilities(&perceived.vector, 3, self.temperature())
                .map_err(super::learner::soinn_error)?;
            let category = prediction.category.clone();
            (
                ViewEvidence::new(probabilities, prediction.unknown, viewpoint),
                category,
                prediction.unknown,
            )
        };
        let session = self.observations().get(id)?;
        let belief = session.lock().add_view(evidence);
        Ok(ObservationStep {
            id: id.to_string(),
            belief,
            view_category,
            view_unknown,
            total_ms: ms(started),
        })
    }

    pub fn observation(&self, id: &str) -> Result<BeliefReport> {
        Ok(self.observations().get(id)?.lock().report())
    }

    pub fn close_observation(&self, id: &str) -> Result<BeliefReport> {
        Ok(self.observations().remove(id)?.lock().report())
    }
}
