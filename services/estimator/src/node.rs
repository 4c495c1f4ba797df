//! The state estimator (paper section 3.6): base orientation from the IMU, CoM position and
//! velocity from the stance leg's kinematics and that orientation, contact from the F/T sensors,
//! and the capture point (eq. 15).
//!
//! - Orientation: the gyro is integrated (quaternion), and the tilt is pulled toward the
//!   accelerometer's gravity direction with a time constant of `tilt_time_constant_s` while the
//!   specific force is close to g (a complementary filter). Gravity does not show the heading;
//!   the legs show the gyro's error about the vertical instead: while both feet are on the ground
//!   and the CoM stands still (for [`STILL_TICKS`]), the pelvis does not turn, so the gyro's
//!   vertical reading is its bias: a running mean over such ticks (forgetting beyond
//!   [`BIAS_WINDOW`]), taken out of every reading once it is the mean of [`BIAS_MIN_SAMPLES`],
//!   and what it turned the heading since the robot stood taken back then. A pelvis that turns on
//!   its hips (the legs' kinematics show it) is not standing still. Walking, the heading is the
//!   integral of the corrected gyro: it drifts with the error of the measured bias and what of
//!   the bias changed since, not with the bias.
//!   Every IMU sample is integrated over the ticks since the one before it (at the mean of the
//!   two rates where samples are missing in between), so that samples the bus lost (a late can-io
//!   cycle, the robot's time going on) cost as little rotation as they can, and samples that
//!   arrived together (a late estimator) none.
//! - Position: a foot in contact does not move. Each foot's world position is anchored when it
//!   touches down (from the estimate of the moment) and the pelvis position follows from the
//!   anchors through the leg kinematics (averaged over the feet in contact).
//! - CoM: the whole-body CoM of the robot model at the estimated pelvis pose; its velocity by the
//!   first-order difference of the position (paper 3.6) over the ticks between the joint samples
//!   it comes from, low-pass filtered at 1 kHz (held over a gap).

use capstep_can::protocol::{LEFT as LEFT_FT, RIGHT as RIGHT_FT, SensorRanges};
use capstep_common::filter::{FilterError, LowPass};
use capstep_msg::topics::{SENSORS_FT, SENSORS_IMU, SENSORS_JOINTS, STATE_ESTIMATE};
use capstep_msg::{FootWrench, Imu, JointState, StateEstimate};
use capstep_node::{Context, Input, Node, Output, StepError};
use capstep_robot::{RobotModel, Stance};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// Estimator settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorParams {
    /// Sample period \[s\] (1 kHz).
    pub dt: f64,
    /// Time constant of the accelerometer's tilt correction \[s\].
    pub tilt_time_constant_s: f64,
    /// Vertical force above which a foot is in contact \[N\] ...
    pub contact_on_n: f64,
    /// ... and below which it is not any more \[N\] (hysteresis).
    pub contact_off_n: f64,
    /// Cut-off of the CoM velocity low-pass \[Hz\].
    pub velocity_cutoff_hz: f64,
    /// Gravity [m/s^2].
    pub gravity: f64,
    /// With no joint sample for longer than this \[ticks\], no estimate is published.
    pub max_joint_age_ticks: u64,
    /// CoM height for the capture point's omega \[m\].
    pub com_height_m: f64,
}

impl EstimatorParams {
    /// The estimator's settings from the walking parameters: its `[estimator]` table, and the
    /// model's gravity and CoM height (the capture point's omega must be the pattern generator's);
    /// the sample period is the bus tick's.
    pub fn for_walking(walking: &capstep_common::params::WalkingParams) -> Self {
        let e = &walking.estimator;
        Self {
            dt: capstep_node::TICK_NS as f64 * 1e-9,
            tilt_time_constant_s: e.tilt_time_constant_s,
            contact_on_n: e.contact_on_n,
            contact_off_n: e.contact_off_n,
            velocity_cutoff_hz: e.velocity_cutoff_hz,
            gravity: walking.model.gravity_mps2,
            max_joint_age_ticks: capstep_node::ticks(e.max_joint_age_s),
            com_height_m: walking.model.com_height_m,
        }
    }
}

impl Default for EstimatorParams {
    /// [`EstimatorParams::for_walking`] of the default walking parameters.
    fn default() -> Self {
        Self::for_walking(&capstep_common::params::WalkingParams::paper())
    }
}

/// The robot stands still when both feet are on the ground and its CoM moves slower than this
/// [m/s] (walking, even in place, it sways faster) ...
pub const STILL_SPEED_MPS: f64 = 0.02;
/// ... for longer than this \[ticks\]: then the gyro's reading about its vertical is its bias.
pub const STILL_TICKS: u64 = 300;
/// ... and the pelvis has not turned on the legs by more than this since \[rad\].
pub const STILL_TURN_RAD: f64 = 0.002;
/// The bias is the running mean of the still readings, forgetting (exponentially) beyond this
/// many (10 s of standing): its noise averages out, and a bias that creeps (with temperature) is
/// followed.
pub const BIAS_WINDOW: u64 = 10_000;
/// It is taken out once it is the mean of this many (2 s): the gyro's noise then leaves an error
/// of its noise over the square root of this (some 5e-5 rad/s for the simulated gyro, 3 mrad a
/// minute); before, it would leave more.
pub const BIAS_MIN_SAMPLES: u64 = 2_000;

/// The longest gap between two samples that is integrated as such \[ticks\]; a longer one (the
/// sensors stopped) counts as this long.
pub const MAX_GAP_TICKS: u64 = 100;

