//! Simulation scenarios (TOML, documented in docs/formats/scenario.md): the initial stance, the joint-target
//! script, pushes at the pelvis, debris on the ground, the simulator's parameter overrides and the
//! faults injected on the wire.

use std::path::Path;

use capstep_can::Frame;
use capstep_common::params::{Bound, ParamError, deserialize_table, parse_toml_table, range};
use serde::{Deserialize, Serialize};

use crate::params::SimParams;
use crate::script::ScriptConfig;

/// Longest scenario accepted \[s\].
pub const MAX_DURATION_S: f64 = 600.0;

/// Why a scenario file was refused. Displayed as one line naming the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// Path.
        file: String,
        /// OS error.
        source: std::io::Error,
    },
    /// A key is malformed, unknown, missing, or out of range.
    #[error("{file}: {key}: {message}")]
    Invalid {
        /// Path.
        file: String,
        /// Dotted key.
        key: String,
        /// Why.
        message: String,
    },
}

impl ScenarioError {
    /// The error of `file` for a refused parameter; `prefix` is the table the parameters sit in
    /// within the file ("" at the top, "params." for an overrides table).
    pub fn param(file: &str, prefix: &str, e: ParamError) -> Self {
        let (key, message) = match e {
            ParamError::Parse { key, message } => (key, message),
            ParamError::OutOfRange {
                key,
                value,
                allowed,
            } => (
                key.to_string(),
                format!("{value} is outside the allowed range {allowed}"),
            ),
            ParamError::Inconsistent { key, reason } => (key.to_string(), reason),
        };
        let key = if prefix.is_empty() || key.is_empty() {
            key
        } else {
            format!("{prefix}{key}")
        };
        Self::Invalid {
            file: file.to_string(),
            key,
            message,
        }
    }
}

/// The text of a scenario file and its name for errors.
///
/// # Errors
/// [`ScenarioError::Read`].
pub fn read_scenario_text(path: &Path) -> Result<(String, String), ScenarioError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
        file: file.clone(),
        source,
    })?;
    Ok((text, file))
}

/// The robot's initial state: standing still, soles flat.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    /// CoM height of the standing posture \[m\].
    pub com_height_m: f64,
    /// Lateral distance of each sole centre from the mid-line \[m\].
    pub half_width_m: f64,
}

/// Gait phase a push may wait for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Only the right sole carries load.
    RightSupport,
    /// Only the left sole carries load.
    LeftSupport,
    /// Both soles carry load.
    DoubleSupport,
}

/// A push at the pelvis.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Push {
    /// Force, world frame \[N\].
    pub force_n: [f64; 3],
    /// Earliest start \[s\].
    pub start_s: f64,
    /// How long it lasts \[s\].
    pub duration_s: f64,
    /// If given, the push starts at the first tick at or after `start_s` in this phase.
    #[serde(default)]
    pub phase: Option<Phase>,
}

/// Which foot debris goes under.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Foot {
    /// The right foot.
    Right,
    /// The left foot.
    Left,
}

/// A box put on the ground.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Debris {
    /// Side lengths x, y, z \[m\].
    pub size_m: [f64; 3],
    /// When it appears \[s\].
    pub at_s: f64,
    /// A fixed place (x, y) \[m\] ...
    #[serde(default)]
    pub position_m: Option<[f64; 2]>,
    /// ... or under this foot: where it is at `at_s` (in the air, about to land: the next
    /// footstep when walking in place), shifted by `offset_m`.
    #[serde(default)]
    pub under: Option<Foot>,
    /// Shift from the foot \[m\].
    #[serde(default)]
    pub offset_m: [f64; 2],
}

/// Everything a scenario adds to the world.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WorldEvents {
    /// Pushes in time order.
    pub pushes: Vec<Push>,
    /// Debris in time order.
    pub debris: Vec<Debris>,
}

