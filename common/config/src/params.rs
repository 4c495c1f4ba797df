//! Walking-controller parameters: one struct per component, parsed from TOML with serde and
//! validated with messages that name the key and the allowed range.
//!
//! The single default configuration is `common/config/walking.toml` (Table 1 of the paper); it is
//! embedded at compile time so that every binary and test reads the same file. A scenario or launch
//! profile may override individual keys with a table of the same shape ([`WalkingParams::with_overrides`]).

use serde::{Deserialize, Serialize};

/// The default configuration file, embedded. Its values are Table 1 of the paper where it has them.
pub const DEFAULT_WALKING_TOML: &str = include_str!("../walking.toml");

/// Why a configuration was refused. Every variant names the offending key as a dotted path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// The TOML text could not be parsed, or a key is unknown, missing or of the wrong type.
    #[error("{key}: {message}")]
    Parse {
        /// Dotted path of the key (empty when the text itself is malformed).
        key: String,
        /// What the parser said.
        message: String,
    },
    /// A value lies outside its allowed range.
    #[error("{key} = {value}: allowed range is {allowed}")]
    OutOfRange {
        /// Dotted path of the key.
        key: &'static str,
        /// The refused value.
        value: f64,
        /// The allowed range, written as an interval with units.
        allowed: String,
    },
    /// Values that are each in range but contradict each other.
    #[error("{key}: {reason}")]
    Inconsistent {
        /// Dotted path of the key that has to change.
        key: &'static str,
        /// Why.
        reason: String,
    },
}

/// Physical model of the robot as the pattern generator sees it (LIPM, eq. 2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelParams {
    /// Total mass M \[kg\].
    pub mass_kg: f64,
    /// Constant CoM height h \[m\].
    pub com_height_m: f64,
    /// Gravity g [m/s^2].
    pub gravity_mps2: f64,
    /// How far the swing foot's horizontal acceleration `a` moves the centroidal moment pivot,
    /// which drives the CoM, from the ZMP: by `-k a` (not in the paper, whose LIPM has massless
    /// legs; a two-mass model gives `k = m_leg (h - z_leg) / (M g)`) [s^2]. 0 for a plant without
    /// legs of its own.
    pub swing_leg_cmp_gain_s2: f64,
}

impl ModelParams {
    /// Natural frequency of the pendulum, omega = sqrt(g / h) [1/s] (eq. 15).
    pub fn omega(&self) -> f64 {
        (self.gravity_mps2 / self.com_height_m).sqrt()
    }
}

/// Gait timing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingParams {
    /// Period of the pattern-generator tick \[s\] (200 Hz).
    pub control_period_s: f64,
    /// Single-support time T_SSP \[s\].
    pub single_support_s: f64,
    /// Double-support time T_DSP \[s\].
    pub double_support_s: f64,
    /// Whether a push may move the next touchdown to after a single support from
    /// `single_support_min_s` to T_SSP (the pattern generator's step timing); off, every step
    /// keeps T_SSP. Either way a step the timing has not moved may land later by
    /// `swing.max_delay_s`.
    pub adaptation: bool,
    /// Shortest single support a retimed step may have \[s\].
    pub single_support_min_s: f64,
    /// How far inside its step limits (and its swing's reach) the timing puts the step that the
    /// capture point needs \[m\].
    pub step_margin_m: f64,
}

impl TimingParams {
    /// One step: T_SSP + T_DSP \[s\].
    pub fn step_period_s(&self) -> f64 {
        self.single_support_s + self.double_support_s
    }
}