/// Ticks from sample tick `prev` to `now`, within 1..=[`MAX_GAP_TICKS`] (1 for a first sample
/// or one that is not newer).
fn gap_ticks(prev: Option<u64>, now: u64) -> u64 {
    prev.map_or(1, |p| now.saturating_sub(p).clamp(1, MAX_GAP_TICKS))
}

/// IMU samples (at 1 kHz) that must show the robot still for the tilt at start to be taken from
/// the accelerometer.
const STILL_SAMPLES: usize = 20;

/// Which foot (the order of the estimate's `contact`: left, then right).
const LEFT: usize = 0;
const RIGHT: usize = 1;

/// The estimator's state.
#[derive(Debug, Clone)]
pub struct EstimatorNode {
    model: RobotModel,
    params: EstimatorParams,
    soles: [usize; 2],
    orientation: UnitQuaternion<f64>,
    anchors: [Option<Vector3<f64>>; 2],
    contact: [bool; 2],
    pelvis: Vector3<f64>,
    com: Option<Vector3<f64>>,
    /// Tick of the joint sample `com` comes from.
    com_tick: Option<u64>,
    velocity: [LowPass; 3],
    vel: Vector3<f64>,
    q: Vec<f64>,
    stance: Stance,
    /// Tick of the last IMU sample integrated.
    imu_tick: Option<u64>,
    last_gyro: Vector3<f64>,
    /// The gyro's bias about its vertical, as measured standing still [rad/s].
    yaw_bias: f64,
    /// Readings it was measured from (up to [`BIAS_WINDOW`]).
    bias_samples: u64,
    /// Ticks the robot has stood still.
    still_ticks: u64,
    /// The IMU tick at which it began to, and the soles' mean heading against the pelvis then
    /// (the legs' kinematics): a pelvis that turns on its hips is not standing still.
    still_since: Option<(u64, f64)>,
    /// IMU samples not integrated yet (the newest gives the tilt at start).
    imu_pending: Vec<Imu>,
    ft: Option<FootWrench>,
    joints_tick: u64,
    joints_fresh: bool,
    joints_seq: u64,
    joints_from_seq: Option<u64>,
    imu_from_seq: Option<u64>,
    imu_seq: u64,
    ft_seq: u64,
    initialized: bool,
    /// Whether every joint has been measured: there is nothing to estimate from before.
    has_joints: bool,
    /// The joints measured so far (a first sample may lack some joints' frames).
    measured: Vec<bool>,
    /// Ticks whose joint sample had a joint that was not fresh (the last good value was used).
    pub stale_joint_ticks: u64,
    /// Steps that published nothing: the newest joint sample was too old.
    pub silent_steps: u64,
    /// What the sensors can measure (the bus description's ranges).
    ranges: SensorRanges,
    /// IMU and F/T samples refused as outside those ranges.
    pub out_of_range: u64,
}