/// Checks the initial state.
///
/// # Errors
/// [`ParamError`] naming the key.
pub fn validate_initial(i: &Initial) -> Result<(), ParamError> {
    use Bound::Closed;
    range(
        "initial.com_height_m",
        i.com_height_m,
        Closed(0.5),
        Closed(0.9),
        "m",
    )?;
    range(
        "initial.half_width_m",
        i.half_width_m,
        Closed(0.08),
        Closed(0.2),
        "m",
    )?;
    Ok(())
}

/// Checks the injected faults' times against a scenario of `duration_s`.
///
/// # Errors
/// [`ParamError`] naming the key (`faults.KEY`) and its range.
pub fn validate_faults(f: &Faults, duration_s: f64) -> Result<(), ParamError> {
    use Bound::{Closed, Open};
    range(
        "faults.restart_delay_s",
        f.restart_delay_s,
        Closed(0.0),
        Closed(10.0),
        "s",
    )?;
    range(
        "faults.silent_from_s",
        f.silent_from_s,
        Closed(0.0),
        Closed(duration_s),
        "s",
    )?;
    if let Some(stop) = f.commands_stop_s {
        range(
            "faults.commands_stop_s",
            stop,
            Closed(0.0),
            Closed(duration_s),
            "s",
        )?;
    }
    if let Some(resume) = f.commands_resume_s {
        let Some(stop) = f.commands_stop_s else {
            return Err(ParamError::Parse {
                key: "faults.commands_resume_s".into(),
                message: "needs faults.commands_stop_s".into(),
            });
        };
        range(
            "faults.commands_resume_s",
            resume,
            Open(stop),
            Closed(duration_s),
            "s",
        )?;
    }
    Ok(())
}

/// Checks pushes and debris against a scenario of `duration_s`.
///
/// # Errors
/// [`ParamError`] naming the entry (`push[k].key`, `debris[k].key`) and its range.
pub fn validate_events(e: &WorldEvents, duration_s: f64) -> Result<(), ParamError> {
    use Bound::{Closed, Open};
    // Keys of list elements are built only when a check fails.
    let check = |kind: &str, k: usize, field: &str, v: f64, lo: Bound, hi: Bound, unit: &str| {
        range("", v, lo, hi, unit).map_err(|e| match e {
            ParamError::OutOfRange { value, allowed, .. } => ParamError::Parse {
                key: format!("{kind}[{k}].{field}"),
                message: format!("{value}: allowed range is {allowed}"),
            },
            other => other,
        })
    };
    for (k, p) in e.pushes.iter().enumerate() {
        for (c, &f) in p.force_n.iter().enumerate() {
            check(
                "push",
                k,
                &format!("force_n[{c}]"),
                f,
                Closed(-2000.0),
                Closed(2000.0),
                "N",
            )?;
        }
        check(
            "push",
            k,
            "start_s",
            p.start_s,
            Closed(0.0),
            Closed(duration_s),
            "s",
        )?;
        check(
            "push",
            k,
            "duration_s",
            p.duration_s,
            Open(0.0),
            Closed(5.0),
            "s",
        )?;
    }
    if e.debris.len() > capstep_msg::MAX_OBSTACLES {
        return range(
            "debris",
            e.debris.len() as f64,
            Closed(0.0),
            Closed(capstep_msg::MAX_OBSTACLES as f64),
            "boxes",
        );
    }
    for (k, d) in e.debris.iter().enumerate() {
        for (c, &s) in d.size_m.iter().enumerate() {
            check(
                "debris",
                k,
                &format!("size_m[{c}]"),
                s,
                Closed(0.001),
                Closed(1.0),
                "m",
            )?;
        }
        check(
            "debris",
            k,
            "at_s",
            d.at_s,
            Closed(0.0),
            Closed(duration_s),
            "s",
        )?;
        match (d.position_m, d.under) {
            (Some(p), None) => {
                for (c, &v) in p.iter().enumerate() {
                    check(
                        "debris",
                        k,
                        &format!("position_m[{c}]"),
                        v,
                        Closed(-100.0),
                        Closed(100.0),
                        "m",
                    )?;
                }
            }
            (None, Some(_)) => {}
            _ => {
                return Err(ParamError::Parse {
                    key: format!("debris[{k}]"),
                    message: "give exactly one of position_m and under".into(),
                });
            }
        }
        for (c, &v) in d.offset_m.iter().enumerate() {
            check(
                "debris",
                k,
                &format!("offset_m[{c}]"),
                v,
                Closed(-0.5),
                Closed(0.5),
                "m",
            )?;
        }
    }
    Ok(())
}

