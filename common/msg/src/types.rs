//! The message types. Every one is fixed-size (`#[repr(C)]`, no heap), zero-copy on iceoryx2 under
//! a versioned type name, serialisable with serde, and has a ROS 2 schema and CDR form.
//!
//! Units are SI; frames follow the world convention (x forward, y left, z up) unless a field says
//! otherwise. Bump the `/vN` of a type name whenever its layout changes, so that a process built
//! against the old layout is refused by iceoryx2 instead of misreading samples.

use crate::message;
// The ZeroCopySend derive names the trait unqualified.
use iceoryx2::prelude::ZeroCopySend;

/// Largest number of joints a joint message carries.
pub const MAX_JOINTS: usize = 32;
/// Largest number of MPC intervals a plan message carries.
pub const MAX_PLAN_INTERVALS: usize = 32;
/// Largest number of footholds a plan message shows (the next that can move, and after it).
pub const MAX_PLAN_FOOTHOLDS: usize = 3;
/// Samples of the feet ahead that a plan message carries (`PatternPlan::feet_ahead`).
pub const PLAN_FEET_AHEAD: usize = 16;
/// Largest number of CAN frames one raw-frame sample carries; a tick with more is published as
/// several samples.
pub const MAX_FRAMES: usize = 32;
/// Largest number of obstacles the simulator reports.
pub const MAX_OBSTACLES: usize = 8;
/// Largest number of footholds a footstep-list walk request carries.
pub const MAX_LIST_FOOTHOLDS: usize = capstep_config::MAX_LIST_FOOTHOLDS;

message! {
    /// The stamp every sample carries.
    Header = "capstep_msgs/msg/Header", "capstep/Header/v1" {
        /// 1 kHz bus tick the sample belongs to.
        tick: u64,
        /// Monotonic stamp when it was produced \[ns\].
        stamp_ns: u64,
        /// Per-publisher sequence number, +1 per sample: a jump is a gap.
        seq: u64,
    }
}

message! {
    /// Joint encoders and drive feedback, from can-io.
    JointState = "capstep_msgs/msg/JointState", "capstep/JointState/v2" {
        /// Stamp.
        header: Header,
        /// Number of joints (the rest of each array is zero).
        count: u32,
        /// Whether this tick's feedback of the joint arrived and decoded (false: its values are
        /// the last good ones and must not be trusted as new).
        fresh: [bool; MAX_JOINTS],
        /// Drive state per joint (0 damped, 1 position, 2 torque, 3 off, 4 fault).
        drive_state: [u8; MAX_JOINTS],
        /// Positions \[rad\].
        position: [f64; MAX_JOINTS],
        /// Velocities [rad/s].
        velocity: [f64; MAX_JOINTS],
        /// Efforts [N m].
        effort: [f64; MAX_JOINTS],
    }
}

message! {
    /// Pelvis IMU, sensor frame.
    Imu = "capstep_msgs/msg/Imu", "capstep/Imu/v1" {
        /// Stamp.
        header: Header,
        /// Angular velocity [rad/s].
        gyro: [f64; 3],
        /// Specific force [m/s^2].
        accel: [f64; 3],
    }
}

message! {
    /// Ankle force/torque sensors, sensor frames: force (x, y, z) \[N\] then torque (x, y, z) [N m].
    FootWrench = "capstep_msgs/msg/FootWrench", "capstep/FootWrench/v1" {
        /// Stamp.
        header: Header,
        /// Left ankle.
        left: [f64; 6],
        /// Right ankle.
        right: [f64; 6],
    }
}

message! {
    /// The estimator's state of the robot (paper sections 2.5 and 3.6).
    StateEstimate = "capstep_msgs/msg/StateEstimate", "capstep/StateEstimate/v5" {
        /// Stamp.
        header: Header,
        /// Sequence number of the joint sample it was computed from (0: none), so that the
        /// latency from a sensor sample to a command can be traced through the chain.
        joints_seq: u64,
        /// Sequence number of the oldest joint sample received since the previous estimate (0:
        /// none): with `joints_seq`, the samples it consumed, for replays.
        joints_from_seq: u64,
        /// Sequence numbers of the oldest and the newest IMU sample it integrated since the
        /// previous estimate (0: none), for replays.
        imu_from_seq: u64,
        /// See `imu_from_seq`.
        imu_seq: u64,
        /// Sequence number of the newest F/T sample it used (0: none), for replays.
        ft_seq: u64,
        /// Base orientation, quaternion (w, x, y, z).
        base_orientation: [f64; 4],
        /// CoM position \[m\].
        com_pos: [f64; 3],
        /// CoM velocity [m/s].
        com_vel: [f64; 3],
        /// Capture point, x and y \[m\] (eq. 15).
        cp: [f64; 2],
        /// Whether the left and right foot are in contact.
        contact: [bool; 2],
        /// Sole centres of the left and right foot, in the frame of `com_pos` \[m\]: a foot in
        /// contact is where it touched down (leg odometry), a foot in the air where the
        /// kinematics put it.
        feet: [[f64; 3]; 2],
        /// Pelvis position, in the frame of `com_pos` \[m\]: with `base_orientation` and the joint
        /// sample `joints_seq`, the pose of every link.
        base_pos: [f64; 3],
    }
}