/// The MPC of eq. 9-14.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MpcParams {
    /// Sampling interval Ts of the prediction model \[s\] (eq. 5).
    pub sample_time_s: f64,
    /// Horizon N, in samples (eq. 6-8).
    pub horizon_steps: usize,
    /// Weight alpha of the CoM velocity (eq. 9).
    pub alpha: f64,
    /// Weight beta of the ZMP tracking error (eq. 9).
    pub beta: f64,
    /// Weight gamma of the CoM jerk (eq. 9).
    pub gamma: f64,
    /// Weight mu of the footstep variations (eq. 11).
    pub mu: f64,
    /// Number m of future footholds the MPC may move (eq. 11).
    pub adjustable_steps: usize,
    /// When false the footholds are fixed (dF = 0): the plain ZMP-constrained MPC of Figure 4.
    pub footstep_adjustment: bool,
    /// Length l of the allowed ZMP region around the reference ZMP \[m\] (eq. 12, S = l/2).
    pub zmp_region_length_m: f64,
    /// Bound consecutive adjustable footholds too, not only support -> next (extends eq. 14).
    pub chain_step_limits: bool,
    /// Weight kappa of a terminal term `kappa/2 (xi_N - xi_ref(t_N))^2` added to eq. 9: the capture
    /// point at the last sample on its reference (not in the paper; 0 leaves eq. 9 as written).
    pub terminal_cp_weight: f64,
    /// Whether the terminal term's target moves with the footstep variations (`xi_ref(t_N)` of
    /// the adjusted footholds, affine in dF) or stays at the unmoved footholds' reference.
    pub terminal_cp_follows_footholds: bool,
    /// The QP solver of each tick.
    pub solver: QpSolverKind,
    /// Iteration bound of one solve (active-set changes, or Clarabel's interior-point steps).
    pub solver_max_iterations: u32,
    /// Wall-time bound of one solve in the pattern-gen process \[s\]: a solve still running then
    /// stops and the tick falls back to the last plan. Runs without a wall clock (lockstep,
    /// replay, `capstep pattern`) bound the iterations only, so they stay deterministic.
    pub solver_time_limit_s: f64,
    /// Where each tick's MPC starts: the measured CoM (`measured`), or the previous plan at this
    /// instant (`plan`), the measured capture-point error then acting through the desired ZMP
    /// only (eq. 19-20), as on a position-controlled robot that follows its pattern.
    pub initial_state: InitialState,
    /// Per axis (x, y): whether the plan is made to carry the measured divergence. Where the
    /// plan's capture point and the measured one differ by more than
    /// `plan_follows_cp_dead_zone_m`, the plan's velocity is moved so that the excess is the
    /// plan's (eq. 15-17), and the ZMP region of every sample whose support is fixed is the sole
    /// less `support_sole_margin_m` instead of `zmp_region_length_m`, so that the pattern itself
    /// uses the ankle against that divergence and the footholds still move are placed for it.
    pub plan_follows_cp: [bool; 2],
    /// Dead zone of the plan's capture point against the measured one \[m\].
    pub plan_follows_cp_dead_zone_m: f64,
    /// Cut-off of the low-pass on the measured capture point that the plan takes in \[Hz\]: a
    /// spike of the estimate is not a divergence to set a foothold by.
    pub plan_follows_cp_cutoff_hz: f64,
    /// Margin inside the sole's edge of the ZMP region of a fixed support \[m\].
    pub support_sole_margin_m: f64,
    /// Per axis (x, y): whether a foothold's variation beyond `cp.dead_zone_m` (a recovery
    /// step's), once it is fixed, moves the references of the footholds after it by as much, so
    /// that the walk goes on from where the foot was put instead of stepping back to the path it
    /// was planned on (whose cost, eq. 23, would pull the next footholds, and the terminal
    /// capture point, back against the push).
    pub reanchor_footholds: [bool; 2],
}

/// The QP solver of the MPC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum QpSolverKind {
    /// The warm-started dual active-set method of `capstep_common::qp`.
    ActiveSet,
    /// Clarabel's interior-point method (the reference).
    Clarabel,
}

impl QpSolverKind {
    /// The name used in the configuration, plans and summaries.
    pub fn name(self) -> &'static str {
        match self {
            QpSolverKind::ActiveSet => "active-set",
            QpSolverKind::Clarabel => "clarabel",
        }
    }
}

/// Where the MPC of each tick starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialState {
    /// From the estimated CoM position and velocity (an ideal plant: the LIPM loop).
    Measured,
    /// From the previous plan at this instant (a robot that tracks its pattern).
    Plan,
}

/// Kinematic step limits of eq. 14, between the support foot and the next foothold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepLimitParams {
    /// Lmin: smallest lateral distance between the feet \[m\].
    pub lateral_min_m: f64,
    /// Lmax: largest lateral distance between the feet \[m\].
    pub lateral_max_m: f64,
    /// Smallest forward distance of the next foothold from the support foot \[m\] (negative: behind).
    pub sagittal_min_m: f64,
    /// Largest forward distance of the next foothold from the support foot \[m\].
    pub sagittal_max_m: f64,
    /// Largest change of a foot's yaw from its lift-off to its landing \[rad\].
    pub yaw_step_max_rad: f64,
    /// Largest yaw of the landing foot against the support foot with the toes apart \[rad\]: the
    /// left foot turned to the left of the right one, or the right to the right of the left.
    pub yaw_out_max_rad: f64,
    /// Largest yaw of the landing foot against the support foot with the toes together \[rad\],
    /// where the soles' front ends meet first.
    pub yaw_in_max_rad: f64,
}

/// Capture-point control (eq. 18-20) and the CP-error filter (section 3.6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CpParams {
    /// Whether the CP error drives the desired ZMP at all. Off reproduces the paper's Figure 7,
    /// where the MPC tracks the reference plus an injected offset only.
    pub feedback: bool,
    /// Gain k_cp of eq. 19, > 1.
    pub k_cp: f64,
    /// Half-width of the dead zone on the CP error \[m\].
    pub dead_zone_m: f64,
    /// Cut-off of the first-order low-pass filter on the CP error \[Hz\].
    pub filter_cutoff_hz: f64,
    /// With no state estimate for longer than this \[s\], pattern-gen plans from its last plan
    /// without measured CP feedback (and says so in its plans: `estimate_seq` 0).
    pub max_estimate_age_s: f64,
}