impl WorldEvents {
    /// The push force at time `t` \[s\] given which soles carry load now; `started` remembers
    /// when each phase-triggered push began.
    pub fn force_at(&self, t: f64, phase: Phase, started: &mut [Option<f64>]) -> [f64; 3] {
        let mut f = [0.0; 3];
        for (k, p) in self.pushes.iter().enumerate() {
            if started[k].is_none() && t >= p.start_s && p.phase.is_none_or(|ph| ph == phase) {
                started[k] = Some(t);
            }
            if let Some(t0) = started[k]
                && t < t0 + p.duration_s
            {
                for c in 0..3 {
                    f[c] += p.force_n[c];
                }
            }
        }
        f
    }

    /// Impulse of each push [N s].
    pub fn impulses(&self) -> Vec<f64> {
        self.pushes
            .iter()
            .map(|p| p.force_n.iter().map(|f| f * f).sum::<f64>().sqrt() * p.duration_s)
            .collect()
    }
}

/// Faults put on the wire between the devices and can-io, for testing both ends (all off by
/// default).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Faults {
    /// Drop every n-th device frame (0: none).
    #[serde(default)]
    pub drop_every_nth_frame: u64,
    /// Set the last data byte of every n-th device frame to 0xff (0: none).
    #[serde(default)]
    pub corrupt_every_nth_frame: u64,
    /// Give every n-th device frame an id the DBC does not define (0: none).
    #[serde(default)]
    pub wrong_id_every_nth_frame: u64,
    /// Cut the last byte off every n-th device frame (0: none).
    #[serde(default)]
    pub truncate_every_nth_frame: u64,
    /// A drive (URDF joint name) that stops answering ...
    #[serde(default)]
    pub silent_drive: Option<String>,
    /// ... from this time on \[s\].
    #[serde(default)]
    pub silent_from_s: f64,
    /// The drive commands stop reaching the drives at this time \[s\] (their watchdogs fire) ...
    #[serde(default)]
    pub commands_stop_s: Option<f64>,
    /// ... until this time \[s\] (none: for good), as when can-io or the servo is restarted.
    #[serde(default)]
    pub commands_resume_s: Option<f64>,
    /// The wait before a process of the group that `capstep run` builds is restarted \[s\], as
    /// where a restart is slow (a loaded machine); 0 to 10.
    #[serde(default)]
    pub restart_delay_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SimScenarioFile {
    name: String,
    description: String,
    duration_s: f64,
    initial: Initial,
    #[serde(default)]
    script: Option<ScriptConfig>,
    #[serde(default)]
    walk: Option<capstep_common::footstep::WalkRequest>,
    #[serde(default)]
    walk_request: Vec<TimedWalkRequestFile>,
    #[serde(default)]
    params: toml::Table,
    #[serde(default)]
    sim: toml::Table,
    #[serde(default)]
    push: Vec<Push>,
    #[serde(default)]
    debris: Vec<Debris>,
    #[serde(default)]
    faults: Faults,
    #[serde(default)]
    ideal: Ideal,
}

/// Parts of the controller's world made ideal, one at a time, to measure what each costs the
/// robot (`[ideal]`; all off by default). Honoured where the whole stack runs in one process
/// (`capstep run --lockstep` or `--single-process`); a process group refuses them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct Ideal {
    /// The pattern generator takes the simulator's true CoM, feet and contacts instead of the
    /// estimator's (the log then carries that estimate, so the pattern generator still replays).
    #[serde(default)]
    pub state: bool,
    /// The servo moves each joint to its decided position in one tick, not at most at the
    /// joint's speed limit (the URDF's); its range and torque checks stay.
    #[serde(default)]
    pub servo_speed: bool,
}