message! {
    /// A walk request for the footstep planner, in one of three forms (`kind`): straight steps,
    /// a velocity command, or a list of footholds.
    WalkCommand = "capstep_msgs/msg/WalkCommand", "capstep/WalkCommand/v4" {
        /// Stamp.
        header: Header,
        /// Request number, chosen by the requester from 1 (0: the walk pattern-gen was started
        /// with). pattern-gen's announcements carry the number of the walk they announce, so a
        /// message with the number of the walk it plans or holds pending is not a new request. A
        /// velocity command is repeated under new numbers to hold it.
        id: u64,
        /// 0: steps (`steps`, `first_swing`, `step_length`, `step_width`, `start_delay`), 1: a
        /// velocity command (`velocity`), 2: a footstep list (`frame`, `foothold_*`).
        kind: u8,
        /// Number of steps.
        steps: u32,
        /// 0: left swings first, 1: right.
        first_swing: u8,
        /// Forward distance of each foothold from the support foot \[m\].
        step_length: f64,
        /// Lateral distance between the feet \[m\].
        step_width: f64,
        /// Standing time before the first weight shift \[s\].
        start_delay: f64,
        /// The bus tick at which the walk's time is 0: in pattern-gen's announcements, so that a
        /// restarted pattern-gen (or a replay) takes the walk up where the clock has it; 0 in a
        /// request (taken at once).
        origin_tick: u64,
        /// Forward [m/s], leftward [m/s] and turning [rad/s] speed, in the support foot's frame.
        velocity: [f64; 3],
        /// The footholds' frame: 0 the world, 1 the support foot's.
        frame: u8,
        /// How many footholds the list holds.
        foothold_count: u32,
        /// Each foothold's sole centre x, y \[m\] and heading \[rad\].
        footholds: [[f64; 3]; MAX_LIST_FOOTHOLDS],
        /// Whether each is for the left foot.
        foothold_left: [bool; MAX_LIST_FOOTHOLDS],
    }
}

/// First request number of `capstep teleop` on `plan/walk` (the scenario's operator numbers from
/// 1): the requesters' numbers never meet.
pub const WALK_IDS_TELEOP: u64 = 1 << 48;
/// First request number of the viz node's `/cmd_vel`.
pub const WALK_IDS_VIZ: u64 = 2 << 48;

/// The next request number of a requester numbering from `base`, at bus tick `tick`, after its
/// `last`: increasing, and past the numbers of an earlier run of the requester (they count the
/// bus's ticks), which pattern-gen would take for requests it knows.
pub fn next_walk_id(base: u64, tick: u64, last: u64) -> u64 {
    base.saturating_add(tick).max(last.saturating_add(1))
}

/// Walk `w` as request (or announcement) number `id`. A list longer than the message holds is
/// cut at [`MAX_LIST_FOOTHOLDS`] (the planner refuses such a list before it is sent).
pub fn walk_message(id: u64, w: &capstep_config::Walk) -> WalkCommand {
    use capstep_config::{FootholdFrame, Side, Walk};
    let mut m = WalkCommand {
        id,
        ..WalkCommand::default()
    };
    match w {
        Walk::Steps(w) => {
            m.steps = w.steps as u32;
            m.first_swing = match w.first_swing {
                Side::Left => 0,
                Side::Right => 1,
            };
            m.step_length = w.step_length_m;
            m.step_width = w.step_width_m;
            m.start_delay = w.start_delay_s;
        }
        Walk::Velocity(v) => {
            m.kind = 1;
            m.velocity = [v.vx_mps, v.vy_mps, v.yaw_rate_rps];
        }
        Walk::Footsteps(list) => {
            m.kind = 2;
            m.frame = u8::from(list.frame == FootholdFrame::Support);
            for (k, f) in list.footholds.iter().take(MAX_LIST_FOOTHOLDS).enumerate() {
                m.footholds[k] = [f.x_m, f.y_m, f.yaw_rad];
                m.foothold_left[k] = f.side == Side::Left;
                m.foothold_count = k as u32 + 1;
            }
        }
    }
    m
}

