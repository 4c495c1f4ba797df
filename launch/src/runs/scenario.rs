//! Scenario files for `capstep pattern` (TOML; the format is documented in docs/formats/scenario.md).

use std::path::Path;

use capstep_common::Axis;
use capstep_common::footstep::WalkRequest;
use capstep_common::params::{WalkingParams, deserialize_table, parse_toml_table};
use serde::{Deserialize, Serialize};

/// Longest scenario accepted, and the one-line error of a refused file: shared by every kind of
/// scenario file.
pub use capstep_sim::scenario::{MAX_DURATION_S, ScenarioError};

/// A disturbance applied during the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Disturbance {
    /// A constant offset added to the desired ZMP, as in the paper's Figure 7 (dz = -0.3 m lateral
    /// from t = 4.4 s): it stands for the capture-point controller's answer to a disturbance.
    ZmpOffset {
        /// Axis.
        axis: Axis,
        /// Offset \[m\].
        offset_m: f64,
        /// Start \[s\].
        start_s: f64,
        /// Duration \[s\]; absent: until the end.
        duration_s: Option<f64>,
    },
    /// A horizontal force on the CoM, constant over its duration (an impulsive push).
    Push {
        /// Force (fx, fy, fz) \[N\]; the LIPM plant has no vertical dynamics, so fz must be 0.
        force_n: [f64; 3],
        /// Start \[s\].
        start_s: f64,
        /// Duration \[s\].
        duration_s: f64,
    },
}

impl Disturbance {
    /// Whether it acts at `t`.
    pub fn active(&self, t: f64) -> bool {
        let (start, dur) = match *self {
            Disturbance::ZmpOffset {
                start_s,
                duration_s,
                ..
            } => (start_s, duration_s.unwrap_or(f64::INFINITY)),
            Disturbance::Push {
                start_s,
                duration_s,
                ..
            } => (start_s, duration_s),
        };
        t >= start && t < start + dur
    }
}

/// Which ZMP the ideal LIPM plant realises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantZmp {
    /// The MPC's output ZMP: a robot that tracks the pattern exactly. This is the paper's
    /// simulation of Figure 7, where the pattern generator alone is shown.
    Pattern,
    /// An ideal stabilizer: the pattern's ZMP plus the part of the desired ZMP of eq. 20 that lies
    /// outside the pattern's region l, limited to the soles on the ground. On the paper's robot the
    /// damping controller of eq. 25 tracks z_des (section 3.5) using the whole sole, while the
    /// pattern's own ZMP stays within the small region l around the reference.
    Stabilizer,
}

/// The plant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSpec {
    /// Which ZMP the plant realises.
    pub zmp: PlantZmp,
}

/// The file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    name: String,
    #[serde(default)]
    description: String,
    duration_s: f64,
    walk: WalkRequest,
    #[serde(default)]
    velocity: Option<capstep_common::footstep::VelocityCommand>,
    plant: PlantSpec,
    #[serde(default)]
    disturbance: Vec<Disturbance>,
    #[serde(default)]
    params: toml::Table,
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scenario {
    /// Short name.
    pub name: String,
    /// What it shows.
    pub description: String,
    /// Simulated time \[s\].
    pub duration_s: f64,
    /// The walk: its steps, or where the feet stand for [`Scenario::velocity`].
    pub walk: WalkRequest,
    /// A velocity command followed from the stance of `walk` instead of its steps (`velocity =
    /// { vx_mps, vy_mps, yaw_rate_rps }`), held for `drive.command_timeout_s`.
    pub velocity: Option<capstep_common::footstep::VelocityCommand>,
    /// The plant.
    pub plant: PlantSpec,
    /// Disturbances.
    pub disturbances: Vec<Disturbance>,
    /// Parameters: the defaults with the file's `[params]` overrides.
    pub params: WalkingParams,
}