impl Ideal {
    /// Whether anything is idealised.
    pub fn any(&self) -> bool {
        self.state || self.servo_speed
    }
}

/// A walk request sent to pattern-gen on `plan/walk` while the scenario runs, as an operator
/// would: `[[walk_request]]` with `at_s` and one of a `walk` table of the same shape as `[walk]`
/// (straight steps), a `velocity` table (`vx_mps`, `vy_mps`, `yaw_rate_rps`) or a `footsteps`
/// table (`frame = "world"` or `"support"`, and `footholds`, each `x_m`, `y_m`, `yaw_rad`,
/// `side`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TimedWalkRequest {
    /// Simulated time at which it is sent \[s\].
    pub at_s: f64,
    /// The walk asked for.
    pub walk: capstep_common::footstep::Walk,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TimedWalkRequestFile {
    at_s: f64,
    #[serde(default)]
    walk: Option<capstep_common::footstep::WalkRequest>,
    #[serde(default)]
    velocity: Option<capstep_common::footstep::VelocityCommand>,
    #[serde(default)]
    footsteps: Option<capstep_common::footstep::FootstepList>,
}

/// What drives the joints in a scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Driver {
    /// Scripted joint targets (`[script]`, open loop).
    Script(ScriptConfig),
    /// The walking controller: estimator, pattern generator, whole-body IK and servo (`[walk]`).
    Walk(capstep_common::footstep::WalkRequest),
}

/// A `capstep sim` scenario.
#[derive(Debug, Clone)]
pub struct SimScenario {
    /// Name.
    pub name: String,
    /// One line.
    pub description: String,
    /// Simulated time \[s\].
    pub duration_s: f64,
    /// Initial stance.
    pub initial: Initial,
    /// What drives the joints: a script of targets, or the walking controller.
    pub driver: Driver,
    /// The walking controller's parameters: the defaults with the file's `[params]` overrides.
    pub walking: capstep_common::params::WalkingParams,
    /// Simulator parameters (defaults with the scenario's `[sim]` overrides).
    pub params: SimParams,
    /// Pushes and debris.
    pub events: WorldEvents,
    /// Injected faults.
    pub faults: Faults,
    /// Idealised parts (one-process runs only).
    pub ideal: Ideal,
    /// Walk requests sent during the run, in time order (walking scenarios only); as messages,
    /// [`SimScenario::walk_commands`].
    pub walk_requests: Vec<TimedWalkRequest>,
    /// The file's text (recorded in the log's metadata).
    pub text: String,
}

impl SimScenario {
    /// The walk requests as the messages sent on `plan/walk`, with their times \[s\]: numbered
    /// from 1 in the file's order.
    pub fn walk_commands(&self) -> Vec<(f64, capstep_msg::WalkCommand)> {
        self.walk_requests
            .iter()
            .enumerate()
            .map(|(k, r)| (r.at_s, capstep_msg::walk_message(k as u64 + 1, &r.walk)))
            .collect()
    }