/// Why a `plan/walk` message names no walk.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WalkMessageError {
    /// `kind` is none of the three forms.
    #[error("kind {0} is not a walk request's form (0 steps, 1 velocity, 2 footstep list)")]
    Kind(u8),
    /// `frame` is neither frame.
    #[error("frame {0} is not a footstep list's frame (0 world, 1 support)")]
    Frame(u8),
    /// More footholds than the message holds.
    #[error("foothold_count {0} exceeds the {MAX_LIST_FOOTHOLDS} the message holds")]
    Count(u32),
}

/// The walk a message asks for (or announces).
///
/// # Errors
/// [`WalkMessageError`] for a form, frame or count the message cannot mean.
pub fn walk_request(m: &WalkCommand) -> Result<capstep_config::Walk, WalkMessageError> {
    use capstep_config::{
        FootholdFrame, FootholdRequest, FootstepList, Side, VelocityCommand, Walk, WalkRequest,
    };
    let side = |left: bool| if left { Side::Left } else { Side::Right };
    match m.kind {
        0 => Ok(Walk::Steps(WalkRequest {
            steps: m.steps as usize,
            step_length_m: m.step_length,
            step_width_m: m.step_width,
            first_swing: side(m.first_swing == 0),
            start_delay_s: m.start_delay,
        })),
        1 => Ok(Walk::Velocity(VelocityCommand {
            vx_mps: m.velocity[0],
            vy_mps: m.velocity[1],
            yaw_rate_rps: m.velocity[2],
        })),
        2 => {
            let frame = match m.frame {
                0 => FootholdFrame::World,
                1 => FootholdFrame::Support,
                f => return Err(WalkMessageError::Frame(f)),
            };
            let n = m.foothold_count as usize;
            if n > MAX_LIST_FOOTHOLDS {
                return Err(WalkMessageError::Count(m.foothold_count));
            }
            let footholds = (0..n)
                .map(|k| FootholdRequest {
                    x_m: m.footholds[k][0],
                    y_m: m.footholds[k][1],
                    yaw_rad: m.footholds[k][2],
                    side: side(m.foothold_left[k]),
                })
                .collect();
            Ok(Walk::Footsteps(FootstepList { frame, footholds }))
        }
        k => Err(WalkMessageError::Kind(k)),
    }
}