/// Swing-foot trajectory (section 3.4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwingParams {
    /// Share rho of T_SSP spent lifting; landing takes (1 - rho) T_SSP.
    pub rho: f64,
    /// The horizontal target is frozen for this long before touchdown \[s\].
    pub freeze_s: f64,
    /// Apex height of the swing foot above its start \[m\].
    pub height_m: f64,
    /// Largest horizontal acceleration a re-targeted swing may plan [m/s^2]: bounds where the
    /// MPC may still move the swinging foot's foothold, so a late change is never a jolt.
    pub max_acceleration_mps2: f64,
    /// Downward speed of the swing foot at its planned touchdown [m/s]: the landing meets the
    /// ground then, not while it creeps the last millimetres.
    pub touchdown_speed_mps: f64,
    /// While coming down, the foot keeps at least this slope times its horizontal distance to
    /// the target above the ground (at most the apex height): a target moved late is approached
    /// from above, not dragged along the floor.
    pub clearance_slope: f64,
    /// Longest a touchdown may be put off \[s\]: while the swing cannot reach the foothold the MPC
    /// asks for, the step waits, one control period per tick, up to this much in all (0: steps
    /// at their planned times).
    pub max_delay_s: f64,
    /// A swing foot that measures more than `estimator.contact_on_n` while its planned sole is
    /// still higher than this above the ground has landed early, on something the plan did not
    /// know (debris): its descent stops where it met it, and it keeps that height until the plan
    /// lifts it higher \[m\] (0: the plan's height throughout).
    pub early_contact_height_m: f64,
}

/// Sole geometry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FootParams {
    /// Sole length along x \[m\].
    pub length_m: f64,
    /// Sole width along y \[m\].
    pub width_m: f64,
}

impl FootParams {
    /// Half size of the sole along an axis \[m\].
    pub fn half_extent(&self, axis: crate::Axis) -> f64 {
        match axis {
            crate::Axis::X => 0.5 * self.length_m,
            crate::Axis::Y => 0.5 * self.width_m,
        }
    }
}

/// Damping stabilizer of eq. 25.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StabilizerParams {
    /// k_damping of eq. 25 for the feet's force difference [m/(N s)].
    pub force_damping_gain: f64,
    /// k_damping of eq. 25 for the ankle torques [rad/(N m s)].
    pub torque_damping_gain: f64,
    /// T_r of the support leg \[s\].
    pub recovery_time_support_s: f64,
    /// T_r of the swing leg \[s\].
    pub recovery_time_swing_s: f64,
}

/// The state estimator (section 3.6): its filters and the contact detection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Time constant of the accelerometer's tilt correction of the integrated gyro \[s\].
    pub tilt_time_constant_s: f64,
    /// Vertical force above which a foot is in contact \[N\] ...
    pub contact_on_n: f64,
    /// ... and below which it is not any more \[N\] (hysteresis).
    pub contact_off_n: f64,
    /// Cut-off of the CoM velocity low-pass \[Hz\].
    pub velocity_cutoff_hz: f64,
    /// With no joint sample for longer than this \[s\], the estimator publishes nothing (its
    /// estimate would describe a robot it no longer measures).
    pub max_joint_age_s: f64,
}

/// Every parameter of the walking controller. Build it with [`WalkingParams::paper`],
/// [`WalkingParams::from_toml_str`] or [`WalkingParams::with_overrides`]; all of them validate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WalkingParams {
    /// Robot model.
    pub model: ModelParams,
    /// Gait timing.
    pub timing: TimingParams,
    /// MPC.
    pub mpc: MpcParams,
    /// Step limits.
    pub step_limits: StepLimitParams,
    /// Capture-point control.
    pub cp: CpParams,
    /// Swing foot.
    pub swing: SwingParams,
    /// Sole.
    pub foot: FootParams,
    /// Stabilizer.
    pub stabilizer: StabilizerParams,
    /// State estimator.
    pub estimator: EstimatorConfig,
    /// Velocity commands and how they become footholds.
    pub drive: DriveParams,
}

/// Velocity commands (`plan/walk`, teleop): their limits, how fast the steps may follow a change,
/// and how long one holds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveParams {
    /// Largest forward speed [m/s].
    pub forward_max_mps: f64,
    /// Largest backward speed [m/s].
    pub backward_max_mps: f64,
    /// Largest sideways speed, either way [m/s].
    pub lateral_max_mps: f64,
    /// Largest turning rate, either way [rad/s].
    pub yaw_rate_max_rps: f64,
    /// How fast the walk's speed may follow a command, per axis [m/s^2].
    pub acceleration_mps2: f64,
    /// How fast its turning rate may follow [rad/s^2].
    pub yaw_acceleration_rps2: f64,
    /// A command holds this long after it came; then the robot stops \[s\].
    pub command_timeout_s: f64,
    /// The feet's lateral distance while driven \[m\].
    pub step_width_m: f64,
    /// Standing time before the first weight shift of a velocity walk or a footstep list taken
    /// standing \[s\].
    pub start_delay_s: f64,
}

