//! Next-view advice over a sphere of candidate camera directions.
//!
//! Multi-view recognition gains most from views that look unlike the ones already seen: on ETH-80 the
//! large-step rule (go to the unvisited direction farthest from everything visited) beats random views, and
//! stepping to the nearest unvisited direction is worst, because neighbouring views repeat the same evidence.

use serde::{Deserialize, Serialize};

use super::bounds::ELEVATION_DEG;

/// A camera direction on the view sphere around the object, in degrees. Elevation 90 looks straight down,
/// 0 is level with the object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Viewpoint {
    pub azimuth_deg: f32,
    pub elevation_deg: f32,
}

impl Viewpoint {
    pub fn new(azimuth_deg: f32, elevation_deg: f32) -> Self {
        Self {
            azimuth_deg,
            elevation_deg,
        }
    }

    /// Finite angles, elevation within [`ELEVATION_DEG`].
    pub fn validate(&self) -> Result<(), String> {
        if !(self.azimuth_deg.is_finite() && self.elevation_deg.is_finite()) {
            return Err("viewpoint angles must be finite".into());
        }
        if !ELEVATION_DEG.contains(&self.elevation_deg) {
            return Err(format!(
                "elevation {} is outside {}..={} degrees",
                self.elevation_deg,
                ELEVATION_DEG.start(),
                ELEVATION_DEG.end()
            ));
        }
        Ok(())
    }

    /// The viewpoints of views arriving together, each checked.
    pub fn validate_all<'a>(
        viewpoints: impl IntoIterator<Item = &'a Option<Viewpoint>>,
    ) -> Result<(), String> {
        viewpoints
            .into_iter()
            .flatten()
            .try_for_each(Viewpoint::validate)
    }

    /// Great-circle angle to `other`, in degrees (0..=180).
    pub fn angle_to(&self, other: &Viewpoint) -> f32 {
        let (a1, e1) = (
            f64::from(self.azimuth_deg).to_radians(),
            f64::from(self.elevation_deg).to_radians(),
        );
        let (a2, e2) = (
            f64::from(other.azimuth_deg).to_radians(),
            f64::from(other.elevation_deg).to_radians(),
        );
        // The dot product of unit vectors loses precision near 0°; the haversine form keeps small steps exact.
        let h =
            ((e2 - e1) / 2.0).sin().powi(2) + e1.cos() * e2.cos() * ((a2 - a1) / 2.0).sin().powi(2);
        (2.0 * h.sqrt().min(1.0).asin()).to_degrees() as f32
    }

    /// The direction seen from the opposite side at the same elevation.
    pub fn mirrored(&self) -> Viewpoint {
        Viewpoint::new(
            (self.azimuth_deg + 180.0).rem_euclid(360.0),
            self.elevation_deg,
        )
    }

    /// The direction encoded in an ETH-80 file name, `<instance>-<polar>-<azimuth>.<ext>`, where the polar
    /// angle is measured from the top of the sphere.
    pub fn from_eth80_file(file: &str) -> Option<Viewpoint> {
        let stem = file.rsplit_once('.').map_or(file, |(s, _)| s);
        let mut parts = stem.rsplit('-');
        let azimuth: f32 = parts.next()?.parse().ok()?;
        let polar: f32 = parts.next()?.parse().ok()?;
        Some(Viewpoint::new(azimuth, 90.0 - polar))
    }
}

/// How the next direction is chosen from the unvisited candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StepRule {
    /// Farthest from all visited directions (maximises the smallest angle to any of them).
    LargeStep,
    /// As `LargeStep`, also keeping away from the opposite-azimuth mirror of every visited direction:
    /// many objects (fruit, cups, cars seen side-on) look alike from opposite sides, so the farthest
    /// direction on the same elevation often repeats the evidence. The default: on ETH-80 it is the best
    /// measured rule for two and three views.
    #[default]
    LargeStepMirrored,
    /// Nearest to the most recent direction; kept as the measured worst case.
    SmallStep,
}