message! {
    /// The pattern generator's plan: the CoM over the horizon as piecewise-constant jerk per axis
    /// (eq. 5), the footholds, and the swing target. Valid from `valid_from_tick` (logical
    /// execution time) until `t0 + first + (n - 1) ts`.
    PatternPlan = "capstep_msgs/msg/PatternPlan", "capstep/PatternPlan/v10" {
        /// Stamp; `header.tick` is the tick whose state the plan was computed from.
        header: Header,
        /// Sequence number of the state estimate it was computed from (0: none yet), so that a
        /// replay feeds the generator exactly its inputs.
        estimate_seq: u64,
        /// First tick at which the plan may be used.
        valid_from_tick: u64,
        /// Time the plan starts from \[s\].
        t0: f64,
        /// Length of the first interval \[s\].
        first: f64,
        /// Ts \[s\].
        ts: f64,
        /// h / g [s^2].
        h_over_g: f64,
        /// Number of intervals.
        n: u32,
        /// 0: solved, 1: last plan reused, 2: nominal plan.
        source: u8,
        /// The QP solver of `mpc.solver`: 0 active-set, 1 Clarabel.
        solver: u8,
        /// Each axis' solve, x and y: 0 solved, 1 infeasible, 2 iteration bound, 3 time bound,
        /// 4 not solved (bad input); a replay re-creates a time bound from it.
        qp_status: [u8; 2],
        /// Each axis' solver iterations, x and y.
        qp_iterations: [u32; 2],
        /// CoM state at t0 per axis: position, velocity, acceleration.
        state0: [[f64; 3]; 2],
        /// Jerk of each interval per axis [m/s^3].
        jerk: [[f64; MAX_PLAN_INTERVALS]; 2],
        /// Left and right foot positions now (x, y, z) \[m\].
        feet: [[f64; 3]; 2],
        /// Left and right sole headings now \[rad\].
        feet_yaw: [f64; 2],
        /// Heading of the frame the MPC solved in, the support's \[rad\]: `jerk`, `state0` and
        /// every other x, y pair are in the world's axes.
        frame_yaw: f64,
        /// Whether the left and right foot are on the ground.
        contact: [bool; 2],
        /// Desired ZMP now, x and y (eq. 20) \[m\].
        zmp_des: [f64; 2],
        /// Filtered capture-point error now, measured minus reference, x and y (eq. 19) \[m\].
        cp_error: [f64; 2],
        /// Variation dF of the next foothold that can still move, x and y (eq. 11) \[m\].
        foothold_shift: [f64; 2],
        /// Where the plan's footholds lie in the estimator's frame: measured minus planned
        /// position of the support, x and y \[m\]; the estimate is moved by it before use.
        support_offset: [f64; 2],
        /// The velocity command being followed (forward, leftward [m/s], turning [rad/s]), zero
        /// when none is.
        velocity_command: [f64; 3],
        /// Tick at which the walk being planned was accepted from `plan/walk` (0: the walk the
        /// process was started with); a walk that continues another keeps its time, and tick.
        walk_tick: u64,
        /// Number of the walk request being planned (`WalkCommand.id`; 0: the walk the process
        /// was started with). It changes, with `walk_tick` kept, when a request continues a walk.
        walk_id: u64,
        /// Walk requests this process refused since it started (a restarted one counts from 0).
        walks_refused: u64,
        /// Velocity commands that lapsed unrenewed (`drive.command_timeout_s`) since it started.
        commands_timed_out: u64,
        /// Wall time the pattern-gen process spent on this tick (CP control and both QPs) \[us\];
        /// 0 where it is not measured (lockstep runs, replays), so that it never makes two logs
        /// of the same inputs differ.
        compute_us: f64,
        /// Reference capture point now, x and y (eq. 15-17), in the plan's frame \[m\].
        cp_ref: [f64; 2],
        /// ZMP shift of the capture-point control now, x and y (eq. 20: `dz = k_cp dxi`, plus
        /// any injected offset) \[m\].
        dz: [f64; 2],
        /// The ZMP the plan commands now, x and y (eq. 1) \[m\]: the pivot that drives its CoM,
        /// off the sole's ZMP by the swing leg's share (`model.swing_leg_cmp_gain_s2`).
        zmp_cmd: [f64; 2],
        /// How many footholds `foothold_*` hold: the next that can still move, and those after
        /// it, up to [`MAX_PLAN_FOOTHOLDS`].
        foothold_count: u32,
        /// Their reference positions from the footstep planner, in the plan's frame \[m\].
        foothold_ref: [[f64; 2]; MAX_PLAN_FOOTHOLDS],
        /// Their headings \[rad\].
        foothold_yaw: [f64; MAX_PLAN_FOOTHOLDS],
        /// Where each is meant to be now: the reference plus its variation dF (eq. 11) \[m\].
        foothold_target: [[f64; 2]; MAX_PLAN_FOOTHOLDS],
        /// Whether each is for the left foot.
        foothold_left: [bool; MAX_PLAN_FOOTHOLDS],
        /// Spacing of `feet_ahead` \[s\].
        feet_ahead_dt: f64,
        /// Both feet (left x, y, z \[m\], yaw \[rad\], right x, y, z, yaw) at
        /// `t0 + (k + 1) feet_ahead_dt`, as the plan stands: the swing under way continued, later
        /// swings towards their footholds' targets. Whoever executes the plan follows the feet
        /// through a pause of the plans (a restarting pattern generator) as it follows the CoM.
        feet_ahead: [[f64; 8]; PLAN_FEET_AHEAD],
    }
}

message! {
    /// Joint targets from the whole-body IK.
    JointTargets = "capstep_msgs/msg/JointTargets", "capstep/JointTargets/v3" {
        /// Stamp.
        header: Header,
        /// Sequence number of the plan they were computed from (0: none).
        plan_seq: u64,
        /// Sequence number of the newest plan received (0: none), for replays.
        plans_received_seq: u64,
        /// Sequence number of the oldest plan received since the previous targets (0: none).
        plans_from_seq: u64,
        /// Sequence number of the newest F/T sample the stabilizer used (0: none), for replays.
        ft_seq: u64,
        /// Number of valid joints.
        count: u32,
        /// Positions \[rad\].
        position: [f64; MAX_JOINTS],
    }
}