impl WalkingParams {
    /// The `[drive]` limits, each within what one step of the step limits can take at the
    /// gait's period, so that no command the limits accept asks for a step they refuse.
    fn validate_drive(&self) -> Result<(), ParamError> {
        use Bound::{Closed, Open};
        let d = &self.drive;
        let s = &self.step_limits;
        let period = self.timing.step_period_s();
        // Sideways and turning move only the leading foot's step: two periods' worth at once.
        let speeds = [
            (
                "drive.forward_max_mps",
                d.forward_max_mps,
                s.sagittal_max_m.max(0.0) / period,
                "m/s",
            ),
            (
                "drive.backward_max_mps",
                d.backward_max_mps,
                (-s.sagittal_min_m).max(0.0) / period,
                "m/s",
            ),
            (
                "drive.lateral_max_mps",
                d.lateral_max_mps,
                (s.lateral_max_m - d.step_width_m).max(0.0) / (2.0 * period),
                "m/s",
            ),
            (
                "drive.yaw_rate_max_rps",
                d.yaw_rate_max_rps,
                s.yaw_out_max_rad.min(s.yaw_step_max_rad) / (2.0 * period),
                "rad/s",
            ),
        ];
        for (key, v, most, unit) in speeds {
            // A limit exactly one step's worth is allowed, whatever the rounding of the division.
            range(key, v, Closed(0.0), Closed(most + 1e-12), unit)?;
        }
        range(
            "drive.step_width_m",
            d.step_width_m,
            Closed(s.lateral_min_m),
            Closed(s.lateral_max_m),
            "m (step_limits.lateral_min_m..lateral_max_m)",
        )?;
        range(
            "drive.acceleration_mps2",
            d.acceleration_mps2,
            Open(0.0),
            Closed(10.0),
            "m/s^2",
        )?;
        range(
            "drive.yaw_acceleration_rps2",
            d.yaw_acceleration_rps2,
            Open(0.0),
            Closed(10.0),
            "rad/s^2",
        )?;
        range(
            "drive.start_delay_s",
            d.start_delay_s,
            Closed(0.0),
            Closed(10.0),
            "s",
        )?;
        range(
            "drive.command_timeout_s",
            d.command_timeout_s,
            Closed(self.timing.control_period_s),
            Closed(60.0),
            "s",
        )?;
        Ok(())
    }
}

/// Largest horizon accepted, in samples: bounds the QP size and so the solve time.
pub const MAX_HORIZON_STEPS: usize = 60;
/// Largest number of adjustable footholds accepted.
pub const MAX_ADJUSTABLE_STEPS: usize = 4;

impl WalkingParams {
    /// The default configuration (`common/config/walking.toml`).
    pub fn paper() -> Self {
        // The embedded file is checked by the unit test `default_file_parses_and_validates`.
        Self::from_toml_str(DEFAULT_WALKING_TOML)
            .expect("embedded common/config/walking.toml is valid")
    }

    /// Parses and validates a complete configuration.
    pub fn from_toml_str(text: &str) -> Result<Self, ParamError> {
        Self::from_table(parse_toml_table(text)?)
    }

    /// The default configuration with some keys replaced by `overrides`, a table of the same shape
    /// (for example `{ cp = { k_cp = 3.0 } }`). Unknown keys are refused.
    pub fn with_overrides(overrides: &toml::Table) -> Result<Self, ParamError> {
        let mut base = parse_toml_table(DEFAULT_WALKING_TOML)?;
        merge_tables(&mut base, overrides, "")?;
        Self::from_table(base)
    }

    /// The default configuration with the keys of the TOML text `overrides` replaced (a scenario's
    /// `[params]`, or a complete configuration).
    pub fn with_overrides_str(overrides: &str) -> Result<Self, ParamError> {
        Self::with_overrides(&parse_toml_table(overrides)?)
    }