/// Why an estimator cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum EstimatorError {
    /// The velocity filter does not fit the sample rate.
    #[error(transparent)]
    Filter(#[from] FilterError),
    /// The sensors' ranges are not in the bus description.
    #[error(transparent)]
    Sensors(#[from] capstep_can::protocol::ProtocolError),
}

impl EstimatorNode {
    /// An estimator for a robot that starts standing on flat ground: at its first joint sample
    /// the tilt comes from the accelerometer (yaw 0), and the pelvis is placed so that the lower
    /// sole is on the ground (z = 0) with the soles' mid-point at x = y = 0, the world origin.
    ///
    /// # Errors
    /// [`EstimatorError`]: the velocity cut-off does not fit the sample rate, or the bus
    /// description lacks a sensor's range.
    pub fn new(model: &RobotModel, params: EstimatorParams) -> Result<Self, EstimatorError> {
        let ranges = SensorRanges::robot()?;
        let soles = [
            model.link("l_sole").unwrap_or(0),
            model.link("r_sole").unwrap_or(0),
        ];
        let q = vec![0.0; model.dof_count()];
        let stance = model.stance(&Isometry3::identity(), &q);
        let cutoff = params.velocity_cutoff_hz;
        let lp = || LowPass::new(cutoff, 1.0 / params.dt);
        Ok(Self {
            model: model.clone(),
            params,
            soles,
            orientation: UnitQuaternion::identity(),
            anchors: [None, None],
            contact: [true, true],
            pelvis: Vector3::zeros(),
            com: None,
            com_tick: None,
            velocity: [lp()?, lp()?, lp()?],
            vel: Vector3::zeros(),
            q,
            joints_seq: 0,
            joints_from_seq: None,
            imu_from_seq: None,
            imu_seq: 0,
            ft_seq: 0,
            initialized: false,
            has_joints: false,
            measured: vec![false; model.dof_count()],
            stance,
            imu_tick: None,
            last_gyro: Vector3::zeros(),
            yaw_bias: 0.0,
            bias_samples: 0,
            still_ticks: 0,
            still_since: None,
            imu_pending: Vec::with_capacity(MAX_GAP_TICKS as usize),
            ft: None,
            joints_tick: 0,
            joints_fresh: true,
            stale_joint_ticks: 0,
            ranges,
            out_of_range: 0,
            silent_steps: 0,
        })
    }

    /// A joint sample arrived.
    pub fn on_joints(&mut self, j: &JointState) {
        self.joints_seq = j.header.seq;
        self.joints_tick = j.header.tick;
        self.joints_from_seq.get_or_insert(j.header.seq);
        let n = self.q.len().min(j.count as usize);
        self.joints_fresh = j.fresh[..n].iter().all(|&f| f);
        for k in 0..n {
            // A joint without this tick's frame keeps its last good value.
            if j.fresh[k] {
                self.q[k] = j.position[k];
                self.measured[k] = true;
            }
        }
        self.has_joints = n > 0 && self.measured[..n].iter().all(|&m| m);
    }

    /// An IMU sample arrived (integrated at the next step, over the ticks since the one before);
    /// one outside the sensor's range is refused and counted.
    pub fn on_imu(&mut self, m: &Imu) {
        let r = &self.ranges;
        if !(SensorRanges::holds(&r.gyro, &m.gyro) && SensorRanges::holds(&r.accel, &m.accel)) {
            self.refuse(m.header.tick, "IMU");
            return;
        }
        self.imu_seq = m.header.seq;
        self.imu_from_seq.get_or_insert(m.header.seq);
        if self.imu_pending.len() >= MAX_GAP_TICKS as usize {
            // More than the longest gap's worth at once: the oldest gives way (and its interval
            // goes to the next one's gap).
            self.imu_pending.remove(0);
        }
        self.imu_pending.push(*m);
    }

    /// A sample outside its sensor's range, which no sensor can have sent.
    fn refuse(&mut self, tick: u64, what: &str) {
        self.out_of_range += 1;
        if self.out_of_range.is_power_of_two() {
            tracing::warn!(
                tick,
                refused = self.out_of_range,
                "{what} sample outside the sensor's range (robot.dbc): refused"
            );
        }
    }

    /// An F/T sample arrived; one outside the sensors' ranges is refused and counted.
    pub fn on_ft(&mut self, m: &FootWrench) {
        let r = &self.ranges;
        let within = [(RIGHT_FT, &m.right), (LEFT_FT, &m.left)]
            .iter()
            .all(|(side, w)| {
                let (f, t) = ([w[0], w[1], w[2]], [w[3], w[4], w[5]]);
                SensorRanges::holds(&r.force[*side], &f)
                    && SensorRanges::holds(&r.torque[*side], &t)
            });
        if !within {
            self.refuse(m.header.tick, "F/T");
            return;
        }
        self.ft_seq = m.header.seq;
        self.ft = Some(*m);
    }

    /// The tilt the IMU samples pending give, if they show the robot still: at least
    /// [`STILL_SAMPLES`] of them, none turning faster than 0.05 rad/s, each within 2 % of g of
    /// their mean, which is g within 5 %. One sample is not enough: settling after its drop, the
    /// simulated robot's pelvis measured gravity's magnitude with 1.3 m/s^2 of it horizontal
    /// (an 8 deg tilt taken from it put the CoM estimate 12 cm ahead, and the robot, standing,
    /// ran after it and fell).
    fn still_tilt(&self) -> Option<UnitQuaternion<f64>> {
        let samples = &self.imu_pending;
        if samples.len() < STILL_SAMPLES {
            return None;
        }
        let g = self.params.gravity;
        let mean = samples
            .iter()
            .map(|m| Vector3::from(m.accel))
            .sum::<Vector3<f64>>()
            / samples.len() as f64;
        let still = samples.iter().all(|m| {
            Vector3::from(m.gyro).norm() < 0.05 && (Vector3::from(m.accel) - mean).norm() < 0.02 * g
        });
        if !(still && (mean.norm() - g).abs() < 0.05 * g) {
            return None;
        }
        UnitQuaternion::rotation_between(&mean, &Vector3::z())
    }

    fn initialize(&mut self) {
        // Standing still the specific force is gravity: it gives the tilt; anything else (a
        // landing, a shake, too short a look) is not trusted and the robot is taken as upright.
        if let Some(tilt) = self.still_tilt() {
            self.orientation = tilt;
        }
        let base = Isometry3::from_parts(Translation3::identity(), self.orientation);
        self.model.forward(&base, &self.q, &mut self.stance);
        let l = self.stance[self.soles[LEFT]].translation.vector;
        let r = self.stance[self.soles[RIGHT]].translation.vector;
        let mid = 0.5 * (l + r);
        self.pelvis = Vector3::new(-mid.x, -mid.y, -l.z.min(r.z));
        self.initialized = true;
    }

    /// The estimate of this tick (header left for the publisher).
    pub fn estimate(&mut self) -> StateEstimate {
        let p = self.params;
        if !self.initialized {
            self.initialize();
        }
        if !self.joints_fresh {
            self.stale_joint_ticks += 1;
        }
        // Standing still by the last estimate: both feet down, the CoM at rest, and the pelvis not
        // turned on the legs since it began.
        let legs_yaw = self.legs_yaw();
        let turned_on_legs = self.still_since.is_some_and(|(_, y)| {
            capstep_common::plane::angle_diff(legs_yaw, y).abs() > STILL_TURN_RAD
        });
        let still = self.contact == [true, true]
            && self.vel.x.hypot(self.vel.y) < STILL_SPEED_MPS
            && !turned_on_legs;
        self.still_ticks = if still { self.still_ticks + 1 } else { 0 };
        if !still {
            self.still_since = None;
        }
        let calibrating = self.still_ticks > STILL_TICKS;
        for i in 0..self.imu_pending.len() {
            let imu = self.imu_pending[i];
            let gap = gap_ticks(self.imu_tick, imu.header.tick);
            let dt = gap as f64 * p.dt;
            self.imu_tick = Some(imu.header.tick);
            if still && self.still_since.is_none() {
                self.still_since = Some((imu.header.tick, legs_yaw));
            }
            if calibrating {
                self.bias_samples = (self.bias_samples + 1).min(BIAS_WINDOW);
                self.yaw_bias += (imu.gyro[2] - self.yaw_bias) / self.bias_samples as f64;
                if self.bias_samples == BIAS_MIN_SAMPLES {
                    // The pelvis did not turn while the bias was measured: what the bias turned
                    // the gyro's heading since the robot stood still is taken back (this
                    // sample's own interval is integrated corrected, below).
                    let since = self.still_since.map_or(imu.header.tick, |(t, _)| t);
                    let ticks = imu.header.tick.saturating_sub(since);
                    let turned = self.yaw_bias * ticks as f64 * p.dt;
                    self.orientation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -turned)
                        * self.orientation;
                }
            }
            let bias = if self.bias_samples >= BIAS_MIN_SAMPLES {
                self.yaw_bias
            } else {
                0.0
            };
            let gyro = Vector3::new(imu.gyro[0], imu.gyro[1], imu.gyro[2] - bias);
            let mut w = gyro;
            if gap > 1 {
                // Over the lost samples, the mean of the rates at the gap's two ends.
                w = 0.5 * (w + self.last_gyro);
            }
            self.last_gyro = gyro;
            self.orientation *= UnitQuaternion::from_scaled_axis(w * dt);
            let a = Vector3::from(imu.accel);
            let norm = a.norm();
            // Correct the tilt only when the specific force is about gravity (no big accelerations).
            if (norm - p.gravity).abs() < 0.1 * p.gravity {
                let up_measured = self.orientation * (a / norm);
                if let Some(c) = UnitQuaternion::rotation_between(&up_measured, &Vector3::z()) {
                    let k = (dt / p.tilt_time_constant_s).min(1.0);
                    self.orientation = UnitQuaternion::identity().slerp(&c, k) * self.orientation;
                }
            }
        }
        self.imu_pending.clear();
        if let Some(ft) = self.ft {
            // The F/T sensors measure the foot's load in their frame: z along the leg.
            for (side, fz) in [(LEFT, ft.left[2]), (RIGHT, ft.right[2])] {
                if self.contact[side] && fz < p.contact_off_n {
                    self.contact[side] = false;
                } else if !self.contact[side] && fz > p.contact_on_n {
                    self.contact[side] = true;
                }
            }
        }
        // Leg kinematics with the base at the origin, rotated as estimated.
        let base = Isometry3::from_parts(Translation3::identity(), self.orientation);
        self.model.forward(&base, &self.q, &mut self.stance);
        // The pelvis from the anchored feet still on the ground; if none is (support changed
        // between two samples the bus delivered, or the robot is in flight), from those that just
        // left it, once more: their anchors are nearer the truth than the last pelvis, which is
        // as old as the gap. Only then are new touchdowns anchored, at the pelvis of this sample.
        let on_ground = [LEFT, RIGHT].map(|s| self.contact[s] && self.anchors[s].is_some());
        let from = if on_ground.contains(&true) {
            on_ground
        } else {
            [LEFT, RIGHT].map(|s| self.anchors[s].is_some())
        };
        let mut sum = Vector3::zeros();
        let mut n = 0.0;
        for side in [LEFT, RIGHT] {
            if let (true, Some(anchor)) = (from[side], self.anchors[side]) {
                sum += anchor - self.stance[self.soles[side]].translation.vector;
                n += 1.0;
            }
        }
        if n > 0.0 {
            self.pelvis = sum / n;
        }
        // (With no foot on the ground, the pelvis keeps its last position.)
        for side in [LEFT, RIGHT] {
            if !self.contact[side] {
                self.anchors[side] = None;
            } else if self.anchors[side].is_none() {
                self.anchors[side] =
                    Some(self.pelvis + self.stance[self.soles[side]].translation.vector);
            }
        }
        let feet = [LEFT, RIGHT].map(|side| {
            let f = self.anchors[side]
                .unwrap_or_else(|| self.pelvis + self.stance[self.soles[side]].translation.vector);
            [f.x, f.y, f.z]
        });
        let com = self.pelvis + self.model.com(&self.stance);
        match (self.com, self.com_tick) {
            (Some(c), Some(t)) if self.joints_tick > t => {
                // The difference over the ticks between the samples, fed to the 1 kHz filter once
                // per tick of the gap.
                let n = gap_ticks(Some(t), self.joints_tick);
                let raw = (com - c) / (n as f64 * p.dt);
                for _ in 0..n {
                    self.vel = Vector3::new(
                        self.velocity[0].update(raw.x),
                        self.velocity[1].update(raw.y),
                        self.velocity[2].update(raw.z),
                    );
                }
            }
            (Some(_), Some(_)) => {}
            _ => {
                self.vel = Vector3::new(
                    self.velocity[0].update(0.0),
                    self.velocity[1].update(0.0),
                    self.velocity[2].update(0.0),
                );
            }
        }
        self.com = Some(com);
        self.com_tick = Some(self.joints_tick);
        let vel = self.vel;
        let omega = (p.gravity / p.com_height_m).sqrt();
        let q = self.orientation.quaternion();
        StateEstimate {
            base_orientation: [q.w, q.i, q.j, q.k],
            com_pos: [com.x, com.y, com.z],
            com_vel: [vel.x, vel.y, vel.z],
            cp: [com.x + vel.x / omega, com.y + vel.y / omega],
            contact: self.contact,
            feet,
            base_pos: self.pelvis.into(),
            joints_seq: self.joints_seq,
            joints_from_seq: self.joints_from_seq.take().unwrap_or(0),
            imu_from_seq: self.imu_from_seq.take().unwrap_or(0),
            imu_seq: self.imu_seq,
            ft_seq: self.ft_seq,
            ..StateEstimate::default()
        }
    }

    /// The mean heading of the soles against the pelvis, from the legs' kinematics of the last
    /// estimate \[rad\].
    fn legs_yaw(&self) -> f64 {
        let yaw = |side: usize| {
            let r = self.orientation.inverse() * self.stance[self.soles[side]].rotation;
            let x = r * Vector3::x();
            x.y.atan2(x.x)
        };
        let (l, r) = (yaw(LEFT), yaw(RIGHT));
        r + 0.5 * capstep_common::plane::angle_diff(l, r)
    }

    /// The gyro's bias about its vertical, as measured standing still so far [rad/s], and whether
    /// it is taken out yet.
    pub fn yaw_bias(&self) -> (f64, bool) {
        (self.yaw_bias, self.bias_samples >= BIAS_MIN_SAMPLES)
    }

    /// Estimated pelvis pose.
    pub fn pelvis(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.pelvis), self.orientation)
    }
}