    /// Reads and validates a scenario file.
    ///
    /// # Errors
    /// [`ScenarioError`] naming the file and the key.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let (text, file) = read_scenario_text(path)?;
        Self::parse(&text, &file)
    }

    /// Parses and validates scenario text; `file` names it in errors.
    ///
    /// # Errors
    /// [`ScenarioError`] naming the file and the key.
    pub fn parse(text: &str, file: &str) -> Result<Self, ScenarioError> {
        let err = |e: ParamError| ScenarioError::param(file, "", e);
        let raw: SimScenarioFile = parse_toml_table(text)
            .and_then(deserialize_table)
            .map_err(err)?;
        capstep_common::params::range(
            "duration_s",
            raw.duration_s,
            capstep_common::params::Bound::Open(0.0),
            capstep_common::params::Bound::Closed(MAX_DURATION_S),
            "s",
        )
        .map_err(err)?;
        validate_initial(&raw.initial).map_err(err)?;
        let walking = capstep_common::params::WalkingParams::with_overrides(&raw.params)
            .map_err(|e| ScenarioError::param(file, "params.", e))?;
        let driver = match (raw.script, raw.walk) {
            (Some(s), None) => {
                s.validate().map_err(err)?;
                Driver::Script(s)
            }
            (None, Some(w)) => {
                capstep_common::footstep::FootstepPlan::new(&w, &walking).map_err(|e| {
                    ScenarioError::Invalid {
                        file: file.to_string(),
                        key: "walk".into(),
                        message: e.to_string(),
                    }
                })?;
                Driver::Walk(w)
            }
            _ => {
                return Err(ScenarioError::Invalid {
                    file: file.to_string(),
                    key: "script".into(),
                    message: "give exactly one of [script] (scripted joint targets) and [walk] (the walking controller)".into(),
                });
            }
        };
        let invalid = |key: String, message: String| ScenarioError::Invalid {
            file: file.to_string(),
            key,
            message,
        };
        if !raw.walk_request.is_empty() && !matches!(driver, Driver::Walk(_)) {
            return Err(invalid(
                "walk_request".into(),
                "walk requests need the walking controller ([walk])".into(),
            ));
        }
        // After the start: pattern-gen's first plans are of the walk it was started with.
        let mut previous = 0.0;
        let mut walk_requests = Vec::with_capacity(raw.walk_request.len());
        for (k, r) in raw.walk_request.into_iter().enumerate() {
            let in_order = if k == 0 {
                r.at_s > 0.0
            } else {
                r.at_s >= previous
            };
            if !(r.at_s.is_finite() && in_order && r.at_s <= raw.duration_s) {
                let d = raw.duration_s;
                let allowed = if k == 0 {
                    format!("(0, {d}]")
                } else {
                    format!("[{previous}, {d}]")
                };
                return Err(invalid(
                    format!("walk_request[{k}].at_s"),
                    format!(
                        "{}: allowed range is {allowed} s (in time order, within the run)",
                        r.at_s
                    ),
                ));
            }
            previous = r.at_s;
            use capstep_common::footstep::Walk;
            let walk = match (r.walk, r.velocity, r.footsteps) {
                (Some(w), None, None) => {
                    capstep_common::footstep::FootstepPlan::new(&w, &walking)
                        .map_err(|e| invalid(format!("walk_request[{k}].walk"), e.to_string()))?;
                    Walk::Steps(w)
                }
                (None, Some(v), None) => {
                    capstep_common::walk::check_velocity(&v, &walking).map_err(|e| {
                        invalid(format!("walk_request[{k}].velocity"), e.to_string())
                    })?;
                    Walk::Velocity(v)
                }
                (None, None, Some(list)) => {
                    // Where it is taken decides what it is checked against: pattern-gen checks
                    // it on arrival. Here only what holds anywhere.
                    let n = list.footholds.len();
                    if n == 0 || n > capstep_common::footstep::MAX_LIST_FOOTHOLDS {
                        return Err(invalid(
                            format!("walk_request[{k}].footsteps.footholds"),
                            format!(
                                "{n} footholds: allowed 1 to {}",
                                capstep_common::footstep::MAX_LIST_FOOTHOLDS
                            ),
                        ));
                    }
                    Walk::Footsteps(list)
                }
                _ => {
                    return Err(invalid(
                        format!("walk_request[{k}]"),
                        "give exactly one of walk (straight steps), velocity and footsteps".into(),
                    ));
                }
            };
            walk_requests.push(TimedWalkRequest { at_s: r.at_s, walk });
        }
        let params = SimParams::with_overrides(&raw.sim).map_err(err)?;
        let events = WorldEvents {
            pushes: raw.push,
            debris: raw.debris,
        };
        validate_events(&events, raw.duration_s).map_err(err)?;
        validate_faults(&raw.faults, raw.duration_s).map_err(err)?;
        Ok(Self {
            name: raw.name,
            description: raw.description,
            duration_s: raw.duration_s,
            initial: raw.initial,
            driver,
            walking,
            params,
            events,
            faults: raw.faults,
            ideal: raw.ideal,
            walk_requests,
            text: text.to_string(),
        })
    }
}