impl Scenario {
    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let (text, file) = capstep_sim::scenario::read_scenario_text(path)?;
        Self::parse(&text, &file)
    }

    /// Parses and validates scenario text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, ScenarioError> {
        let invalid = |key: String, message: String| ScenarioError::Invalid {
            file: file.to_string(),
            key,
            message,
        };
        let raw: ScenarioFile = parse_toml_table(text)
            .and_then(deserialize_table)
            .map_err(|e| ScenarioError::param(file, "", e))?;
        let params = WalkingParams::with_overrides(&raw.params)
            .map_err(|e| ScenarioError::param(file, "params.", e))?;
        if !(raw.duration_s.is_finite() && raw.duration_s > 0.0 && raw.duration_s <= MAX_DURATION_S)
        {
            return Err(invalid(
                "duration_s".into(),
                format!(
                    "{} is outside the allowed range (0, {MAX_DURATION_S}] s",
                    raw.duration_s
                ),
            ));
        }
        capstep_common::footstep::FootstepPlan::new(&raw.walk, &params)
            .map_err(|e| invalid("walk".into(), e.to_string()))?;
        if let Some(v) = &raw.velocity {
            capstep_common::walk::check_velocity(v, &params)
                .map_err(|e| invalid("velocity".into(), e.to_string()))?;
        }
        for (i, d) in raw.disturbance.iter().enumerate() {
            let key = |k: &str| format!("disturbance[{i}].{k}");
            let time_ok = |v: f64| (0.0..=MAX_DURATION_S).contains(&v);
            match *d {
                Disturbance::ZmpOffset {
                    offset_m,
                    start_s,
                    duration_s,
                    ..
                } => {
                    if !(offset_m.is_finite() && offset_m.abs() <= 1.0) {
                        return Err(invalid(
                            key("offset_m"),
                            format!("{offset_m} is outside [-1, 1] m"),
                        ));
                    }
                    if !time_ok(start_s) {
                        return Err(invalid(
                            key("start_s"),
                            format!("{start_s} is outside [0, {MAX_DURATION_S}] s"),
                        ));
                    }
                    if let Some(dur) = duration_s
                        && !(time_ok(dur) && dur > 0.0)
                    {
                        return Err(invalid(
                            key("duration_s"),
                            format!("{dur} is outside (0, {MAX_DURATION_S}] s"),
                        ));
                    }
                }
                Disturbance::Push {
                    force_n,
                    start_s,
                    duration_s,
                } => {
                    if !force_n.iter().all(|f| f.is_finite() && f.abs() <= 5000.0) {
                        return Err(invalid(
                            key("force_n"),
                            "each component must be finite, within [-5000, 5000] N".into(),
                        ));
                    }
                    if force_n[2] != 0.0 {
                        return Err(invalid(
                            key("force_n"),
                            "the LIPM plant has no vertical dynamics: fz must be 0".into(),
                        ));
                    }
                    if !time_ok(start_s) {
                        return Err(invalid(
                            key("start_s"),
                            format!("{start_s} is outside [0, {MAX_DURATION_S}] s"),
                        ));
                    }
                    if !(time_ok(duration_s) && duration_s > 0.0) {
                        return Err(invalid(
                            key("duration_s"),
                            format!("{duration_s} is outside (0, {MAX_DURATION_S}] s"),
                        ));
                    }
                }
            }
        }
        Ok(Self {
            name: raw.name,
            description: raw.description,
            duration_s: raw.duration_s,
            walk: raw.walk,
            velocity: raw.velocity,
            plant: raw.plant,
            disturbances: raw.disturbance,
            params,
        })
    }

    /// Sum of the ZMP offsets acting at `t`, per axis \[m\].
    pub fn zmp_offset(&self, t: f64) -> [f64; 2] {
        let mut o = [0.0; 2];
        for d in &self.disturbances {
            if let Disturbance::ZmpOffset { axis, offset_m, .. } = *d
                && d.active(t)
            {
                o[axis.index()] += offset_m;
            }
        }
        o
    }

    /// Sum of the push forces acting at `t`, per axis \[N\].
    pub fn push_force(&self, t: f64) -> [f64; 2] {
        let mut f = [0.0; 2];
        for d in &self.disturbances {
            if let Disturbance::Push { force_n, .. } = *d
                && d.active(t)
            {
                f[0] += force_n[0];
                f[1] += force_n[1];
            }
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "t"
duration_s = 5.0
[walk]
steps = 4
step_length_m = 0.1
step_width_m = 0.22
first_swing = "left"
start_delay_s = 0.5
[plant]
zmp = "stabilizer"
[[disturbance]]
kind = "push"
force_n = [-130.0, 0.0, 0.0]
start_s = 2.0
duration_s = 0.2
[[disturbance]]
kind = "zmp_offset"
axis = "y"
offset_m = -0.1
start_s = 3.0
[params.cp]
k_cp = 2.5
"#;

    #[test]
    fn parses_and_applies_overrides() {
        let s = Scenario::parse(GOOD, "good.toml").expect("valid");
        assert_eq!(s.params.cp.k_cp, 2.5);
        assert_eq!(s.push_force(2.1), [-130.0, 0.0]);
        assert_eq!(s.push_force(2.2), [0.0, 0.0]);
        assert_eq!(s.zmp_offset(4.9), [0.0, -0.1]);
        assert_eq!(s.zmp_offset(2.9), [0.0, 0.0]);
    }

    fn error_of(text: &str) -> String {
        Scenario::parse(text, "bad.toml")
            .expect_err("refused")
            .to_string()
    }

    #[test]
    fn errors_name_file_and_key() {
        let e = error_of(&GOOD.replace("steps = 4", "stpes = 4"));
        assert!(e.starts_with("bad.toml: walk"), "{e}");
        assert!(e.contains("stpes"), "{e}");
        let e = error_of(&GOOD.replace("k_cp = 2.5", "k_cp = 0.2"));
        assert!(e.contains("params.cp.k_cp"), "{e}");
        let e = error_of(&GOOD.replace("[-130.0, 0.0, 0.0]", "[-130.0, 0.0, 5.0]"));
        assert!(e.contains("disturbance[0].force_n"), "{e}");
        let e = error_of(&GOOD.replace("duration_s = 5.0", "duration_s = -1.0"));
        assert!(e.contains("duration_s"), "{e}");
        let e = error_of(&GOOD.replace("step_width_m = 0.22", "step_width_m = 0.5"));
        assert!(e.contains("walk.step_width_m"), "{e}");
        let e = error_of(&GOOD.replace("kind = \"push\"", "kind = \"shove\""));
        assert!(e.contains("disturbance"), "{e}");
        let e = error_of("name = \"x\"\nduration_s = [");
        assert!(e.contains("line"), "{e}");
        // Every message is one line.
        assert!(!e.contains('\n'));
    }
}