capstep_node::ports! {
    /// The estimator's inputs: every sensor sample of the tick.
    pub struct EstimatorInputs {
        /// Joint encoders.
        joints: Input<JointState>,
        /// The pelvis IMU.
        imu: Input<Imu>,
        /// The ankle F/T sensors.
        ft: Input<FootWrench>,
    }
}

capstep_node::ports! {
    /// The estimator's output.
    pub struct EstimatorOutputs {
        /// The estimate, every tick from the first joint sample on.
        estimate: Output<StateEstimate>,
    }
}

impl Node for EstimatorNode {
    type Inputs = EstimatorInputs;
    type Outputs = EstimatorOutputs;

    fn name(&self) -> &'static str {
        "estimator"
    }

    fn ports(&self) -> (EstimatorInputs, EstimatorOutputs) {
        (
            EstimatorInputs {
                joints: Input::new(&SENSORS_JOINTS).trigger(),
                imu: Input::new(&SENSORS_IMU),
                ft: Input::new(&SENSORS_FT),
            },
            EstimatorOutputs {
                estimate: Output::new(&STATE_ESTIMATE),
            },
        )
    }

    fn step(
        &mut self,
        ctx: &Context<'_>,
        inputs: &EstimatorInputs,
        out: &mut EstimatorOutputs,
    ) -> Result<(), StepError> {
        for m in inputs.joints.samples() {
            self.on_joints(m);
        }
        for m in inputs.imu.samples() {
            self.on_imu(m);
        }
        for m in inputs.ft.samples() {
            self.on_ft(m);
        }
        // Nothing to start from before every joint is measured, and the tilt the estimate
        // starts from needs an accelerometer sample: an estimate made without would jump at the
        // next sample, and its velocity with it.
        if !self.has_joints || (!self.initialized && self.imu_pending.is_empty()) {
            return Ok(());
        }
        let age = ctx.tick.saturating_sub(self.joints_tick);
        if age > self.params.max_joint_age_ticks {
            // Its consumers then see no estimate, not a frozen one.
            self.silent_steps += 1;
            if self.silent_steps.is_power_of_two() {
                tracing::warn!(
                    tick = ctx.tick,
                    silent = self.silent_steps,
                    "no joint sample for {age} ticks: no estimate"
                );
            }
            return Ok(());
        }
        out.estimate.push(self.estimate());
        Ok(())
    }
}