    /// The configuration as TOML text that [`WalkingParams::from_toml_str`] reads back to the same
    /// value (to hand to another process, or to store with a log).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("walking parameters are plain numbers, booleans and strings")
    }

    fn from_table(table: toml::Table) -> Result<Self, ParamError> {
        let params: WalkingParams = deserialize_table(table)?;
        params.validate()?;
        Ok(params)
    }

    /// Checks every value against its allowed range and the values against each other.
    pub fn validate(&self) -> Result<(), ParamError> {
        use Bound::{Closed, Open};
        let m = &self.model;
        range("model.mass_kg", m.mass_kg, Open(0.0), Closed(1000.0), "kg")?;
        range(
            "model.com_height_m",
            m.com_height_m,
            Open(0.05),
            Closed(3.0),
            "m",
        )?;
        range(
            "model.gravity_mps2",
            m.gravity_mps2,
            Open(0.0),
            Closed(30.0),
            "m/s^2",
        )?;
        range(
            "model.swing_leg_cmp_gain_s2",
            m.swing_leg_cmp_gain_s2,
            Closed(0.0),
            Closed(0.05),
            "s^2",
        )?;

        let t = &self.timing;
        range(
            "timing.control_period_s",
            t.control_period_s,
            Closed(0.0005),
            Closed(0.05),
            "s",
        )?;
        range(
            "timing.single_support_s",
            t.single_support_s,
            Closed(0.1),
            Closed(5.0),
            "s",
        )?;
        range(
            "timing.double_support_s",
            t.double_support_s,
            Closed(0.0),
            Closed(2.0),
            "s",
        )?;
        range(
            "timing.step_margin_m",
            t.step_margin_m,
            Closed(0.0),
            Closed(0.2),
            "m",
        )?;

        let c = &self.mpc;
        range(
            "mpc.sample_time_s",
            c.sample_time_s,
            Closed(0.005),
            Closed(0.5),
            "s",
        )?;
        range(
            "mpc.horizon_steps",
            c.horizon_steps as f64,
            Closed(2.0),
            Closed(MAX_HORIZON_STEPS as f64),
            "samples",
        )?;
        range("mpc.alpha", c.alpha, Closed(0.0), Closed(1e12), "")?;
        range("mpc.beta", c.beta, Open(0.0), Closed(1e12), "")?;
        range("mpc.gamma", c.gamma, Open(0.0), Closed(1e12), "")?;
        range("mpc.mu", c.mu, Open(0.0), Closed(1e14), "")?;
        range(
            "mpc.terminal_cp_weight",
            c.terminal_cp_weight,
            Closed(0.0),
            Closed(1e12),
            "",
        )?;
        range(
            "mpc.solver_max_iterations",
            f64::from(c.solver_max_iterations),
            Closed(1.0),
            Closed(10_000.0),
            "iterations",
        )?;
        range(
            "mpc.solver_time_limit_s",
            c.solver_time_limit_s,
            Closed(1e-5),
            Closed(t.control_period_s),
            "s",
        )?;
        range(
            "mpc.adjustable_steps",
            c.adjustable_steps as f64,
            Closed(0.0),
            Closed(MAX_ADJUSTABLE_STEPS as f64),
            "footholds",
        )?;
        range(
            "mpc.zmp_region_length_m",
            c.zmp_region_length_m,
            Open(0.0),
            Closed(1.0),
            "m",
        )?;
        range(
            "mpc.plan_follows_cp_dead_zone_m",
            c.plan_follows_cp_dead_zone_m,
            Closed(0.0),
            Closed(1.0),
            "m",
        )?;
        // Below the tick's Nyquist frequency (LowPass refuses more).
        range(
            "mpc.plan_follows_cp_cutoff_hz",
            c.plan_follows_cp_cutoff_hz,
            Open(0.0),
            Open(0.5 / t.control_period_s),
            "Hz",
        )?;
        let ratio = c.sample_time_s / t.control_period_s;
        if ratio < 1.0 - 1e-9 || (ratio - ratio.round()).abs() > 1e-6 {
            return Err(ParamError::Inconsistent {
                key: "mpc.sample_time_s",
                reason: format!(
                    "{} s must be a whole multiple of timing.control_period_s = {} s",
                    c.sample_time_s, t.control_period_s
                ),
            });
        }

        let s = &self.step_limits;
        range(
            "step_limits.lateral_min_m",
            s.lateral_min_m,
            Closed(0.0),
            Closed(2.0),
            "m",
        )?;
        range(
            "step_limits.lateral_max_m",
            s.lateral_max_m,
            Open(0.0),
            Closed(2.0),
            "m",
        )?;
        range(
            "step_limits.sagittal_min_m",
            s.sagittal_min_m,
            Closed(-2.0),
            Closed(2.0),
            "m",
        )?;
        range(
            "step_limits.sagittal_max_m",
            s.sagittal_max_m,
            Closed(-2.0),
            Closed(2.0),
            "m",
        )?;
        if s.lateral_max_m <= s.lateral_min_m {
            return Err(ParamError::Inconsistent {
                key: "step_limits.lateral_max_m",
                reason: format!(
                    "must exceed step_limits.lateral_min_m = {}",
                    s.lateral_min_m
                ),
            });
        }
        if s.sagittal_max_m <= s.sagittal_min_m {
            return Err(ParamError::Inconsistent {
                key: "step_limits.sagittal_max_m",
                reason: format!(
                    "must exceed step_limits.sagittal_min_m = {}",
                    s.sagittal_min_m
                ),
            });
        }

        for (key, v) in [
            ("step_limits.yaw_step_max_rad", s.yaw_step_max_rad),
            ("step_limits.yaw_out_max_rad", s.yaw_out_max_rad),
            ("step_limits.yaw_in_max_rad", s.yaw_in_max_rad),
        ] {
            range(key, v, Closed(0.0), Closed(1.0), "rad")?;
        }
        self.validate_drive()?;

        let p = &self.cp;
        range("cp.k_cp", p.k_cp, Open(1.0), Closed(20.0), "")?;
        range(
            "cp.dead_zone_m",
            p.dead_zone_m,
            Closed(0.0),
            Closed(0.5),
            "m",
        )?;
        // The Nyquist limit of the 200 Hz tick bounds the cut-off.
        let nyquist = 0.5 / t.control_period_s;
        range(
            "cp.filter_cutoff_hz",
            p.filter_cutoff_hz,
            Open(0.0),
            Open(nyquist),
            "Hz",
        )?;
        // At least one control period, at most a second.
        range(
            "cp.max_estimate_age_s",
            p.max_estimate_age_s,
            Closed(t.control_period_s),
            Closed(1.0),
            "s",
        )?;

        let w = &self.swing;
        range("swing.rho", w.rho, Open(0.0), Open(1.0), "")?;
        // At least one tick: a target frozen for less would move within the last control period,
        // and the swing's re-planned quintic would span next to no time.
        range(
            "swing.freeze_s",
            w.freeze_s,
            Closed(t.control_period_s),
            Open(t.single_support_s),
            "s",
        )?;
        range("swing.height_m", w.height_m, Closed(0.0), Closed(0.5), "m")?;
        range(
            "swing.max_acceleration_mps2",
            w.max_acceleration_mps2,
            Open(0.0),
            Closed(1000.0),
            "m/s^2",
        )?;
        range(
            "swing.touchdown_speed_mps",
            w.touchdown_speed_mps,
            Closed(0.0),
            Closed(1.0),
            "m/s",
        )?;
        range(
            "swing.clearance_slope",
            w.clearance_slope,
            Closed(0.0),
            Closed(10.0),
            "",
        )?;
        range(
            "swing.early_contact_height_m",
            w.early_contact_height_m,
            Closed(0.0),
            Closed(w.height_m),
            "m (at most swing.height_m)",
        )?;
        range(
            "swing.max_delay_s",
            w.max_delay_s,
            Closed(0.0),
            Closed(t.single_support_s),
            "s",
        )?;
        // The freeze and one tick must fit in the shortest swing, which may not exceed T_SSP;
        // only a timing that adapts uses it.
        if t.adaptation {
            range(
                "timing.single_support_min_s",
                t.single_support_min_s,
                Open(w.freeze_s + t.control_period_s),
                Closed(t.single_support_s),
                "s (above swing.freeze_s plus one control period, at most timing.single_support_s)",
            )?;
        }

        let f = &self.foot;
        range("foot.length_m", f.length_m, Open(0.0), Closed(1.0), "m")?;
        range("foot.width_m", f.width_m, Open(0.0), Closed(1.0), "m")?;
        // A region of a fixed support is the sole less this margin, in both axes.
        range(
            "mpc.support_sole_margin_m",
            self.mpc.support_sole_margin_m,
            Closed(0.0),
            Open(0.5 * f.length_m.min(f.width_m)),
            "m",
        )?;

        let b = &self.stabilizer;
        range(
            "stabilizer.force_damping_gain",
            b.force_damping_gain,
            Closed(0.0),
            Closed(0.1),
            "m/(N s)",
        )?;
        range(
            "stabilizer.torque_damping_gain",
            b.torque_damping_gain,
            Closed(0.0),
            Closed(10.0),
            "rad/(N m s)",
        )?;
        range(
            "stabilizer.recovery_time_support_s",
            b.recovery_time_support_s,
            Open(0.0),
            Closed(100.0),
            "s",
        )?;
        range(
            "stabilizer.recovery_time_swing_s",
            b.recovery_time_swing_s,
            Open(0.0),
            Closed(100.0),
            "s",
        )?;

        let e = &self.estimator;
        range(
            "estimator.tilt_time_constant_s",
            e.tilt_time_constant_s,
            Open(0.0),
            Closed(1000.0),
            "s",
        )?;
        range(
            "estimator.contact_on_n",
            e.contact_on_n,
            Open(0.0),
            Closed(5000.0),
            "N",
        )?;
        range(
            "estimator.contact_off_n",
            e.contact_off_n,
            Closed(0.0),
            Closed(5000.0),
            "N",
        )?;
        if e.contact_off_n >= e.contact_on_n {
            return Err(ParamError::Inconsistent {
                key: "estimator.contact_off_n",
                reason: format!(
                    "{} N must be below estimator.contact_on_n = {} N (the hysteresis)",
                    e.contact_off_n, e.contact_on_n
                ),
            });
        }
        // Below the Nyquist frequency of the 1 kHz samples, with room for the filter.
        range(
            "estimator.velocity_cutoff_hz",
            e.velocity_cutoff_hz,
            Open(0.0),
            Closed(200.0),
            "Hz",
        )?;
        // At least one 1 kHz tick, at most a second.
        range(
            "estimator.max_joint_age_s",
            e.max_joint_age_s,
            Closed(0.001),
            Closed(1.0),
            "s",
        )?;
        Ok(())
    }
}