message! {
    /// Drive commands from the servo.
    ServoCommand = "capstep_msgs/msg/ServoCommand", "capstep/ServoCommand/v4" {
        /// Stamp.
        header: Header,
        /// Sequence number of the first plan this servo received (0: none yet).
        plan_seq_from: u64,
        /// Sequence number of the newest plan received when this was decided (0: none).
        plan_seq: u64,
        /// Sequence number of the first joint targets received (0: none yet).
        targets_seq_from: u64,
        /// Sequence number of the newest joint targets received (0: none).
        targets_seq: u64,
        /// Sequence number of the joint sample whose posture the servo holds until its first
        /// targets (0: none).
        hold_joints_seq: u64,
        /// Sequence number of the newest joint sample received, whose torques the torque limit
        /// used (0: none).
        joints_seq: u64,
        /// Number of valid joints.
        count: u32,
        /// 0: inactive (nothing measured yet: can-io commands nothing, the drives keep what they
        /// latched and their watchdogs damp them), 1: following the targets, 2: holding the last command
        /// or, before the first targets, the posture measured at start (both position control),
        /// 3: re-enabling drives that tripped their watchdog (their power stage off for a tick,
        /// which clears the fault; then held at the posture measured then).
        mode: u8,
        /// Positions \[rad\].
        position: [f64; MAX_JOINTS],
        /// Velocity feed-forward [rad/s].
        velocity: [f64; MAX_JOINTS],
    }
}

message! {
    /// What the servo is doing, and its timing.
    ServoStatus = "capstep_msgs/msg/ServoStatus", "capstep/ServoStatus/v2" {
        /// Stamp.
        header: Header,
        /// 0: inactive, 1: following, 2: holding safely.
        state: u8,
        /// Why it does not follow: 0 it does, 1 no valid plan, 2 stale joint targets.
        reason: u8,
        /// Ticks since the plan it follows was computed.
        plan_age_ticks: u64,
        /// Ticks whose deadline passed before the loop ran.
        missed_ticks: u64,
        /// Last loop period \[us\].
        period_us: f64,
    }
}

message! {
    /// CAN frames can-io sent or received in one tick, all channels (`can/frames`); a tick with
    /// more than MAX_FRAMES frames takes several samples.
    CanFrames = "capstep_msgs/msg/CanFrames", "capstep/CanFrames/v1" {
        /// Stamp.
        header: Header,
        /// Frames in this sample.
        count: u32,
        /// Channel index (buses.toml order).
        channel: [u8; MAX_FRAMES],
        /// 0: received by can-io, 1: sent by can-io.
        direction: [u8; MAX_FRAMES],
        /// 11-bit identifier.
        id: [u32; MAX_FRAMES],
        /// Data length \[bytes\].
        len: [u8; MAX_FRAMES],
        /// Data bytes (frame k in bytes 8k..8k+len).
        data: [[u8; 8]; MAX_FRAMES],
    }
}

message! {
    /// can-io's bus health, per tick (`can/status`): running totals since start.
    CanStatus = "capstep_msgs/msg/CanStatus", "capstep/CanStatus/v2" {
        /// Stamp.
        header: Header,
        /// Frames received.
        frames_received: u64,
        /// Frames sent.
        frames_sent: u64,
        /// Frames with an id the DBC does not define.
        unknown_id: u64,
        /// Frames whose length is not the DBC's.
        wrong_length: u64,
        /// Frames with a value outside the DBC's range (or not a defined mode).
        out_of_range: u64,
        /// Expected frames that did not arrive in their tick.
        missing: u64,
        /// Gaps in the devices' rolling counters (frames lost on the wire).
        counter_gaps: u64,
        /// Commands not sent because a value did not fit the frame.
        unsendable: u64,
        /// Fault bits last reported by each drive.
        drive_faults: [u8; MAX_JOINTS],
        /// Servo commands sent in the tick they were computed for, in answer to that tick's
        /// sensor frames (a process that wakes on its inputs).
        commands_on_time: u64,
        /// Servo commands sent a tick or more after the one they were computed for.
        commands_late: u64,
    }
}

message! {
    /// The simulator's ground truth (`sim/truth`), for tests and plots, never for control.
    SimTruth = "capstep_msgs/msg/SimTruth", "capstep/SimTruth/v1" {
        /// Stamp.
        header: Header,
        /// Simulated time \[s\].
        time: f64,
        /// Pelvis position \[m\].
        base_position: [f64; 3],
        /// Pelvis orientation (w, x, y, z).
        base_orientation: [f64; 4],
        /// Pelvis linear velocity, world [m/s].
        base_linear_velocity: [f64; 3],
        /// Pelvis angular velocity, world [rad/s].
        base_angular_velocity: [f64; 3],
        /// Whole-body CoM \[m\].
        com: [f64; 3],
        /// Whole-body CoM velocity [m/s].
        com_velocity: [f64; 3],
        /// Ground force on the right sole then the left, world \[N\].
        sole_force: [f64; 6],
        /// Sole centre of the right foot then the left, world \[m\].
        sole_position: [f64; 6],
        /// Whether anything but the soles touches the ground or an obstacle.
        other_contact: bool,
        /// External force on the pelvis now (a scenario's push), world \[N\].
        push_force: [f64; 3],
        /// Obstacles placed so far.
        obstacle_count: u32,
        /// Per obstacle: size x, y, z then centre x, y, z \[m\].
        obstacles: [[f64; 6]; MAX_OBSTACLES],
    }
}