/// The directions a camera can be sent to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewSphere {
    pub candidates: Vec<Viewpoint>,
    /// A candidate within this angle of a visited direction counts as visited, so that reported camera
    /// poses need not hit the candidates exactly.
    pub visited_within_deg: f32,
}

/// The 41 ETH-80 capture directions as (polar angle from the top, azimuth) in degrees.
const ETH80_DIRECTIONS: [(u16, u16); 41] = [
    (0, 0),
    (22, 0),
    (22, 90),
    (22, 180),
    (22, 270),
    (35, 45),
    (35, 135),
    (35, 225),
    (35, 315),
    (45, 0),
    (45, 90),
    (45, 180),
    (45, 270),
    (66, 27),
    (66, 63),
    (66, 117),
    (66, 153),
    (66, 207),
    (66, 243),
    (66, 297),
    (66, 333),
    (68, 0),
    (68, 90),
    (68, 180),
    (68, 270),
    (90, 0),
    (90, 22),
    (90, 45),
    (90, 68),
    (90, 90),
    (90, 112),
    (90, 135),
    (90, 158),
    (90, 180),
    (90, 202),
    (90, 225),
    (90, 248),
    (90, 270),
    (90, 292),
    (90, 315),
    (90, 338),
];

impl Default for ViewSphere {
    fn default() -> Self {
        Self::eth80()
    }
}

impl ViewSphere {
    /// A set of candidates with the visited tolerance set to half the closest spacing between them, so that
    /// a reported pose marks at most one candidate as visited.
    pub fn new(candidates: Vec<Viewpoint>) -> Self {
        let mut closest = f32::INFINITY;
        for (i, a) in candidates.iter().enumerate() {
            for b in &candidates[i + 1..] {
                closest = closest.min(a.angle_to(b));
            }
        }
        let visited_within_deg = if closest.is_finite() {
            closest / 2.0
        } else {
            1.0
        };
        Self {
            candidates,
            visited_within_deg,
        }
    }

    /// The upper hemisphere as ETH-80 samples it: 41 directions, the ones the measured defaults come from.
    pub fn eth80() -> Self {
        Self::new(
            ETH80_DIRECTIONS
                .iter()
                .map(|&(polar, azimuth)| {
                    Viewpoint::new(f32::from(azimuth), 90.0 - f32::from(polar))
                })
                .collect(),
        )
    }

    /// Indices of the candidates no visited direction has covered yet.
    pub fn unvisited(&self, visited: &[Viewpoint]) -> Vec<usize> {
        (0..self.candidates.len())
            .filter(|&i| {
                visited
                    .iter()
                    .all(|v| v.angle_to(&self.candidates[i]) > self.visited_within_deg)
            })
            .collect()
    }

    /// The advised next candidate index, or `None` when nothing was visited yet (no reference to step
    /// from) or every candidate has been visited. Ties go to the earlier candidate, so advice is
    /// deterministic.
    pub fn next_index(&self, visited: &[Viewpoint], rule: StepRule) -> Option<usize> {
        let last = visited.last()?;
        let mut best: Option<(usize, f32)> = None;
        for i in self.unvisited(visited) {
            let c = &self.candidates[i];
            let score = match rule {
                StepRule::LargeStep => visited
                    .iter()
                    .map(|v| v.angle_to(c))
                    .fold(f32::INFINITY, f32::min),
                StepRule::LargeStepMirrored => visited
                    .iter()
                    .map(|v| v.angle_to(c).min(v.mirrored().angle_to(c)))
                    .fold(f32::INFINITY, f32::min),
                StepRule::SmallStep => -last.angle_to(c),
            };
            if best.is_none_or(|(_, s)| score > s) {
                best = Some((i, score));
            }
        }
        best.map(|(i, _)| i)
    }