/// One end of an allowed interval.
#[derive(Debug, Clone, Copy)]
pub enum Bound {
    /// The end itself is allowed.
    Closed(f64),
    /// The end itself is not allowed.
    Open(f64),
}

/// Checks `lo <= value <= hi` (or strict, per bound) and that `value` is finite.
pub fn range(
    key: &'static str,
    value: f64,
    lo: Bound,
    hi: Bound,
    unit: &str,
) -> Result<(), ParamError> {
    let ok_lo = match lo {
        Bound::Closed(l) => value >= l,
        Bound::Open(l) => value > l,
    };
    let ok_hi = match hi {
        Bound::Closed(h) => value <= h,
        Bound::Open(h) => value < h,
    };
    if value.is_finite() && ok_lo && ok_hi {
        return Ok(());
    }
    let (lb, l) = match lo {
        Bound::Closed(l) => ('[', l),
        Bound::Open(l) => ('(', l),
    };
    let (hb, h) = match hi {
        Bound::Closed(h) => (']', h),
        Bound::Open(h) => (')', h),
    };
    let unit = if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    };
    Err(ParamError::OutOfRange {
        key,
        value,
        allowed: format!("{lb}{l}, {h}{hb}{unit}"),
    })
}

/// Parses TOML text into a table; a syntax error is reported as `line N` with the parser's message.
pub fn parse_toml_table(text: &str) -> Result<toml::Table, ParamError> {
    text.parse().map_err(|e: toml::de::Error| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].lines().count().max(1))
            .unwrap_or(0);
        ParamError::Parse {
            key: format!("line {line}"),
            message: first_line(e.message()),
        }
    })
}