/// Range checks of a message's values beyond finiteness (counts within the arrays, a unit
/// quaternion, a usable plan). A sample that fails is rejected where it enters a process.
pub trait InRange {
    /// Why the sample is out of range, or None.
    fn out_of_range(&self) -> Option<&'static str> {
        None
    }
}

fn joints_ok(count: u32) -> bool {
    count as usize <= MAX_JOINTS
}

impl InRange for JointState {
    fn out_of_range(&self) -> Option<&'static str> {
        (!joints_ok(self.count)).then_some("joint count above MAX_JOINTS")
    }
}
impl InRange for JointTargets {
    fn out_of_range(&self) -> Option<&'static str> {
        (!joints_ok(self.count)).then_some("joint count above MAX_JOINTS")
    }
}
impl InRange for ServoCommand {
    fn out_of_range(&self) -> Option<&'static str> {
        if !joints_ok(self.count) {
            Some("joint count above MAX_JOINTS")
        } else if self.mode > 3 {
            Some("unknown servo mode")
        } else {
            None
        }
    }
}
impl InRange for StateEstimate {
    fn out_of_range(&self) -> Option<&'static str> {
        let n2: f64 = self.base_orientation.iter().map(|q| q * q).sum();
        // A default (all-zero) orientation means "not estimated"; anything else must be unit.
        (n2 != 0.0 && (n2 - 1.0).abs() > 1e-3)
            .then_some("base orientation is not a unit quaternion")
    }
}
impl InRange for PatternPlan {
    fn out_of_range(&self) -> Option<&'static str> {
        if self.n == 0 || self.n as usize > MAX_PLAN_INTERVALS {
            Some("plan interval count outside 1..=MAX_PLAN_INTERVALS")
        } else if !(self.ts > 0.0 && self.first > 0.0 && self.first <= self.ts + 1e-9) {
            Some("plan intervals not positive, or first longer than Ts")
        } else if self.valid_from_tick < self.header.tick {
            Some("plan valid before the tick it was computed from")
        } else if self.feet_ahead_dt < 0.0 {
            Some("feet-ahead spacing negative")
        } else {
            None
        }
    }
}
impl InRange for WalkCommand {
    fn out_of_range(&self) -> Option<&'static str> {
        if self.first_swing > 1 {
            Some("first swing is neither left (0) nor right (1)")
        } else if self.kind > 2 {
            Some("kind is none of steps (0), velocity (1), footstep list (2)")
        } else if self.frame > 1 {
            Some("frame is neither the world (0) nor the support (1)")
        } else if self.foothold_count as usize > MAX_LIST_FOOTHOLDS {
            Some("foothold count above MAX_LIST_FOOTHOLDS")
        } else {
            None
        }
    }
}
impl InRange for CanFrames {
    fn out_of_range(&self) -> Option<&'static str> {
        if self.count as usize > MAX_FRAMES {
            Some("frame count above MAX_FRAMES")
        } else if self.len[..self.count as usize].iter().any(|&l| l > 8) {
            Some("frame longer than 8 bytes")
        } else {
            None
        }
    }
}
impl InRange for SimTruth {
    fn out_of_range(&self) -> Option<&'static str> {
        (self.obstacle_count as usize > MAX_OBSTACLES)
            .then_some("obstacle count above MAX_OBSTACLES")
    }
}
impl InRange for CanStatus {}
impl InRange for Imu {}
impl InRange for FootWrench {}
impl InRange for ServoStatus {}

message! {
    /// A diagnostic event of a process (a `tracing` event at warn level or above), so that the
    /// log shows it beside the data.
    LogRecord = "capstep_msgs/msg/LogRecord", "capstep/LogRecord/v1" {
        /// Stamp (the bus tick of the process when it happened).
        header: Header,
        /// 1 trace, 2 debug, 3 info, 4 warn, 5 error.
        level: u8,
        /// The process (node) that logged it, UTF-8, zero-padded.
        node: [u8; 32],
        /// Bytes of `text` used.
        len: u32,
        /// The event: its message and fields, UTF-8, cut at a character boundary to fit.
        text: [[u8; 32]; 8],
    }
}

impl LogRecord {
    /// Capacity of `text` \[bytes\].
    pub const TEXT_BYTES: usize = 256;