    /// As [`ViewSphere::next_index`], as a direction.
    pub fn next_view(&self, visited: &[Viewpoint], rule: StepRule) -> Option<Viewpoint> {
        self.next_index(visited, rule).map(|i| self.candidates[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_on_the_sphere() {
        let top = Viewpoint::new(0.0, 90.0);
        let side = Viewpoint::new(123.0, 0.0);
        assert!((top.angle_to(&side) - 90.0).abs() < 1e-3);
        let a = Viewpoint::new(0.0, 0.0);
        let b = Viewpoint::new(180.0, 0.0);
        assert!((a.angle_to(&b) - 180.0).abs() < 1e-3);
        assert!(
            (Viewpoint::new(350.0, 0.0).angle_to(&Viewpoint::new(10.0, 0.0)) - 20.0).abs() < 1e-3
        );
        // Azimuth is meaningless at the pole.
        assert!(Viewpoint::new(0.0, 90.0).angle_to(&Viewpoint::new(200.0, 90.0)) < 1e-3);
    }

    #[test]
    fn eth80_file_names() {
        let v = Viewpoint::from_eth80_file("apple1-066-027.jpg").unwrap();
        assert_eq!(v, Viewpoint::new(27.0, 24.0));
        assert_eq!(
            Viewpoint::from_eth80_file("cup10-000-000.png"),
            Some(Viewpoint::new(0.0, 90.0))
        );
        assert_eq!(Viewpoint::from_eth80_file("nonsense.jpg"), None);
    }

    #[test]
    fn large_steps_go_far_and_never_revisit() {
        let sphere = ViewSphere::eth80();
        assert_eq!(sphere.candidates.len(), 41);
        let mut visited = vec![sphere.candidates[0]];
        assert_eq!(sphere.next_view(&[], StepRule::LargeStep), None);
        for _ in 1..41 {
            let i = sphere.next_index(&visited, StepRule::LargeStep).unwrap();
            assert!(!visited.contains(&sphere.candidates[i]));
            visited.push(sphere.candidates[i]);
        }
        assert_eq!(sphere.next_index(&visited, StepRule::LargeStep), None);
        // From the top, the farthest upper-hemisphere directions are on the equator.
        let next = sphere
            .next_view(&[sphere.candidates[0]], StepRule::LargeStep)
            .unwrap();
        assert_eq!(next.elevation_deg, 0.0);
    }

    #[test]
    fn mirrored_large_steps_avoid_the_opposite_side() {
        let sphere = ViewSphere::eth80();
        let side = Viewpoint::new(0.0, 0.0);
        let plain = sphere.next_view(&[side], StepRule::LargeStep).unwrap();
        assert_eq!(plain, Viewpoint::new(180.0, 0.0));
        let mirrored = sphere
            .next_view(&[side], StepRule::LargeStepMirrored)
            .unwrap();
        assert!((side.angle_to(&mirrored) - 90.0).abs() < 1e-3);
        assert!((side.mirrored().angle_to(&mirrored) - 90.0).abs() < 1e-3);
        assert_eq!(
            Viewpoint::new(270.0, 10.0).mirrored(),
            Viewpoint::new(90.0, 10.0)
        );
    }

    #[test]
    fn small_steps_stay_close() {
        let sphere = ViewSphere::eth80();
        let start = Viewpoint::new(0.0, 0.0);
        let near = sphere.next_view(&[start], StepRule::SmallStep).unwrap();
        let far = sphere.next_view(&[start], StepRule::LargeStep).unwrap();
        assert!(start.angle_to(&near) < 25.0);
        assert!(start.angle_to(&far) > 150.0);
    }

    #[test]
    fn off_grid_poses_mark_the_nearest_candidate() {
        let sphere = ViewSphere::eth80();
        let pose = Viewpoint::new(1.5, 0.5);
        let unvisited = sphere.unvisited(&[pose]);
        assert_eq!(unvisited.len(), 40);
    }
}