/// The wire between the devices and can-io: applies the scenario's faults to device frames.
pub struct Wire {
    faults: Faults,
    count: u64,
}

impl Wire {
    /// A wire with these faults.
    pub fn new(faults: Faults) -> Self {
        Self { faults, count: 0 }
    }

    /// The frame as it arrives, or None if it is lost.
    pub fn pass(&mut self, mut f: Frame) -> Option<Frame> {
        self.count += 1;
        let hit = |n: u64| n != 0 && self.count.is_multiple_of(n);
        let fl = &self.faults;
        if hit(fl.drop_every_nth_frame) {
            return None;
        }
        if hit(fl.corrupt_every_nth_frame) && !f.is_empty() {
            let n = f.len();
            f.data_mut()[n - 1] = 0xff;
        }
        if hit(fl.wrong_id_every_nth_frame) {
            f = Frame::from_bytes(0x7f0, f.data())?;
        }
        if hit(fl.truncate_every_nth_frame) && !f.is_empty() {
            f = Frame::from_bytes(f.id(), &f.data()[..f.len() - 1])?;
        }
        Some(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const WALKING: &str = r#"
name = "w"
description = "d"
duration_s = 5.0
[initial]
com_height_m = 0.77
half_width_m = 0.11
[walk]
steps = 4
step_length_m = 0.1
step_width_m = 0.22
first_swing = "left"
start_delay_s = 1.0
"#;

    fn request(at_s: f64, steps: u32, length: f64) -> String {
        format!(
            "[[walk_request]]\nat_s = {at_s:?}\nwalk = {{ steps = {steps}, step_length_m = {length:?}, \
             step_width_m = 0.22, first_swing = \"left\", start_delay_s = 0.0 }}\n"
        )
    }

    #[test]
    fn fault_times_are_checked_and_named() {
        let with = |f: &str| SimScenario::parse(&format!("{WALKING}[faults]\n{f}\n"), "w.toml");
        let s = with("commands_stop_s = 1.0\ncommands_resume_s = 1.5").expect("valid");
        assert_eq!(s.faults.commands_resume_s, Some(1.5));
        for (bad, key) in [
            ("commands_resume_s = 1.5", "faults.commands_resume_s"),
            (
                "commands_stop_s = 2.0\ncommands_resume_s = 1.5",
                "faults.commands_resume_s",
            ),
            ("commands_stop_s = -1.0", "faults.commands_stop_s"),
            ("commands_stop_s = nan", "faults.commands_stop_s"),
            ("silent_from_s = 9.0", "faults.silent_from_s"),
            ("restart_delay_s = -0.1", "faults.restart_delay_s"),
            ("restart_delay_s = 11.0", "faults.restart_delay_s"),
        ] {
            let e = with(bad).expect_err(bad);
            assert!(e.to_string().contains(key), "{bad}: {e}");
        }
    }

    #[test]
    fn walk_requests_are_checked_and_kept_in_order() {
        let text = format!("{WALKING}{}{}", request(2.0, 1, 0.0), request(3.0, 2, 0.05));
        let s = SimScenario::parse(&text, "w.toml").expect("valid");
        assert_eq!(s.walk_requests.len(), 2);
        assert_eq!(s.walk_requests[1].at_s, 3.0);
        assert!(
            matches!(&s.walk_requests[1].walk, capstep_common::footstep::Walk::Steps(w) if w.steps == 2)
        );
        // The other two forms, and a request of two forms at once.
        let velocity = "[[walk_request]]\nat_s = 2.0\nvelocity = { vx_mps = 0.1, vy_mps = 0.0, yaw_rate_rps = 0.1 }\n";
        let s = SimScenario::parse(&format!("{WALKING}{velocity}"), "w.toml").expect("valid");
        assert!(
            matches!(s.walk_requests[0].walk, capstep_common::footstep::Walk::Velocity(v) if v.yaw_rate_rps == 0.1)
        );
        let list = "[[walk_request]]\nat_s = 2.0\nfootsteps = { frame = \"support\", footholds = [{ x_m = 0.1, y_m = 0.22, yaw_rad = 0.1, side = \"left\" }] }\n";
        let s = SimScenario::parse(&format!("{WALKING}{list}"), "w.toml").expect("valid");
        assert!(
            matches!(&s.walk_requests[0].walk, capstep_common::footstep::Walk::Footsteps(l) if l.footholds.len() == 1)
        );
        let fast = velocity.replace("vx_mps = 0.1", "vx_mps = 0.9");
        let e = SimScenario::parse(&format!("{WALKING}{fast}"), "w.toml").expect_err("too fast");
        assert!(
            e.to_string().contains("walk_request[0].velocity")
                && e.to_string().contains("drive.forward_max_mps"),
            "{e}"
        );
        let both = velocity.replace("\nvelocity", "\nfootsteps = { footholds = [] }\nvelocity");
        let e = SimScenario::parse(&format!("{WALKING}{both}"), "w.toml").expect_err("two forms");
        assert!(e.to_string().contains("exactly one of"), "{e}");
        for (bad, key) in [
            (
                format!("{}{}", request(3.0, 1, 0.0), request(2.0, 1, 0.0)),
                "walk_request[1].at_s",
            ),
            (request(6.0, 1, 0.0), "walk_request[0].at_s"),
            (request(0.0, 1, 0.0), "allowed range is (0, 5] s"),
            (request(2.0, 1, 0.9), "walk_request[0]"),
        ] {
            let e = SimScenario::parse(&format!("{WALKING}{bad}"), "w.toml").expect_err("bad");
            assert!(e.to_string().contains(key), "{e}");
        }
        let scripted = WALKING.replace(
            "[walk]\nsteps = 4\nstep_length_m = 0.1\nstep_width_m = 0.22\nfirst_swing = \"left\"\nstart_delay_s = 1.0\n",
            "[script]\nkind = \"stand\"\nstart_s = 1.0\nshift_s = 1.5\nlift_s = 0.6\nhold_s = 0.6\nstep_height_m = 0.05\n",
        );
        let e = SimScenario::parse(&format!("{scripted}{}", request(2.0, 1, 0.0)), "w.toml")
            .expect_err("no walk");
        assert!(e.to_string().contains("walk_request"), "{e}");
    }

    #[test]
    fn pushes_wait_for_their_phase_and_bad_entries_are_named() {
        let e = WorldEvents {
            pushes: vec![Push {
                force_n: [-100.0, 0.0, 0.0],
                start_s: 1.0,
                duration_s: 0.2,
                phase: Some(Phase::LeftSupport),
            }],
            debris: Vec::new(),
        };
        let mut started = [None];
        assert_eq!(
            e.force_at(1.1, Phase::DoubleSupport, &mut started),
            [0.0; 3]
        );
        assert_eq!(e.force_at(1.3, Phase::LeftSupport, &mut started)[0], -100.0);
        assert_eq!(
            e.force_at(1.45, Phase::DoubleSupport, &mut started)[0],
            -100.0
        );
        assert_eq!(e.force_at(1.51, Phase::DoubleSupport, &mut started)[0], 0.0);
        assert!((e.impulses()[0] - 20.0).abs() < 1e-12);
        validate_events(&e, 10.0).expect("valid");
        let mut bad = e.clone();
        bad.pushes[0].duration_s = 0.0;
        let err = validate_events(&bad, 10.0).expect_err("duration");
        assert!(err.to_string().contains("push[0].duration_s"), "{err}");
        let both = WorldEvents {
            pushes: Vec::new(),
            debris: vec![Debris {
                size_m: [0.1, 0.1, 0.02],
                at_s: 1.0,
                position_m: Some([0.0, 0.0]),
                under: Some(Foot::Left),
                offset_m: [0.0; 2],
            }],
        };
        let err = validate_events(&both, 10.0).expect_err("both");
        assert!(err.to_string().contains("debris[0]"), "{err}");
    }
}