    /// A record of `level` from `node` saying `text` (both cut at a character boundary to fit).
    pub fn new(level: u8, node: &str, text: &str) -> Self {
        let mut r = Self {
            level,
            ..Self::default()
        };
        r.node = name_bytes(node);
        let text = cut(text, Self::TEXT_BYTES);
        for (i, b) in text.bytes().enumerate() {
            r.text[i / 32][i % 32] = b;
        }
        r.len = text.len() as u32;
        r
    }

    /// The text.
    pub fn text(&self) -> String {
        let bytes: Vec<u8> = self.text.iter().flatten().copied().collect();
        let n = (self.len as usize).min(Self::TEXT_BYTES);
        String::from_utf8_lossy(&bytes[..n]).into_owned()
    }

    /// The node's name.
    pub fn node(&self) -> String {
        name_str(&self.node)
    }
}

/// Cuts `s` to at most `n` bytes at a character boundary.
fn cut(s: &str, n: usize) -> &str {
    let mut end = s.len().min(n);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// A node's name as a message carries it: UTF-8, zero-padded, cut to fit.
pub fn name_bytes(name: &str) -> [u8; 32] {
    let mut b = [0; 32];
    let name = cut(name, b.len());
    b[..name.len()].copy_from_slice(name.as_bytes());
    b
}

/// The name in `bytes` (UTF-8, zero-padded).
pub fn name_str(bytes: &[u8; 32]) -> String {
    let n = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..n]).into_owned()
}

/// Largest number of input (or output) ports a [`NodeStep`] accounts for.
pub const MAX_PORTS: usize = 8;

/// Largest number of runs of input samples a [`NodeStep`] names: one per input, and room for a
/// few more where a queue dropped samples between two reads of one step or two publishers took
/// turns.
pub const MAX_RUNS: usize = MAX_PORTS + 4;

message! {
    /// What one step of a node consumed and produced, so that a replay can feed the node exactly
    /// the samples it was given and find what it published. Input samples are named in runs: a
    /// run is a stretch of the samples one input was offered, in the order offered, that one
    /// publisher numbered one after the other (the first named by the tick and sequence number
    /// in its header). However many samples a queue dropped within the step, the samples before
    /// and after the drop are two runs.
    NodeStep = "capstep_msgs/msg/NodeStep", "capstep/NodeStep/v2" {
        /// Stamp: the step's tick; its sequence number begins at 1 with each life of the node.
        header: Header,
        /// The node, UTF-8, zero-padded.
        node: [u8; 32],
        /// Periods its driver skipped so far in this life of the node, up to this step.
        missed_periods: u64,
        /// Whether the step returned an error.
        failed: bool,
        /// Input ports, in the order the node declares them.
        inputs: u32,
        /// Samples each input was offered for the step (through its gate, admitted or not).
        offered: [u32; MAX_PORTS],
        /// Runs named below, in input order and, within an input, in the order offered.
        runs: u32,
        /// Runs of the step that did not fit in the record (0: it names every sample offered).
        runs_lost: u32,
        /// The input port of each run.
        run_port: [u32; MAX_RUNS],
        /// Samples in each run.
        run_count: [u32; MAX_RUNS],
        /// Tick of each run's first sample.
        run_first_tick: [u64; MAX_RUNS],
        /// Sequence number of each run's first sample (the next ones follow it by one).
        run_first_seq: [u64; MAX_RUNS],
        /// Tick of each run's last sample.
        run_last_tick: [u64; MAX_RUNS],
        /// Output ports, in the order the node declares them.
        outputs: u32,
        /// Samples each output published in the step.
        published: [u32; MAX_PORTS],
    }
}

impl NodeStep {
    /// The node's name.
    pub fn node(&self) -> String {
        name_str(&self.node)
    }
}

impl InRange for NodeStep {
    fn out_of_range(&self) -> Option<&'static str> {
        if self.inputs as usize > MAX_PORTS || self.outputs as usize > MAX_PORTS {
            Some("port count above MAX_PORTS")
        } else if self.runs as usize > MAX_RUNS {
            Some("run count above MAX_RUNS")
        } else {
            None
        }
    }
}

/// `msg` without the fields that measure the run rather than follow from a node's inputs (a
/// step's compute time, the period between steps), which a replay cannot reproduce.
pub fn without_measurements<T: std::any::Any>(mut msg: T) -> T {
    let any = &mut msg as &mut dyn std::any::Any;
    if let Some(p) = any.downcast_mut::<PatternPlan>() {
        p.compute_us = 0.0;
    } else if let Some(s) = any.downcast_mut::<ServoStatus>() {
        s.period_us = 0.0;
    }
    msg
}