/// Deserialises `table` into `T`; an unknown, missing or mistyped key is reported by its dotted
/// path.
pub fn deserialize_table<T: serde::de::DeserializeOwned>(
    table: toml::Table,
) -> Result<T, ParamError> {
    serde_path_to_error::deserialize(table).map_err(|e| ParamError::Parse {
        key: e.path().to_string(),
        message: first_line(&e.inner().to_string()),
    })
}

/// The first line of a parser's message (TOML errors add the key path on a second line, which
/// capstep's errors name already).
pub fn first_line(message: &str) -> String {
    message.lines().next().unwrap_or("").trim().to_string()
}

/// Replaces the leaves of `base` by those of `over`, recursively; refuses keys `base` lacks.
/// `prefix` is the dotted path of `base` in error messages ("" at the top).
pub fn merge_tables(
    base: &mut toml::Table,
    over: &toml::Table,
    prefix: &str,
) -> Result<(), ParamError> {
    for (key, value) in over {
        let path = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        match (base.get_mut(key), value) {
            (None, _) => {
                return Err(ParamError::Parse {
                    key: path,
                    message: "unknown parameter".into(),
                });
            }
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o, &path)?,
            (Some(toml::Value::Table(_)), _) => {
                return Err(ParamError::Parse {
                    key: path,
                    message: "expected a table of parameters".into(),
                });
            }
            (Some(slot), v) => *slot = v.clone(),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_file_parses_and_validates() {
        let p = WalkingParams::from_toml_str(DEFAULT_WALKING_TOML).expect("default parses");
        // Table 1 of the paper.
        assert_eq!(p.mpc.alpha, 150.0);
        assert_eq!(p.mpc.beta, 200000.0);
        assert_eq!(p.mpc.gamma, 1.0);
        assert_eq!(p.mpc.mu, 1.0e6);
        assert_eq!(p.mpc.adjustable_steps, 2);
        assert_eq!(p.mpc.zmp_region_length_m, 0.02);
        assert_eq!(p.step_limits.lateral_max_m, 0.3);
        assert_eq!(p.step_limits.lateral_min_m, 0.18);
        assert_eq!(p.model.com_height_m, 0.77);
        assert_eq!(p.timing.single_support_s, 0.7);
        assert_eq!(p.timing.double_support_s, 0.1);
        assert_eq!(p.mpc.sample_time_s, 0.1);
        assert!((p.mpc.horizon_steps as f64 * p.mpc.sample_time_s - 1.5).abs() < 1e-12);
        assert_eq!(WalkingParams::paper(), p);
    }

    #[test]
    fn the_estimator_s_contact_hysteresis_must_open_and_its_filters_fit_the_tick() {
        let e = WalkingParams::with_overrides_str("[estimator]\ncontact_off_n = 80.0")
            .expect_err("no hysteresis");
        assert_eq!(
            e.to_string(),
            "estimator.contact_off_n: 80 N must be below estimator.contact_on_n = 80 N (the hysteresis)"
        );
        let e = WalkingParams::with_overrides_str("[estimator]\nvelocity_cutoff_hz = 600.0")
            .expect_err("above Nyquist");
        assert!(
            e.to_string().contains("estimator.velocity_cutoff_hz"),
            "{e}"
        );
        let p = WalkingParams::with_overrides_str("[estimator]\ntilt_time_constant_s = 2.0")
            .expect("valid");
        assert_eq!(p.estimator.tilt_time_constant_s, 2.0);
    }

    #[test]
    fn override_replaces_one_key() {
        let over: toml::Table = "[cp]\nk_cp = 3.5".parse().expect("toml");
        let p = WalkingParams::with_overrides(&over).expect("valid");
        assert_eq!(p.cp.k_cp, 3.5);
        assert_eq!(p.cp.dead_zone_m, WalkingParams::paper().cp.dead_zone_m);
    }

    #[test]
    fn out_of_range_names_key_and_range() {
        let over: toml::Table = "[cp]\nk_cp = 0.5".parse().expect("toml");
        let err = WalkingParams::with_overrides(&over).expect_err("k_cp <= 1 refused");
        let msg = err.to_string();
        assert!(msg.contains("cp.k_cp"), "{msg}");
        assert!(msg.contains("(1, 20]"), "{msg}");
    }

    #[test]
    fn a_sole_margin_that_leaves_no_sole_is_refused_against_the_foot() {
        // The foot is 0.14 m wide: a margin of 0.07 m or more leaves no region.
        let msg = WalkingParams::with_overrides_str("[mpc]\nsupport_sole_margin_m = 0.07")
            .expect_err("no sole left")
            .to_string();
        assert!(msg.contains("mpc.support_sole_margin_m"), "{msg}");
        assert!(msg.contains("[0, 0.07)"), "{msg}");
        let p = WalkingParams::with_overrides_str(
            "[mpc]\nsupport_sole_margin_m = 0.1\n[foot]\nwidth_m = 0.3\nlength_m = 0.3",
        )
        .expect("a larger foot takes a larger margin");
        assert_eq!(p.mpc.support_sole_margin_m, 0.1);
        let msg = WalkingParams::with_overrides_str("[mpc]\nplan_follows_cp_dead_zone_m = -0.01")
            .expect_err("negative")
            .to_string();
        assert!(msg.contains("mpc.plan_follows_cp_dead_zone_m"), "{msg}");
        let msg = WalkingParams::with_overrides_str("[mpc]\nplan_follows_cp_cutoff_hz = 100.0")
            .expect_err("at the tick's Nyquist frequency")
            .to_string();
        assert!(msg.contains("mpc.plan_follows_cp_cutoff_hz"), "{msg}");
    }

    #[test]
    fn unknown_and_mistyped_keys_are_named() {
        let over: toml::Table = "[mpc]\nalpah = 1.0".parse().expect("toml");
        let msg = WalkingParams::with_overrides(&over)
            .expect_err("unknown")
            .to_string();
        assert!(msg.contains("mpc.alpah"), "{msg}");

        let over: toml::Table = "[mpc]\nhorizon_steps = \"fifteen\"".parse().expect("toml");
        let msg = WalkingParams::with_overrides(&over)
            .expect_err("mistyped")
            .to_string();
        assert!(msg.contains("mpc.horizon_steps"), "{msg}");
    }

    #[test]
    fn inconsistent_limits_are_refused() {
        let over: toml::Table = "[step_limits]\nlateral_max_m = 0.1".parse().expect("toml");
        let msg = WalkingParams::with_overrides(&over)
            .expect_err("Lmax < Lmin")
            .to_string();
        assert!(msg.contains("step_limits.lateral_max_m"), "{msg}");
    }

    #[test]
    fn the_shortest_single_support_is_checked_only_when_the_timing_adapts() {
        let off: toml::Table = "[timing]\nadaptation = false\nsingle_support_min_s = 0.1"
            .parse()
            .expect("toml");
        assert!(WalkingParams::with_overrides(&off).is_ok());
        let on: toml::Table = "[timing]\nadaptation = true\nsingle_support_min_s = 0.1"
            .parse()
            .expect("toml");
        let msg = WalkingParams::with_overrides(&on)
            .expect_err("below the freeze")
            .to_string();
        assert!(msg.contains("timing.single_support_min_s"), "{msg}");
        assert!(msg.contains("swing.freeze_s"), "{msg}");
    }

    #[test]
    fn solver_settings_and_a_zero_freeze_are_refused_naming_the_key() {
        for (text, key) in [
            ("[swing]\nfreeze_s = 0.0", "swing.freeze_s"),
            (
                "[swing]\ntouchdown_speed_mps = -0.1",
                "swing.touchdown_speed_mps",
            ),
            ("[swing]\nclearance_slope = 11.0", "swing.clearance_slope"),
            ("[swing]\nmax_delay_s = -0.1", "swing.max_delay_s"),
            (
                "[swing]\nearly_contact_height_m = 0.06",
                "swing.early_contact_height_m",
            ),
            (
                "[timing]\nadaptation = true\nsingle_support_min_s = 0.1",
                "timing.single_support_min_s",
            ),
            (
                "[timing]\nadaptation = true\nsingle_support_min_s = 0.8",
                "timing.single_support_min_s",
            ),
            ("[timing]\nstep_margin_m = -0.01", "timing.step_margin_m"),
            (
                "[model]\nswing_leg_cmp_gain_s2 = -0.01",
                "model.swing_leg_cmp_gain_s2",
            ),
            (
                "[swing]\nmax_acceleration_mps2 = 0.0",
                "swing.max_acceleration_mps2",
            ),
            (
                "[mpc]\nsolver_max_iterations = 0",
                "mpc.solver_max_iterations",
            ),
            (
                "[mpc]\nsolver_time_limit_s = 0.5",
                "mpc.solver_time_limit_s",
            ),
            ("[mpc]\nsolver = \"qpoases\"", "mpc.solver"),
        ] {
            let over: toml::Table = text.parse().expect("toml");
            let msg = WalkingParams::with_overrides(&over)
                .expect_err(text)
                .to_string();
            assert!(msg.contains(key), "{text}: {msg}");
        }
        let over: toml::Table = "[mpc]\nsolver = \"clarabel\"".parse().expect("toml");
        let p = WalkingParams::with_overrides(&over).expect("clarabel");
        assert_eq!(p.mpc.solver, QpSolverKind::Clarabel);
        assert_eq!(WalkingParams::paper().mpc.solver, QpSolverKind::ActiveSet);
    }

    #[test]
    fn non_finite_is_refused() {
        let over: toml::Table = "[mpc]\nbeta = nan".parse().expect("toml");
        assert!(matches!(
            WalkingParams::with_overrides(&over),
            Err(ParamError::OutOfRange {
                key: "mpc.beta",
                ..
            })
        ));
    }

    #[test]
    fn the_toml_text_reads_back_to_the_same_parameters() {
        let mut p = WalkingParams::paper();
        p.cp.k_cp += 0.5;
        p.mpc.initial_state = InitialState::Plan;
        let text = p.to_toml_string();
        assert_eq!(WalkingParams::from_toml_str(&text), Ok(p));
        assert_eq!(WalkingParams::with_overrides_str(&text), Ok(p));
        assert_eq!(
            WalkingParams::with_overrides_str("cp = { k_cp = 2.5 }").map(|q| q.cp.k_cp),
            Ok(2.5)
        );
    }
}