/// The estimate's orientation as a unit quaternion.
pub fn orientation(e: &StateEstimate) -> UnitQuaternion<f64> {
    let [w, x, y, z] = e.base_orientation;
    UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn standing_joints(model: &RobotModel) -> JointState {
        let (_, q) = capstep_robot::stand(model, 0.77, 0.11).expect("stand");
        let mut j = JointState {
            count: q.len() as u32,
            ..JointState::default()
        };
        j.position[..q.len()].copy_from_slice(&q);
        j.fresh[..q.len()].iter_mut().for_each(|f| *f = true);
        j
    }

    /// A sample no sensor can have sent (outside the ranges of robot.dbc, as a faulty or hostile
    /// publisher on the shared memory could write) is refused and counted, not integrated.
    #[test]
    fn samples_outside_the_sensors_ranges_are_refused() {
        let model = RobotModel::builtin().expect("model");
        let mut e = EstimatorNode::new(&model, EstimatorParams::default()).expect("estimator");
        e.on_joints(&standing_joints(&model));
        let still = Imu {
            accel: [0.0, 0.0, 9.81],
            ..Imu::default()
        };
        e.on_imu(&still);
        e.estimate();
        // The gyro's range is +-32.768 rad/s; the F/T's force +-3276.8 N.
        let spinning = Imu {
            gyro: [0.0, 0.0, 40.0],
            ..still
        };
        let mut est = StateEstimate::default();
        for _ in 0..100 {
            e.on_imu(&spinning);
            est = e.estimate();
        }
        let (_, _, yaw) = orientation(&est).euler_angles();
        assert!(yaw.abs() < 1e-9, "integrated {yaw} rad");
        let mut crushing = FootWrench::default();
        crushing.left[2] = 4000.0;
        e.on_ft(&crushing);
        assert_eq!(e.out_of_range, 101);
        // In range, both are taken.
        e.on_imu(&Imu {
            gyro: [0.0, 0.0, 30.0],
            ..still
        });
        crushing.left[2] = 3000.0;
        e.on_ft(&crushing);
        assert_eq!(e.out_of_range, 101);
    }

    #[test]
    fn gyro_integration_and_contact_hysteresis() {
        let model = RobotModel::builtin().expect("model");
        let mut e = EstimatorNode::new(&model, EstimatorParams::default()).expect("estimator");
        e.on_joints(&standing_joints(&model));
        let still = Imu {
            gyro: [0.0, 0.0, 1.0],
            accel: [0.0, 0.0, 9.81],
            ..Imu::default()
        };
        // Integrated over fewer ticks than standing still takes to be sure of a bias.
        let mut est = StateEstimate::default();
        for _ in 0..STILL_TICKS {
            e.on_imu(&still);
            est = e.estimate();
        }
        let (_, _, yaw) = orientation(&est).euler_angles();
        let want = STILL_TICKS as f64 * 1e-3;
        assert!((yaw - want).abs() < 1e-6, "yaw {yaw}");
        // Standing: the CoM at the posture's height above the soles' mid-point.
        assert!(
            (est.com_pos[2] - 0.77).abs() < 1e-6 && est.com_pos[0].abs() < 1e-6,
            "{:?}",
            est.com_pos
        );
        for (fz, expect) in [
            (100.0, true),
            (60.0, true),
            (30.0, false),
            (60.0, false),
            (90.0, true),
        ] {
            e.on_ft(&FootWrench {
                left: [0.0, 0.0, fz, 0.0, 0.0, 0.0],
                right: [0.0, 0.0, 400.0, 0.0, 0.0, 0.0],
                ..FootWrench::default()
            });
            assert_eq!(e.estimate().contact, [expect, true], "Fz {fz}");
        }
    }

    #[test]
    fn standing_still_the_gyros_vertical_bias_is_measured_and_the_heading_stops_drifting() {
        let model = RobotModel::builtin().expect("model");
        let mut e = EstimatorNode::new(&model, EstimatorParams::default()).expect("estimator");
        e.on_joints(&standing_joints(&model));
        let bias = 0.005;
        let mut tick = 0u64;
        // Readings alternate about the bias (noise): only their mean is the bias.
        let yaw_after = |e: &mut EstimatorNode, tick: &mut u64, ticks: u64, feet: bool| {
            let mut est = StateEstimate::default();
            for _ in 0..ticks {
                *tick += 1;
                let noise = if tick.is_multiple_of(2) {
                    0.002
                } else {
                    -0.002
                };
                let mut m = Imu {
                    gyro: [0.0, 0.0, bias + noise],
                    accel: [0.0, 0.0, 9.81],
                    ..Imu::default()
                };
                m.header.tick = *tick;
                e.on_imu(&m);
                let fz = if feet { 400.0 } else { 0.0 };
                e.on_ft(&FootWrench {
                    left: [0.0, 0.0, fz, 0.0, 0.0, 0.0],
                    right: [0.0, 0.0, fz, 0.0, 0.0, 0.0],
                    ..FootWrench::default()
                });
                est = e.estimate();
            }
            orientation(&est).euler_angles().2
        };
        // In the air nothing tells the bias from a turn: it is integrated.
        let lifted = yaw_after(&mut e, &mut tick, 500, false);
        assert!((lifted - 0.5 * bias).abs() < 1e-9, "{lifted}");
        assert_eq!(e.yaw_bias(), (0.0, false));
        // On both feet, still: after STILL_TICKS the mean reading is the bias, taken out once it
        // is the mean of BIAS_MIN_SAMPLES; what it turned the heading since the feet came down is
        // taken back, and the heading holds.
        let measured = yaw_after(&mut e, &mut tick, STILL_TICKS + 100, true);
        assert!(!e.yaw_bias().1);
        assert!(measured - lifted > 0.3 * bias, "{lifted} -> {measured}");
        let settled = yaw_after(&mut e, &mut tick, BIAS_MIN_SAMPLES, true);
        let (b, used) = e.yaw_bias();
        // The mean of the readings so far: within one reading's noise over their number.
        assert!(used && (b - bias).abs() < 0.002 / 2000.0, "{b}");
        // All but the tick between the feet coming down and the stand being seen (the estimate
        // before tells it).
        assert!(
            (settled - lifted).abs() < 1.5 * bias * 1e-3,
            "{lifted} -> {settled}"
        );
        let later = yaw_after(&mut e, &mut tick, 1000, true);
        assert!(
            (later - settled).abs() < 0.003 * 1e-3,
            "{settled} -> {later}"
        );
    }

    #[test]
    fn a_pelvis_that_turns_on_its_legs_is_not_taken_for_a_bias() {
        let model = RobotModel::builtin().expect("model");
        let mut e = EstimatorNode::new(&model, EstimatorParams::default()).expect("estimator");
        let mut joints = standing_joints(&model);
        let hip_yaw: Vec<usize> = ["l_hip_yaw", "r_hip_yaw"]
            .iter()
            .map(|n| model.dof(n).expect("a hip yaw joint"))
            .collect();
        let rate = 0.01;
        for tick in 1..=(STILL_TICKS + BIAS_MIN_SAMPLES + 500) {
            // The pelvis turns on both hips (the soles turn the other way against it).
            for &k in &hip_yaw {
                joints.position[k] = -rate * tick as f64 * 1e-3;
            }
            joints.header.tick = tick;
            e.on_joints(&joints);
            let mut m = Imu {
                gyro: [0.0, 0.0, rate],
                accel: [0.0, 0.0, 9.81],
                ..Imu::default()
            };
            m.header.tick = tick;
            e.on_imu(&m);
            e.on_ft(&FootWrench {
                left: [0.0, 0.0, 400.0, 0.0, 0.0, 0.0],
                right: [0.0, 0.0, 400.0, 0.0, 0.0, 0.0],
                ..FootWrench::default()
            });
            e.estimate();
        }
        assert!(!e.yaw_bias().1, "{:?}", e.yaw_bias());
    }

    #[test]
    fn lost_imu_samples_are_integrated_over_their_gap() {
        let model = RobotModel::builtin().expect("model");
        let mut e = EstimatorNode::new(&model, EstimatorParams::default()).expect("estimator");
        let mut joints = standing_joints(&model);
        let imu = |tick: u64, gyro: [f64; 3]| {
            let mut m = Imu {
                gyro,
                accel: [0.0, 0.0, 9.81],
                ..Imu::default()
            };
            m.header.tick = tick;
            m
        };
        let mut yaw = |e: &mut EstimatorNode, tick: u64, samples: &[Imu]| {
            joints.header.tick = tick;
            e.on_joints(&joints);
            for m in samples {
                e.on_imu(m);
            }
            orientation(&e.estimate()).euler_angles().2
        };
        // Turning at 1 rad/s about the vertical; sample 11..=60 lost, then two arrive at once.
        let mut last = 0.0;
        for tick in 1..=10 {
            last = yaw(&mut e, tick, &[imu(tick, [0.0, 0.0, 1.0])]);
        }
        assert!((last - 0.010).abs() < 1e-9, "yaw {last}");
        for tick in 11..=60 {
            last = yaw(&mut e, tick, &[]);
        }
        assert!((last - 0.010).abs() < 1e-9, "nothing new: yaw {last}");
        let yaw_now = yaw(
            &mut e,
            62,
            &[imu(61, [0.0, 0.0, 1.0]), imu(62, [0.0, 0.0, 1.0])],
        );
        assert!((yaw_now - 0.062).abs() < 1e-9, "yaw {yaw_now}");
        // Where the rate changed in a gap, its mean over the gap: 1 and 3 rad/s over 10 ms.
        let yaw_then = yaw(&mut e, 72, &[imu(72, [0.0, 0.0, 3.0])]);
        assert!((yaw_then - (0.062 + 0.020)).abs() < 1e-9, "yaw {yaw_then}");
        // A gap beyond MAX_GAP_TICKS counts as that long.
        let far = yaw(&mut e, 1072, &[imu(1072, [0.0, 0.0, 3.0])]);
        let want = 0.082 + 3.0 * MAX_GAP_TICKS as f64 * 1e-3;
        assert!((far - want).abs() < 1e-9, "yaw {far} vs {want}");
    }

    #[test]
    fn the_com_velocity_spans_the_ticks_between_joint_samples() {
        let model = RobotModel::builtin().expect("model");
        let crouch = |tick: u64, height: f64| {
            let (_, q) = capstep_robot::stand(&model, height, 0.11).expect("stand");
            let mut j = standing_joints(&model);
            j.position[..q.len()].copy_from_slice(&q);
            j.header.tick = tick;
            j
        };
        let new = || EstimatorNode::new(&model, EstimatorParams::default()).expect("estimator");
        // Sinking at 0.1 m/s: one node sees every sample, the other loses ticks 11..=19 (it still
        // steps every tick, as the process does) and then sees tick 20.
        let (mut every, mut gap) = (new(), new());
        let mut last = [0.0; 2];
        for tick in 1..=20u64 {
            let j = crouch(tick, 0.77 - 1e-4 * tick.saturating_sub(10) as f64);
            every.on_joints(&j);
            last[0] = every.estimate().com_vel[2];
            if !(11..=19).contains(&tick) {
                gap.on_joints(&j);
            }
            last[1] = gap.estimate().com_vel[2];
        }
        assert!(last[0] < -0.05, "sinking: {last:?}");
        assert!((last[1] - last[0]).abs() < 2e-3, "{last:?}");
    }

    #[test]
    fn the_accelerometer_removes_a_tilt_error_slowly() {
        let model = RobotModel::builtin().expect("model");
        let mut e = EstimatorNode::new(&model, EstimatorParams::default()).expect("estimator");
        e.on_joints(&standing_joints(&model));
        // Start 0.1 rad off in roll: the IMU says upright from then on.
        e.orientation = UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        e.initialized = true;
        let upright = Imu {
            accel: [0.0, 0.0, 9.81],
            ..Imu::default()
        };
        let roll = |e: &mut EstimatorNode| {
            e.on_imu(&upright);
            orientation(&e.estimate()).euler_angles().0
        };
        let r1 = roll(&mut e);
        for _ in 0..5000 {
            roll(&mut e);
        }
        let r2 = roll(&mut e);
        // About one time constant (5 s): the error shrinks by about e.
        assert!(r1 > 0.099 && r2 < 0.05 && r2 > 0.02, "{r1} -> {r2}");
    }

    #[test]
    fn the_tilt_at_start_is_taken_only_from_a_still_robot() {
        let model = RobotModel::builtin().expect("model");
        let tilt = |samples: &[Imu]| {
            let mut e = EstimatorNode::new(&model, EstimatorParams::default()).expect("estimator");
            e.on_joints(&standing_joints(&model));
            for m in samples {
                e.on_imu(m);
            }
            e.initialize();
            e.orientation.euler_angles().1
        };
        let imu = |ax: f64, az: f64, wy: f64| Imu {
            gyro: [0.0, wy, 0.0],
            accel: [ax, 0.0, az],
            ..Imu::default()
        };
        // Leaning 0.1 rad forward, still for 20 ms: the tilt is the accelerometer's.
        let (s, c) = 0.1f64.sin_cos();
        let leaning = vec![imu(-9.81 * s, 9.81 * c, 0.0); 20];
        assert!((tilt(&leaning) - 0.1).abs() < 1e-9, "{}", tilt(&leaning));
        // As the simulated robot settles after its drop: one sample of gravity's magnitude with
        // 1.34 m/s^2 of it horizontal (an 8 deg tilt), among others that are not.
        let settling: Vec<_> = (0..20)
            .map(|k| {
                imu(
                    -1.34 - 0.05 * k as f64,
                    9.71 + 0.1 * k as f64,
                    -0.01 * k as f64,
                )
            })
            .collect();
        assert_eq!(tilt(&settling), 0.0);
        assert_eq!(tilt(&settling[..1]), 0.0, "one sample is too short a look");
        // Too short a look at a still robot: upright too.
        assert_eq!(tilt(&leaning[..19]), 0.0);
    }

    /// Under the lockstep driver as in a process: the first estimate comes with the first tick
    /// that has every joint measured and an accelerometer sample for the tilt (a start without
    /// them put the CoM 8 mm off, and the jump at the next sample into its velocity).
    #[test]
    fn it_publishes_from_its_first_tick_with_every_joint_and_an_imu_sample_on() {
        use capstep_msg::topics::{SENSORS_IMU, SENSORS_JOINTS, STATE_ESTIMATE};
        let model = RobotModel::builtin().expect("model");
        let params = EstimatorParams::for_walking(&capstep_common::params::WalkingParams::paper());
        // Joints from tick 3 (half of them until tick 5), the IMU from tick 7; or the IMU first.
        for (imu_from, expected) in [(7, 7), (0, 5)] {
            let mut ls = capstep_node::lockstep::Lockstep::new(false);
            ls.add(EstimatorNode::new(&model, params).expect("node"))
                .expect("add");
            let imu = ls.publisher(&SENSORS_IMU).expect("imu");
            let joints = ls.publisher(&SENSORS_JOINTS).expect("joints");
            let mut out = ls.subscriber(&STATE_ESTIMATE, None).expect("estimates");
            let mut first = None;
            for tick in 0..10 {
                if tick >= imu_from {
                    let still = Imu {
                        accel: [0.0, 0.0, 9.81],
                        ..Imu::default()
                    };
                    ls.publish(&imu, tick, still);
                }
                if tick >= 3 {
                    let mut j = standing_joints(&model);
                    if tick < 5 {
                        j.fresh[..6].iter_mut().for_each(|f| *f = false);
                    }
                    ls.publish(&joints, tick, j);
                }
                ls.step(tick);
                while let Some(e) = ls.receive(&mut out, tick) {
                    first.get_or_insert(e.header.tick);
                }
            }
            assert_eq!(first, Some(expected), "IMU from tick {imu_from}");
        }
    }

    #[test]
    fn with_its_joint_samples_stale_it_publishes_nothing_until_they_return() {
        use capstep_msg::topics::{SENSORS_JOINTS, STATE_ESTIMATE};
        let model = RobotModel::builtin().expect("model");
        let params = EstimatorParams::for_walking(&capstep_common::params::WalkingParams::paper());
        assert_eq!(
            params.max_joint_age_ticks, 3,
            "estimator.max_joint_age_s = 0.003"
        );
        let mut ls = capstep_node::lockstep::Lockstep::new(false);
        ls.add(EstimatorNode::new(&model, params).expect("node"))
            .expect("add");
        let joints = ls.publisher(&SENSORS_JOINTS).expect("joints");
        let imu = ls
            .publisher(&capstep_msg::topics::SENSORS_IMU)
            .expect("imu");
        let mut out = ls.subscriber(&STATE_ESTIMATE, None).expect("estimates");
        let mut published = Vec::new();
        // Joints until tick 9, none from 10 to 19 (can-io died), again from 20.
        for tick in 0..30 {
            if !(10..20).contains(&tick) {
                ls.publish(&joints, tick, standing_joints(&model));
                let still = Imu {
                    accel: [0.0, 0.0, 9.81],
                    ..Imu::default()
                };
                ls.publish(&imu, tick, still);
            }
            ls.step(tick);
            while let Some(e) = ls.receive(&mut out, tick) {
                published.push(e.header.tick);
            }
        }
        let expected: Vec<u64> = (0..=12).chain(20..30).collect();
        assert_eq!(
            published, expected,
            "silent from the 4th tick without joints"
        );
    }

    #[test]
    fn its_settings_are_the_walking_parameters_estimator_table_gravity_and_com_height() {
        let mut w = capstep_common::params::WalkingParams::paper();
        w.estimator.velocity_cutoff_hz = 12.0;
        w.estimator.contact_on_n = 100.0;
        w.model.gravity_mps2 = 9.7;
        w.model.com_height_m = 0.8;
        let p = EstimatorParams::for_walking(&w);
        assert_eq!(
            (
                p.velocity_cutoff_hz,
                p.contact_on_n,
                p.gravity,
                p.com_height_m
            ),
            (12.0, 100.0, 9.7, 0.8)
        );
        assert_eq!(p.dt, 1e-3);
    }
}