impl InRange for LogRecord {
    fn out_of_range(&self) -> Option<&'static str> {
        if self.len as usize > Self::TEXT_BYTES {
            Some("text length above 256")
        } else if !(1..=5).contains(&self.level) {
            Some("level outside 1..=5")
        } else {
            None
        }
    }
}

/// A message that carries a [`Header`].
pub trait Stamped {
    /// The stamp.
    fn header(&self) -> &Header;
    /// The stamp, to fill in before publishing.
    fn header_mut(&mut self) -> &mut Header;
    /// On a topic that many nodes publish (`log`, `node/steps`): the node that published it,
    /// whose samples the header's sequence number counts.
    fn publisher_name(&self) -> Option<&[u8; 32]> {
        None
    }
}

macro_rules! stamped {
    ($($t:ty),* ; named $($n:ty),* $(,)?) => {
        $(impl Stamped for $t {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        })*
        $(impl Stamped for $n {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
            fn publisher_name(&self) -> Option<&[u8; 32]> {
                Some(&self.node)
            }
        })*
    };
}

stamped!(
    JointState,
    Imu,
    FootWrench,
    StateEstimate,
    WalkCommand,
    PatternPlan,
    JointTargets,
    ServoCommand,
    ServoStatus,
    CanFrames,
    CanStatus,
    SimTruth;
    named LogRecord,
    NodeStep,
);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cdr::{CdrField, CdrWriter, Ros2Message};

    #[test]
    fn header_schema_and_bytes() {
        assert_eq!(
            Header::schema(),
            "uint64 tick\nuint64 stamp_ns\nuint64 seq\n"
        );
        let h = Header {
            tick: 1,
            stamp_ns: 2,
            seq: 3,
        };
        let mut w = CdrWriter::new();
        h.encode(&mut w);
        assert_eq!(w.bytes().len(), 4 + 24);
        assert_eq!(Header::decode(w.bytes()), Ok(h));
    }

    #[test]
    fn nested_schema_lists_dependencies_once() {
        let s = PatternPlan::schema();
        assert!(
            s.starts_with(
                "capstep_msgs/Header header\nuint64 estimate_seq\nuint64 valid_from_tick\n"
            ),
            "{s}"
        );
        assert!(s.contains("float64[6] state0\n"));
        assert!(s.contains("float64[64] jerk\n"));
        assert!(s.contains("bool[2] contact\n"));
        assert_eq!(s.matches("MSG: capstep_msgs/msg/Header").count(), 0);
        assert_eq!(s.matches("MSG: capstep_msgs/Header").count(), 1, "{s}");
    }

    #[test]
    fn every_message_round_trips() {
        let mut plan = PatternPlan::default();
        plan.header.seq = 9;
        plan.n = 15;
        plan.jerk[1][14] = -3.25;
        plan.contact = [true, false];
        let mut w = CdrWriter::new();
        plan.encode(&mut w);
        assert_eq!(PatternPlan::decode(w.bytes()), Ok(plan));
        let mut js = JointState {
            count: 12,
            ..JointState::default()
        };
        js.position[11] = 0.5;
        js.encode(&mut w);
        assert_eq!(JointState::decode(w.bytes()), Ok(js));
        assert!(js.finite());
        js.velocity[3] = f64::NAN;
        assert!(!js.finite());
    }

    #[test]
    fn range_checks_catch_what_finiteness_does_not() {
        let mut j = JointState::default();
        assert_eq!(j.out_of_range(), None);
        j.count = 33;
        assert!(j.out_of_range().is_some());
        let mut e = StateEstimate {
            base_orientation: [1.0, 0.0, 0.0, 0.0],
            ..StateEstimate::default()
        };
        assert_eq!(e.out_of_range(), None);
        e.base_orientation = [0.5, 0.0, 0.0, 0.0];
        assert!(e.out_of_range().is_some());
        let mut p = PatternPlan {
            n: 15,
            ts: 0.1,
            first: 0.05,
            valid_from_tick: 5,
            ..PatternPlan::default()
        };
        assert_eq!(p.out_of_range(), None);
        p.first = 0.2;
        assert!(p.out_of_range().is_some());
        p.first = 0.05;
        p.feet_ahead_dt = -0.05;
        assert!(p.out_of_range().is_some());
        p.feet_ahead_dt = 0.05;
        p.n = 0;
        assert!(p.out_of_range().is_some());
    }

    #[test]
    #[allow(unsafe_code)]
    fn type_names_are_versioned() {
        // SAFETY: type_name only returns the string given to the derive.
        let name = unsafe { PatternPlan::type_name() };
        assert_eq!(name, "capstep/PatternPlan/v10");
    }
}
