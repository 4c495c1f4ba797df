//! The walking-pattern generator: footstep planner, capture-point control and the
//! footstep-adjusting MPC composed into one 200 Hz step (paper Figure 6).
//!
//! Each tick at time t, from the estimated CoM position and velocity:
//! 1. footholds whose swing target froze (last `freeze_s` of single support) are fixed;
//! 2. per axis, the CP error `xi - xi_ref(t)` is low-pass filtered (section 3.6) and turned into
//!    `dz = k_cp dead_zone(dxi)` (eq. 19-20); `Z_des = Z_ref + dz` over the horizon (eq. 21-22);
//! 3. the MPC (eq. 9-14, 23) is solved from `x_k = [x, xd, omega^2 (x - z_cmd)]`, where `z_cmd` is
//!    the ZMP the last plan commands now. Only position and velocity are fed back; the
//!    acceleration comes from the command, never from a measurement, so the loop has no
//!    algebraic feedback of the ZMP (the ill-posedness the paper avoids, section 1). Started
//!    from the last plan instead (`mpc.initial_state = "plan"`, the robot's), the plan takes the
//!    measured capture point's excess over a dead zone into its velocity (eq. 15-17), and its
//!    ZMP may use a fixed support's sole (`mpc.plan_follows_cp`), so that it sees a push's
//!    divergence. The prediction's ZMP is the pivot that drives the CoM, off the sole's ZMP by
//!    the swing leg's share (`model.swing_leg_cmp_gain_s2`); the next foot's step bound (eq. 14)
//!    always holds the place it stands on;
//! 4. the swing foot is re-targeted to `F_ref + dF_1` (eq. 24); while that foothold lies on the
//!    bound the swing can still reach and the capture point at touchdown beyond it, the touchdown
//!    is put off by one tick, with the rest of the walk (`swing.max_delay_s`, not in the paper).
//!    With `timing.adaptation` a push may also bring that touchdown forward, before the MPC
//!    solves (step 0: [`crate::timing`]).
//!
//! The answer is a [`Plan`]: the CoM and ZMP over the next `N Ts` as a trajectory object that a
//! faster loop samples without the solver.
//!
//! Fallback: if a solve fails (solver status or non-finite data), the tick returns the last valid
//! plan, which stays usable until its horizon ends (1.5 s with Table 1), and counts the failure;
//! footholds keep their last adjustment. If no valid plan covers the tick, the generator builds
//! the nominal plan, ZMP on the reference with no footstep change, from the current state, and
//! only if that is impossible too (non-finite state) does the tick return an error.

use nalgebra::Vector3;
use serde::Serialize;

use crate::cp_control::{CpController, dead_zone};
use crate::filter::{FilterError, LowPass};
use crate::footstep::{
    FootstepPlan, PlanError, Segment, SegmentKind, Walk, WalkRequest, ZmpWeights,
};
use crate::lipm::{advance, capture_point};
use crate::mpc::{AxisInput, AxisMpc, MpcError, StepBound};
use crate::params::{
    InitialState, MAX_ADJUSTABLE_STEPS, MAX_HORIZON_STEPS, QpSolverKind, WalkingParams,
};
use crate::plane::{
    FootPose, angle_diff, inner_box, inner_box_about, inner_box_scale, rotate, unrotate,
};
use crate::qp::{QpStatus, SolveBudget, Unlimited};
use crate::swing::{FootState, SwingTrajectory, along};
use crate::{Axis, Side};
use capstep_config::VelocityCommand;

/// Why the pattern generator could not be built or could not produce any plan.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PatternError {
    /// The walk request is out of range.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// The MPC could not be set up.
    #[error("MPC setup: {0}")]
    Setup(MpcError),
    /// The CP filter could not be built.
    #[error(transparent)]
    Filter(#[from] FilterError),
    /// The tick's time is not finite; nothing was changed.
    #[error("non-finite tick time")]
    BadTime,
    /// The estimated state is not finite and there is no plan to fall back to.
    #[error("non-finite CoM estimate and no valid plan to fall back to")]
    NoPlan,
}

/// Estimated CoM state, per axis (x, y).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ComEstimate {
    /// Position \[m\].
    pub pos: [f64; 2],
    /// Velocity [m/s].
    pub vel: [f64; 2],
}

/// Where the plan's frame lies in the estimator's. The CP error of eq. 19 is the robot's against
/// its support; the estimator measures by leg odometry and the plan keeps its own footholds, and
/// every landing a few millimetres off (leg compliance, a slip) carries over into odometry: walking
/// in place for 20 s, the simulated soles crept 8 cm forward of the plan's, and the CP error with
/// them, with no disturbance at all. So the estimate is moved onto the plan's footholds: the
/// offset is the mean of measured minus planned position over the feet that are on the ground in
/// both, renewed at every tick (a landing error enters at touchdown, once), kept while no foot is.
///
/// Only moved, not turned: a turn of the estimate against the plan (the estimator's integrated
/// yaw, a sole that slipped round) turns the CoM about its support by as much, a millimetre per
/// degree at the CoM's 0.05 m from the sole. Turned as well, by the soles' measured heading
/// error, the simulated robot's undisturbed walk moved by 1 mrad a step, and after the 49.4 N s
/// forward push of `tests/sim.rs` (the robot twisted 0.01-0.03 rad) it fell where moved only it
/// recovers.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SupportFrame {
    offset: [f64; 2],
}

impl SupportFrame {
    /// Re-anchors on the feet on the ground both as `measured` (left, right) and as `planned`.
    pub fn update(
        &mut self,
        measured: &[[f64; 3]; 2],
        measured_contact: [bool; 2],
        planned: &[FootState; 2],
        planned_contact: [bool; 2],
    ) {
        let mut sum = [0.0; 2];
        let mut n = 0.0;
        for side in 0..2 {
            let d = [0, 1].map(|a| measured[side][a] - planned[side].pos[a]);
            if measured_contact[side] && planned_contact[side] && d.iter().all(|v| v.is_finite()) {
                sum[0] += d[0];
                sum[1] += d[1];
                n += 1.0;
            }
        }
        if n > 0.0 {
            self.offset = sum.map(|v| v / n);
        }
    }

    /// Measured minus planned position of the support, x and y \[m\].
    pub fn offset(&self) -> [f64; 2] {
        self.offset
    }

    /// `com` (estimator's frame) in the plan's frame.
    pub fn to_plan(&self, com: &ComEstimate) -> ComEstimate {
        ComEstimate {
            pos: [com.pos[0] - self.offset[0], com.pos[1] - self.offset[1]],
            vel: com.vel,
        }
    }
}

/// The CoM and ZMP over the horizon, from one solve: piecewise-constant jerk (eq. 5) over a first
/// interval of `first` and then intervals of `ts`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    /// Time the plan starts from \[s\].
    pub t0: f64,
    /// Length of the first interval \[s\].
    pub first: f64,
    /// Ts \[s\].
    pub ts: f64,
    /// Number of intervals.
    pub n: usize,
    /// h / g [s^2].
    pub h_over_g: f64,
    /// State at the start of each interval, per axis.
    states: [[Vector3<f64>; MAX_HORIZON_STEPS + 1]; 2],
    /// Jerk of each interval, per axis [m/s^3].
    jerk: [[f64; MAX_HORIZON_STEPS]; 2],
}

/// One axis of a plan at an instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlanSample {
    /// CoM position \[m\].
    pub pos: f64,
    /// CoM velocity [m/s].
    pub vel: f64,
    /// CoM acceleration [m/s^2].
    pub acc: f64,
    /// ZMP \[m\].
    pub zmp: f64,
}

impl Plan {
    fn new(t0: f64, first: f64, ts: f64, n: usize, h_over_g: f64) -> Self {
        Self {
            t0,
            first,
            ts,
            n,
            h_over_g,
            states: [[Vector3::zeros(); MAX_HORIZON_STEPS + 1]; 2],
            jerk: [[0.0; MAX_HORIZON_STEPS]; 2],
        }
    }

    fn set_axis(&mut self, axis: Axis, x0: Vector3<f64>, jerk: impl Iterator<Item = f64>) {
        let a = axis.index();
        self.states[a][0] = x0;
        for (i, u) in jerk.take(self.n).enumerate() {
            self.jerk[a][i] = u;
            let d = if i == 0 { self.first } else { self.ts };
            self.states[a][i + 1] = advance(&self.states[a][i], u, d);
        }
    }

    /// This plan, solved along the axes of a frame of heading `yaw`, along the world's: the
    /// rotation is linear, so the states and jerks turn as vectors (unchanged for `yaw = 0`).
    fn rotated(mut self, yaw: f64) -> Self {
        if yaw == 0.0 {
            return self;
        }
        for i in 0..=self.n {
            for k in 0..3 {
                let v = rotate(yaw, [self.states[0][i][k], self.states[1][i][k]]);
                self.states[0][i][k] = v[0];
                self.states[1][i][k] = v[1];
            }
        }
        for i in 0..self.n {
            let v = rotate(yaw, [self.jerk[0][i], self.jerk[1][i]]);
            self.jerk[0][i] = v[0];
            self.jerk[1][i] = v[1];
        }
        self
    }

    /// The plan of a message's fields (both axes' initial state and jerks), so that a consumer
    /// samples it exactly as the generator does. Intervals beyond [`MAX_HORIZON_STEPS`] or the
    /// jerks given are dropped.
    pub fn from_parts(
        t0: f64,
        first: f64,
        ts: f64,
        h_over_g: f64,
        state0: [Vector3<f64>; 2],
        jerks: [&[f64]; 2],
    ) -> Self {
        let n = jerks[0]
            .len()
            .min(jerks[1].len())
            .clamp(1, MAX_HORIZON_STEPS);
        let mut plan = Self::new(t0, first, ts, n, h_over_g);
        for axis in [Axis::X, Axis::Y] {
            let a = axis.index();
            plan.set_axis(axis, state0[a], jerks[a].iter().copied());
        }
        plan
    }

    /// CoM state at `t0` along `axis`: position, velocity, acceleration.
    pub fn state0(&self, axis: Axis) -> Vector3<f64> {
        self.states[axis.index()][0]
    }

    /// Jerk of each interval along `axis` [m/s^3].
    pub fn jerks(&self, axis: Axis) -> &[f64] {
        &self.jerk[axis.index()][..self.n]
    }

    /// End of the horizon \[s\]: past it the plan says nothing.
    pub fn valid_until(&self) -> f64 {
        self.t0 + self.first + (self.n - 1) as f64 * self.ts
    }

    /// Whether `t` lies within the plan.
    pub fn covers(&self, t: f64) -> bool {
        t >= self.t0 - 1e-12 && t <= self.valid_until()
    }

    /// Sample of `axis` at `t` (clamped to the plan's span).
    pub fn sample(&self, axis: Axis, t: f64) -> PlanSample {
        let a = axis.index();
        let tau = (t - self.t0).clamp(0.0, self.valid_until() - self.t0);
        // A one-interval plan has no second interval to index.
        let (i, start) = if tau < self.first || self.n < 2 {
            (0, 0.0)
        } else {
            let i = (1 + ((tau - self.first) / self.ts).floor() as usize).min(self.n - 1);
            (i, self.first + (i - 1) as f64 * self.ts)
        };
        let x = advance(&self.states[a][i], self.jerk[a][i], tau - start);
        PlanSample {
            pos: x[0],
            vel: x[1],
            acc: x[2],
            zmp: x[0] - self.h_over_g * x[2],
        }
    }
}

/// How a tick's plan was obtained.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub enum PlanSource {
    /// Both axes' QPs solved this tick.
    #[default]
    Solved,
    /// A solve failed; the last valid plan is reused.
    LastPlan,
    /// A solve failed and no plan covered the tick: ZMP on the reference, no footstep change.
    Nominal,
}

/// Per-axis diagnostics of one tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AxisReport {
    /// Reference ZMP now (centre of the allowed region) \[m\].
    pub zmp_ref: f64,
    /// Desired ZMP now, z_ref + dz (eq. 20) \[m\].
    pub zmp_des: f64,
    /// ZMP the plan commands now \[m\].
    pub zmp_cmd: f64,
    /// Measured capture point \[m\].
    pub cp: f64,
    /// Reference capture point \[m\].
    pub cp_ref: f64,
    /// Filtered CP error \[m\].
    pub cp_error: f64,
    /// dz of eq. 20 plus any injected ZMP offset \[m\].
    pub dz: f64,
    /// Lower and upper bound of the allowed ZMP region now \[m\].
    pub region: (f64, f64),
}

/// What one tick produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// The plan to execute from now on.
    pub plan: Plan,
    /// Where it came from.
    pub source: PlanSource,
    /// Per axis (x, y).
    pub axes: [AxisReport; 2],
    /// Left and right foot now.
    pub feet: [FootState; 2],
    /// Whether the left and right foot are on the ground.
    pub contact: [bool; 2],
    /// Index of the first foothold that can still move.
    pub next_foothold: usize,
    /// Solve time is measured by the caller; iterations per axis are here.
    pub iterations: [u32; 2],
    /// The solver's status per axis (`Unsolved` where no solve ran: a non-finite estimate).
    pub status: [QpStatus; 2],
    /// The solver that ran.
    pub solver: QpSolverKind,
    /// Heading of the frame the MPC solved in: the support's \[rad\].
    pub frame_yaw: f64,
    /// The share of the ZMP regions' area over the horizon that the MPC could use: a region of
    /// a foot turned from the frame is its inner box there ([`crate::plane::inner_box`]), which
    /// keeps less of it the more the foot is turned; 1 when none is.
    pub region_share: f64,
}

/// Counters over the generator's life.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PatternCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks whose QP failed (either axis).
    pub qp_failures: u64,
    /// Ticks that reused the last plan.
    pub fallback_last_plan: u64,
    /// Ticks that fell back to the nominal plan.
    pub fallback_nominal: u64,
    /// Ticks that put a touchdown off (`swing.max_delay_s`).
    pub delayed_ticks: u64,
    /// Ticks that retimed a touchdown (`timing.adaptation`).
    pub retimed_ticks: u64,
    /// Velocity commands that lapsed (`drive.command_timeout_s`) and so stopped the walk.
    pub commands_timed_out: u64,
}

/// The pattern generator. Build with [`PatternGenerator::new`], then call [`PatternGenerator::tick`]
/// every `timing.control_period_s`.
#[derive(Debug)]
pub struct PatternGenerator {
    params: WalkingParams,
    /// The share of the ZMP regions' area over the last tick's horizon that their inner boxes
    /// keep (1 where no region is turned from the frame).
    region_share: f64,
    plan: FootstepPlan,
    mpc: [AxisMpc; 2],
    inputs: [AxisInput; 2],
    filters: [LowPass; 2],
    /// The measured capture point as the plan takes it in (`mpc.plan_follows_cp_cutoff_hz`).
    cp_filters: [LowPass; 2],
    cp: CpController,
    omega: f64,
    /// Current variation of every foothold, per axis (0 until the MPC moves it).
    df: Vec<[f64; 2]>,
    next_unfixed: usize,
    swing: Option<(usize, SwingTrajectory)>,
    last: Option<Plan>,
    counters: PatternCounters,
    /// The samples' blend weights of the current tick.
    weights: [ZmpWeights; MAX_HORIZON_STEPS],
    /// The velocity command being followed and the time it lapses \[s\].
    drive: Option<(VelocityCommand, f64)>,
    /// The step the velocity walk was last planned after (its next touchdown then).
    drive_planned_after: usize,
    /// Whether the walk ends in a stop that a zero command (or a lapsed one) planned.
    stopping: bool,
    /// The last foothold whose touchdown the step timing moved (`timing.adaptation`).
    retimed_step: Option<usize>,
}

impl PatternGenerator {
    /// A generator for `request` with `params`.
    pub fn new(params: &WalkingParams, request: &WalkRequest) -> Result<Self, PatternError> {
        let plan = FootstepPlan::new(request, params)?;
        Self::with_plan(params, plan)
    }

    /// A generator for `walk` from the feet at `stance` (left, right), as where a previous walk
    /// ended ([`PatternGenerator::final_stance`]). A velocity command is followed from time 0
    /// until it lapses.
    pub fn from_stance(
        params: &WalkingParams,
        walk: &Walk,
        stance: [FootPose; 2],
    ) -> Result<Self, PatternError> {
        let plan = FootstepPlan::from_stance(walk, params, stance)?;
        let mut pg = Self::with_plan(params, plan)?;
        if let Walk::Velocity(cmd) = walk
            && !cmd.is_stop()
        {
            pg.drive = Some((*cmd, params.drive.command_timeout_s));
            pg.drive_planned_after = pg.plan.next_touchdown(0.0);
        }
        Ok(pg)
    }

    fn with_plan(params: &WalkingParams, plan: FootstepPlan) -> Result<Self, PatternError> {
        let mpc = [
            AxisMpc::new(params).map_err(PatternError::Setup)?,
            AxisMpc::new(params).map_err(PatternError::Setup)?,
        ];
        let inputs = [mpc[0].blank_input(), mpc[1].blank_input()];
        let fs = 1.0 / params.timing.control_period_s;
        let lp = LowPass::new(params.cp.filter_cutoff_hz, fs)?;
        let next_unfixed = plan
            .footholds()
            .iter()
            .position(|f| f.fixed.is_none())
            .unwrap_or(plan.footholds().len());
        Ok(Self {
            params: *params,
            df: vec![[0.0; 2]; plan.footholds().len()],
            plan,
            mpc,
            inputs,
            filters: [lp, lp],
            cp_filters: {
                let f = LowPass::new(params.mpc.plan_follows_cp_cutoff_hz, fs)?;
                [f, f]
            },
            cp: CpController::new(&params.cp),
            omega: params.model.omega(),
            next_unfixed,
            swing: None,
            last: None,
            region_share: 1.0,
            counters: PatternCounters::default(),
            weights: [ZmpWeights::default(); MAX_HORIZON_STEPS],
            drive: None,
            drive_planned_after: 0,
            stopping: false,
            retimed_step: None,
        })
    }

    /// The footstep plan with the footholds fixed so far.
    pub fn footsteps(&self) -> &FootstepPlan {
        &self.plan
    }

    /// Where the walk leaves the feet (left, right): each side's last foothold, as fixed.
    pub fn final_stance(&self) -> [FootPose; 2] {
        let last = |side: Side| {
            self.plan
                .footholds()
                .iter()
                .rev()
                .find(|f| f.side == side)
                .map_or(FootPose::new(0.0, 0.0, 0.0), |f| f.pose())
        };
        [last(Side::Left), last(Side::Right)]
    }

    /// Follows velocity command `cmd` from `t` ([`PatternGenerator::continue_with`] of the
    /// command, planned again at every step) until `drive.command_timeout_s` after `t`, or stops
    /// for a zero command. A zero command while a stop is under way (one commanded, or a lapsed
    /// command's) changes nothing: a teleop that repeats it must not add steps to the stop.
    ///
    /// # Errors
    /// [`PatternError::Plan`] for a command beyond `[drive]`; the walk is then unchanged.
    pub fn command_velocity(
        &mut self,
        t: f64,
        cmd: &VelocityCommand,
    ) -> Result<Option<usize>, PatternError> {
        if cmd.is_stop() && self.stopping {
            return Ok(None);
        }
        let k = self.continue_with(t, &Walk::Velocity(*cmd))?;
        self.drive = (!cmd.is_stop()).then_some((*cmd, t + self.params.drive.command_timeout_s));
        self.stopping = cmd.is_stop();
        self.drive_planned_after = self.plan.next_touchdown(t);
        Ok(k)
    }

    /// The velocity command being followed, if any.
    pub fn velocity_command(&self) -> Option<VelocityCommand> {
        self.drive.map(|(c, _)| c)
    }

    /// Plans a followed velocity command again once a step has landed (so that the steps planned
    /// at it stay ahead), and stops when it lapses.
    fn follow_drive(&mut self, t: f64) {
        let Some((cmd, lapses)) = self.drive else {
            return;
        };
        if t >= lapses {
            self.drive = None;
            self.stopping = true;
            self.counters.commands_timed_out += 1;
            // A stop is within every limit: it cannot be refused.
            let _ = self.continue_with(t, &Walk::Velocity(VelocityCommand::default()));
        } else if self.plan.next_touchdown(t) != self.drive_planned_after {
            let _ = self.continue_with(t, &Walk::Velocity(cmd));
            self.drive_planned_after = self.plan.next_touchdown(t);
        }
    }

    /// Replaces the steps after the one under way at `t` by `request`'s (in double support, after
    /// the one about to start): the swinging foot lands where it is going, then the new steps
    /// follow without a pause ([`FootstepPlan::continued_after`]), on the same time axis. This is
    /// how a walk is stopped early or changed while it goes on. Returns the foothold after which
    /// the new steps begin, or `None`, with nothing changed, when no step is left to continue after
    /// (the last one has landed: start the new walk when this one ends).
    ///
    /// # Errors
    /// [`PatternError::Plan`] for an invalid request; the walk is then unchanged.
    pub fn continue_with(&mut self, t: f64, walk: &Walk) -> Result<Option<usize>, PatternError> {
        let k = self.plan.next_touchdown(t);
        if k >= self.plan.footholds().len() {
            return Ok(None);
        }
        // A velocity walk has no path of its own to come back to: it goes on from where the feet
        // are going (reference plus variation), so a push's recovery steps, across the sole as
        // well as along it, are where the next steps start from. A walk of steps or a list goes
        // on from the footholds' references (re-anchored along the sole, `mpc.reanchor_footholds`).
        let from =
            matches!(walk, Walk::Velocity(_)).then(|| [k - 1, k].map(|j| self.target_pose(j)));
        self.plan = self.plan.continued_after(k, walk, &self.params, from)?;
        if !matches!(walk, Walk::Velocity(_)) {
            self.drive = None;
            self.stopping = false;
        }
        // The new footholds start from their references; the MPC moves them from the next tick.
        self.df.truncate(k + 1);
        self.df.resize(self.plan.footholds().len(), [0.0; 2]);
        Ok(Some(k))
    }

    /// Whether the walk is over at `t`: its last step has landed and the feet stand side by side.
    pub fn walk_ended(&self, t: f64) -> bool {
        t >= self.plan.end_time()
    }

    /// Current variation dF of foothold `j` per axis \[m\].
    pub fn variation(&self, j: usize) -> [f64; 2] {
        self.df.get(j).copied().unwrap_or([0.0; 2])
    }

    /// Counters.
    pub fn counters(&self) -> PatternCounters {
        self.counters
    }

    /// Parameters in use.
    pub fn params(&self) -> &WalkingParams {
        &self.params
    }

    /// Where foothold `j` is meant to be now: fixed, or reference plus variation.
    pub fn target(&self, j: usize) -> [f64; 2] {
        let f = &self.plan.footholds()[j];
        f.fixed.unwrap_or_else(|| {
            let d = self.df[j];
            [f.reference[0] + d[0], f.reference[1] + d[1]]
        })
    }

    /// [`PatternGenerator::target`] with the foothold's heading.
    pub fn target_pose(&self, j: usize) -> FootPose {
        FootPose {
            pos: self.target(j),
            yaw: self.plan.footholds()[j].yaw,
        }
    }

    /// How far the pivot that drives the CoM lies from the ZMP at `tau` (planned at `t`), along
    /// the unit vector `dir`: `-k a` for the swing foot's horizontal acceleration `a` then (a
    /// two-mass model, `model.swing_leg_cmp_gain_s2`), as a constant for unmoved footholds and its change per
    /// metre of each adjustable foothold's variation dF (eq. 11). The swing under way is re-laid
    /// from the foot's state towards its foothold (eq. 24); a later one goes from rest at the
    /// foothold it leaves to rest at the one it lands on, over its single support.
    fn swing_pivot_shift(
        &self,
        t: f64,
        tau: f64,
        dir: [f64; 2],
    ) -> (f64, [f64; MAX_ADJUSTABLE_STEPS]) {
        let k = self.params.model.swing_leg_cmp_gain_s2;
        let mut per_df = [0.0; MAX_ADJUSTABLE_STEPS];
        if k == 0.0 {
            return (0.0, per_df);
        }
        let seg = self.plan.segments()[self.plan.segment_index(tau)];
        let SegmentKind::Single { from, to, .. } = seg.kind else {
            return (0.0, per_df);
        };
        let adjustable = |f: usize| {
            f.checked_sub(self.next_unfixed)
                .filter(|&j| j < self.mpc[0].adjustable())
        };
        // Where a foothold lies with no variation of this solve: an adjustable one at its
        // reference, any other where it is fixed or going (eq. 11).
        let unmoved = |f: usize| match adjustable(f) {
            Some(_) => along(self.plan.footholds()[f].reference, dir),
            None => along(self.target(f), dir),
        };
        let acc = match &self.swing {
            Some((s, sw)) if *s == to => {
                let (acc, per_m) = sw.acceleration_if_retargeted(t, tau, dir, unmoved(to));
                if let Some(j) = adjustable(to) {
                    per_df[j] = -k * per_m;
                }
                acc
            }
            _ => {
                let per_m = crate::swing::target_acceleration(
                    (tau - seg.t0) / (seg.t1 - seg.t0),
                    seg.t1 - seg.t0,
                );
                for (f, sign) in [(to, 1.0), (from, -1.0)] {
                    if let Some(j) = adjustable(f) {
                        per_df[j] = -k * sign * per_m;
                    }
                }
                per_m * (unmoved(to) - unmoved(from))
            }
        };
        (-k * acc, per_df)
    }

    /// The QPs of the last tick as dense data (x, y), for dumps and external checks.
    pub fn dense_problems(&self) -> [crate::mpc::DenseQp; 2] {
        [self.mpc[0].dense_problem(), self.mpc[1].dense_problem()]
    }

    /// Raw solver solutions and inequality multipliers of the last tick (x, y), the multipliers
    /// for the unscaled problem of [`PatternGenerator::dense_problems`].
    pub fn raw_solutions(&self) -> [(Vec<f64>, Vec<f64>); 2] {
        [0, 1].map(|a| {
            let (x, z) = self.mpc[a].raw_solution();
            let s = self.mpc[a].objective_scale();
            (x.to_vec(), z.iter().map(|v| v * s).collect())
        })
    }

    /// The CoM of the last plan at time `t` \[s\], in the plan's frame, if the plan covers `t`: what
    /// stands in for an estimate that is missing (the CP error is then the plan's own, so no
    /// measurement feeds back).
    pub fn planned_com(&self, t: f64) -> Option<ComEstimate> {
        let p = self.last.as_ref().filter(|p| p.covers(t))?;
        let [x, y] = Axis::BOTH.map(|a| p.sample(a, t));
        Some(ComEstimate {
            pos: [x.pos, y.pos],
            vel: [x.vel, y.vel],
        })
    }

    /// One 200 Hz tick at time `t` \[s\] with the estimated CoM and an injected ZMP offset per axis
    /// (the paper's Figure 7 disturbance, 0 in normal use), the solves bounded by their
    /// iterations only.
    pub fn tick(
        &mut self,
        t: f64,
        com: &ComEstimate,
        zmp_offset: [f64; 2],
    ) -> Result<TickOutput, PatternError> {
        self.tick_with_budget(t, com, zmp_offset, &mut Unlimited)
    }

    /// [`PatternGenerator::tick`] with a budget that may stop each axis' solve early (a process's
    /// wall-time bound, `mpc.solver_time_limit_s`); a solve stopped so counts as a failure.
    pub fn tick_with_budget(
        &mut self,
        t: f64,
        com: &ComEstimate,
        zmp_offset: [f64; 2],
        budget: &mut dyn SolveBudget,
    ) -> Result<TickOutput, PatternError> {
        self.counters.ticks += 1;
        if !t.is_finite() {
            // Refused before anything uses it: fix_frozen would fix every remaining foothold.
            return Err(PatternError::BadTime);
        }
        self.follow_drive(t);
        self.fix_frozen(t);
        // The CP filters run on the world's axes, so that a frame that turns does not disturb
        // their state; the capture point taken in is what the timing and the plan see.
        let omega = self.omega;
        let finite = com.pos.iter().chain(&com.vel).all(|v| v.is_finite());
        let xi_w = [0, 1].map(|a| capture_point(com.pos[a], com.vel[a], omega));
        let xi_taken_w = [0, 1].map(|a| self.cp_filters[a].update(xi_w[a]));
        if finite {
            self.adapt_timing(t, xi_taken_w);
        }
        let ts = self.params.mpc.sample_time_s;
        let n = self.params.mpc.horizon_steps;
        let m = self.mpc[0].adjustable();
        let lim = self.params.step_limits;
        let half = 0.5 * self.params.mpc.zmp_region_length_m;
        let cp_zone = self.params.mpc.plan_follows_cp_dead_zone_m;
        let foot = &self.params.foot;
        let sole_half = [foot.length_m, foot.width_m]
            .map(|l| (0.5 * l - self.params.mpc.support_sole_margin_m).max(half));
        let variant = self.mpc[0].grid_variant(t);
        let first = self.mpc[0].first_interval(variant);

        // The MPC's frame: the support's heading (in double support blended between the feet as
        // the reference ZMP is). The LIPM is the same along any horizontal direction, so the x
        // and y problems stay apart in it; what a foot turned from it bounds (its ZMP region,
        // eq. 12, its step limits, eq. 14) enters as the largest box of that region along the
        // frame's axes (`plane::inner_box`). In single support the support's own region and the
        // next step's bound are exact; only later samples and chained bounds are boxed.
        let frame = self
            .plan
            .weights_at(t)
            .blend_yaw(|j| self.plan.footholds()[j].yaw);
        let to_f = |v: [f64; 2]| unrotate(frame, v);
        let dirs = [rotate(frame, [1.0, 0.0]), rotate(frame, [0.0, 1.0])];
        let turn_of = |j: usize| angle_diff(self.plan.footholds()[j].yaw, frame);
        // The largest turn from the frame among the footholds a sample's ZMP blends.
        let sample_turn = |w: &ZmpWeights| {
            (0..4)
                .filter(|&k| w.w[k] != 0.0)
                .map(|k| turn_of(w.idx[k]))
                .fold(0.0f64, |a, d| if d.abs() > a.abs() { d } else { a })
        };

        // Per tick, not per axis: the blend weights of the samples (eq. 13) and how the terminal
        // reference capture point moves with each adjustable foothold depend on time only.
        let t_end = t + first + (n - 1) as f64 * ts;
        // A support is fixed where no adjustable foothold has weight (the stance foot, a swing
        // target already frozen): the sole that is down, or will be where the plan has put it.
        let next = self.next_unfixed;
        let step_ahead = next < self.plan.footholds().len();
        let fixed_support = |w: &ZmpWeights| (0..m).all(|j| w.of(next + j) == 0.0);
        let now_weights = self.plan.weights_at(t);
        let fixed_now = fixed_support(&now_weights);
        let turn_now = sample_turn(&now_weights);
        let mut fixed = [false; MAX_HORIZON_STEPS];
        let mut turns = [0.0; MAX_HORIZON_STEPS];
        for i in 0..n {
            self.weights[i] = self.plan.weights_at(t + first + i as f64 * ts);
            fixed[i] = fixed_support(&self.weights[i]);
            turns[i] = sample_turn(&self.weights[i]);
        }
        // Per axis, the swinging foot's step bound as its reach narrows it: whether the solution
        // sits on it decides a delay.
        let mut reach_bound: [Option<ReachBound>; 2] = [None; 2];
        let mut terminal_df = [0.0; MAX_ADJUSTABLE_STEPS];
        for (j, w) in terminal_df.iter_mut().enumerate().take(m) {
            let f = self.next_unfixed + j;
            if self.params.mpc.terminal_cp_follows_footholds && f < self.plan.footholds().len() {
                *w = self.plan.cp_ref_sensitivity(t_end, f, omega);
            }
        }

        // What the axes share, in the world and then in the frame.
        let pair = |f: &dyn Fn(Axis) -> f64| [f(Axis::X), f(Axis::Y)];
        let last_now = self.last.as_ref().filter(|p| p.covers(t)).map(|p| {
            let [x, y] = Axis::BOTH.map(|a| p.sample(a, t));
            (x, y)
        });
        let z_cmd_w = match last_now {
            Some((x, y)) => [x.zmp, y.zmp],
            None => com.pos,
        };
        let xi_ref_w = pair(&|a| self.plan.cp_ref(t, a, omega));
        let err_w = [0, 1].map(|a| self.filters[a].update(xi_w[a] - xi_ref_w[a]));
        let zr_w = pair(&|a| self.plan.zmp_ref(t, a));
        let terminal_w = pair(&|a| self.plan.cp_ref(t_end, a, omega));
        let (pos_f, vel_f) = (to_f(com.pos), to_f(com.vel));
        let (z_cmd_f, xi_f, xi_taken_f) = (to_f(z_cmd_w), to_f(xi_w), to_f(xi_taken_w));
        let (xi_ref_f, err_f, zr_f) = (to_f(xi_ref_w), to_f(err_w), to_f(zr_w));
        let (terminal_f, offset_f) = (to_f(terminal_w), to_f(zmp_offset));
        let planned_f = last_now.map(|(x, y)| {
            let [p, v, acc] = [[x.pos, y.pos], [x.vel, y.vel], [x.acc, y.acc]].map(to_f);
            (p, v, acc)
        });
        // A measured-state MPC has the divergence in its state already.
        let follows = [0, 1].map(|a| {
            self.params.mpc.plan_follows_cp[a]
                && self.params.mpc.initial_state == InitialState::Plan
        });
        // A fixed support's sole may be used up to the margin; a foothold the MPC still places
        // keeps the narrow region, so that it is placed with the ZMP near its centre.
        let halves = |fixed: bool| {
            [0, 1].map(|a| {
                if follows[a] && fixed {
                    sole_half[a]
                } else {
                    half
                }
            })
        };
        let region = |fixed: bool, turn: f64| inner_box(halves(fixed), turn);
        let region_now = region(fixed_now, turn_now);
        let mut regions = [[0.0; 2]; MAX_HORIZON_STEPS];
        let mut share = 0.0;
        for i in 0..n {
            regions[i] = region(fixed[i], turns[i]);
            // The inner box keeps the square of its scale of the region's area.
            share += inner_box_scale(halves(fixed[i]), turns[i]).powi(2);
        }
        self.region_share = if n > 0 { share / n as f64 } else { 1.0 };
        let dz_f = [0, 1].map(|a| self.cp.delta_zmp(err_f[a]) + offset_f[a]);
        // The samples' reference ZMP on the unmoved footholds, in the frame.
        let mut zr_samples = [[0.0; 2]; MAX_HORIZON_STEPS];
        for i in 0..n {
            let w = self.weights[i];
            zr_samples[i] = to_f(pair(&|a| {
                w.blend(a, |j| self.plan.footholds()[j].position())
            }));
        }

        for axis in Axis::BOTH {
            let a = axis.index();
            let dir = dirs[a];
            let (pos, vel) = (pos_f[a], vel_f[a]);
            let z_cmd = z_cmd_f[a];
            let (xi, xi_taken, xi_ref, err) = (xi_f[a], xi_taken_f[a], xi_ref_f[a], err_f[a]);
            let (dz, zr, follows) = (dz_f[a], zr_f[a], follows[a]);

            let planned = match (planned_f, self.params.mpc.initial_state) {
                (Some((p, v, acc)), InitialState::Plan) => {
                    let (s_pos, s_vel, s_acc) = (p[a], v[a], acc[a]);
                    // Only the capture point's excess over the dead zone is taken (through the
                    // velocity, eq. 15): the robot's own tracking lag stays out of its pattern,
                    // a push's divergence goes in. And only while the CP control acts (the
                    // filtered error beyond its dead zone, eq. 19-20): a velocity spike, as of
                    // drives that re-engage, is no divergence, and taken in it walked the plan
                    // backward with the robot until it fell.
                    // Without a step that can catch it (no footstep adjustment, or standing
                    // with none to come) the divergence is not taken in: in the plan it ran away
                    // at the heel while the robot's ankle had held it, and standing, after an
                    // estimate's error, with the robot behind it.
                    let vel = if follows
                        && self.params.mpc.footstep_adjustment
                        && step_ahead
                        && err.abs() > self.params.cp.dead_zone_m
                    {
                        let excess =
                            dead_zone(xi_taken - capture_point(s_pos, s_vel, omega), cp_zone);
                        s_vel + omega * excess
                    } else {
                        s_vel
                    };
                    Some(Vector3::new(s_pos, vel, s_acc))
                }
                // A first plan (a start, or a restart in the middle of a walk) has no plan of its
                // own to go on from: the measured CoM, accelerated by the reference ZMP (eq. 1),
                // with its capture point (eq. 15-17) the measured one as far as the ZMP region can
                // hold it: a capture point e off the reference stays put with the ZMP e off its
                // own, so |e| is kept within half the region (the other half left for the plan
                // to move in), and the rest enters through dz as in every tick. (At a start the
                // measured velocity carries whatever the robot's settling put in it, and in a
                // restart the tracking lag; a plan whose capture point began beyond the region's
                // reach diverged at its edge.)
                (None, InitialState::Plan) => {
                    let e = (xi - xi_ref).clamp(-0.5 * half, 0.5 * half);
                    Some(Vector3::new(
                        pos,
                        omega * (xi_ref + e - pos),
                        omega * omega * (pos - zr),
                    ))
                }
                _ => None,
            };
            // The prediction's ZMP drives the CoM: the pivot, off the sole's ZMP by the swing
            // leg's share (`model.swing_leg_cmp_gain_s2`), which moves with the footholds.
            let mut pivot = [(0.0, [0.0; MAX_ADJUSTABLE_STEPS]); MAX_HORIZON_STEPS];
            for (i, p) in pivot.iter_mut().enumerate().take(n) {
                *p = self.swing_pivot_shift(t, t + first + i as f64 * ts, dir);
            }
            let inp = &mut self.inputs[a];
            inp.variant = variant;
            inp.state =
                planned.unwrap_or_else(|| Vector3::new(pos, vel, omega * omega * (pos - z_cmd)));
            inp.terminal_cp = terminal_f[a];
            inp.terminal_cp_df = terminal_df;
            for i in 0..n {
                let w = self.weights[i];
                let (leg, leg_df) = pivot[i];
                let zr = zr_samples[i][a] + leg;
                inp.zmp_ref[i] = zr;
                inp.zmp_des[i] = zr + dz;
                for j in 0..m {
                    inp.selection[(i, j)] = w.of(self.next_unfixed + j) + leg_df[j];
                }
                inp.region_half[i] = regions[i][a];
            }
            for j in 0..m {
                let f = self.next_unfixed + j;
                inp.steps[j] = match self.plan.footholds().get(f) {
                    None => StepBound::INACTIVE,
                    Some(_) if j > 0 && !self.params.mpc.chain_step_limits => StepBound::INACTIVE,
                    Some(foot) => {
                        let pred = &self.plan.footholds()[f - 1];
                        let prev = pred.position();
                        let side_sign = foot.side.lateral_sign();
                        let sigma = match axis {
                            Axis::X => 1.0,
                            Axis::Y => side_sign,
                        };
                        // Eq. 14 in the predecessor's frame: a box along and across its sole,
                        // seen along this frame's axes.
                        let rel2 = |p: [f64; 2]| to_f([p[0] - prev[0], p[1] - prev[1]]);
                        let rel = |p: [f64; 2]| rel2(p)[a];
                        let d = rel(foot.reference);
                        let (lo, hi) = step_bound_in_frame(
                            &lim,
                            side_sign,
                            turn_of(f - 1),
                            a,
                            rel2(foot.reference),
                        );
                        // The next foot may always stay where it stands or lifted off: it stood
                        // there beside the support it steps from. After a 0.4 m step forward that
                        // is 0.4 m back, beyond the 0.3 m a step may go back, and it is where a
                        // capture point left behind the new support's heel needs the foot.
                        let stands = (j == 0)
                            .then(|| {
                                self.plan.footholds()[..f]
                                    .iter()
                                    .rposition(|h| h.side == foot.side)
                            })
                            .flatten();
                        let (lo, hi) = match stands {
                            Some(k) => {
                                let stay = sigma * rel(self.plan.footholds()[k].position());
                                (lo.min(stay), hi.max(stay))
                            }
                            None => (lo, hi),
                        };
                        let (lo, hi) = match &self.swing {
                            // The swinging foot can still reach only so far (swing.max_acc...).
                            Some((k, sw)) if j == 0 && *k == f => {
                                let (r_lo, r_hi) =
                                    sw.reachable(t, dir, self.params.swing.max_acceleration_mps2);
                                let reference = along(foot.reference, dir);
                                let reach = reach_in_step_bound(
                                    sigma,
                                    d,
                                    reference,
                                    (r_lo, r_hi),
                                    (lo, hi),
                                );
                                reach_bound[a] = Some(ReachBound {
                                    sigma,
                                    d,
                                    reference,
                                    reach,
                                    kinematic: (lo, hi),
                                    cp: xi_taken,
                                    zmp: z_cmd,
                                });
                                reach
                            }
                            _ => (lo, hi),
                        };
                        StepBound {
                            active: true,
                            sigma,
                            d,
                            chained: j > 0,
                            lo,
                            hi,
                        }
                    }
                };
            }
        }
        // The reports in the world's axes; the region stays a box along the frame's axes about
        // its centre.
        let dz_w = rotate(frame, dz_f);
        let reports = [0, 1].map(|a| AxisReport {
            zmp_ref: zr_w[a],
            zmp_des: zr_w[a] + dz_w[a],
            zmp_cmd: z_cmd_w[a],
            cp: xi_w[a],
            cp_ref: xi_ref_w[a],
            cp_error: err_w[a],
            dz: dz_w[a],
            region: (zr_w[a] - region_now[a], zr_w[a] + region_now[a]),
        });

        let mut iterations = [0u32; 2];
        let mut status = [QpStatus::Unsolved; 2];
        let mut solved = finite;
        if finite {
            for a in 0..2 {
                if self.mpc[a].solve(&self.inputs[a], budget).is_err() {
                    solved = false;
                }
                let sol = self.mpc[a].last_solution();
                (iterations[a], status[a]) = (sol.iterations, sol.status);
            }
        }
        let h_over_g = self.params.model.com_height_m / self.params.model.gravity_mps2;
        let (plan, source) = if solved {
            let mut p = Plan::new(t, first, ts, n, h_over_g);
            for axis in Axis::BOTH {
                let a = axis.index();
                let sol = self.mpc[a].last_solution();
                p.set_axis(axis, self.inputs[a].state, sol.jerk.iter().copied());
            }
            for j in 0..m {
                let df = rotate(frame, [0, 1].map(|a| self.mpc[a].last_solution().df[j]));
                if let Some(d) = self.df.get_mut(self.next_unfixed + j) {
                    *d = df;
                }
            }
            (p.rotated(frame), PlanSource::Solved)
        } else {
            self.counters.qp_failures += u64::from(finite);
            match self.last {
                Some(p) if p.covers(t + self.params.timing.control_period_s) => {
                    self.counters.fallback_last_plan += 1;
                    (p, PlanSource::LastPlan)
                }
                _ if finite => {
                    self.counters.fallback_nominal += 1;
                    let mut p = Plan::new(t, first, ts, n, h_over_g);
                    // Centred on the footholds the feet are going to (their last variation).
                    let mut df = [[0.0; MAX_ADJUSTABLE_STEPS]; 2];
                    for j in 0..m {
                        let d = to_f(
                            self.df
                                .get(self.next_unfixed + j)
                                .copied()
                                .unwrap_or([0.0; 2]),
                        );
                        df[0][j] = d[0];
                        df[1][j] = d[1];
                    }
                    for axis in Axis::BOTH {
                        let a = axis.index();
                        let sol = self.mpc[a]
                            .nominal(&self.inputs[a], df[a])
                            .map_err(|_| PatternError::NoPlan)?;
                        p.set_axis(axis, self.inputs[a].state, sol.jerk.iter().copied());
                    }
                    (p.rotated(frame), PlanSource::Nominal)
                }
                _ => return Err(PatternError::NoPlan),
            }
        };
        self.last = Some(plan);
        if source == PlanSource::Solved {
            self.delay_if_out_of_reach(t, &reach_bound);
        }
        let feet = self.update_feet(t);
        let swinging = self.swing.map(|(k, _)| self.plan.footholds()[k].side);
        Ok(TickOutput {
            plan,
            source,
            axes: reports,
            feet,
            contact: [swinging != Some(Side::Left), swinging != Some(Side::Right)],
            next_foothold: self.next_unfixed,
            iterations,
            status,
            solver: self.mpc[0].solver_kind(),
            frame_yaw: frame,
            region_share: self.region_share,
        })
    }

    /// Fixes every foothold whose swing target has frozen by `t`, at reference + variation.
    fn fix_frozen(&mut self, t: f64) {
        let freeze = self.params.swing.freeze_s;
        while self.next_unfixed < self.plan.footholds().len() {
            let j = self.next_unfixed;
            let freeze_at = self
                .plan
                .touchdown_time(j)
                .map_or(f64::NEG_INFINITY, |t1| t1 - freeze);
            if t < freeze_at {
                break;
            }
            let target = self.target(j);
            self.plan.fix(j, target);
            // The walk goes on from where a recovery step put the foot
            // (`mpc.reanchor_footholds`): the later footholds keep their targets and their
            // variations are now measured from there. A variation within the CP control's dead
            // zone is the MPC's own trade-off of undisturbed walking (about -2 mm a step walking
            // 0.25 m steps): re-anchored, it would add up to a drift of the walk. Along and
            // across the foot's own sole.
            let zone = self.params.cp.dead_zone_m;
            let yaw = self.plan.footholds()[j].yaw;
            let local = unrotate(yaw, self.df[j]);
            let d = rotate(
                yaw,
                [0, 1].map(|a| {
                    if self.params.mpc.reanchor_footholds[a] && local[a].abs() > zone {
                        local[a]
                    } else {
                        0.0
                    }
                }),
            );
            if d != [0.0; 2] {
                self.plan.shift_after(j, d);
                for v in self.df.iter_mut().skip(j + 1) {
                    v[0] -= d[0];
                    v[1] -= d[1];
                }
            }
            self.next_unfixed += 1;
        }
    }

    /// Step-timing adaptation (`timing.adaptation`, [`crate::timing`]): while the filtered CP
    /// error of the last tick is beyond the CP control's dead zone, moves the touchdown of the
    /// first step whose target is not frozen (its swing under way, or one still to lift off)
    /// to after a single support from `timing.single_support_min_s` to T_SSP, when the step
    /// that would catch the capture point at its current time, and the step after it, lie more
    /// than [`crate::timing::HOLD_M`] outside their step limits (eq. 14, and the reach of the
    /// swing) less `timing.step_margin_m`: to the time at which they need the least, the nearest
    /// to the current one among equals. The rest of the walk moves with it; the MPC then places
    /// the footholds on the new timeline.
    fn adapt_timing(&mut self, t: f64, xi_w: [f64; 2]) {
        let tp = self.params.timing;
        let zone = self.params.cp.dead_zone_m;
        if !tp.adaptation || !(0..2).any(|a| self.filters[a].value().abs() > zone) {
            return;
        }
        let j = self.next_unfixed;
        let Some(i) = self
            .plan
            .segments()
            .iter()
            .position(|s| matches!(s.kind, SegmentKind::Single { to, .. } if to == j))
        else {
            return;
        };
        let seg = self.plan.segments()[i];
        let SegmentKind::Single { support, from, .. } = seg.kind else {
            return;
        };
        let swing = match self.swing {
            Some((k, sw)) if k == j => Some(sw),
            Some(_) => None,
            None if t >= seg.t0 => return,
            None => None,
        };
        let max_acc = self.params.swing.max_acceleration_mps2;
        // In the frame of the support the step leaves from, where eq. 14 is a box.
        let base = self.target_pose(support);
        let rel = |v: [f64; 2]| unrotate(base.yaw, [v[0] - base.pos[0], v[1] - base.pos[1]]);
        let dirs = [rotate(base.yaw, [1.0, 0.0]), rotate(base.yaw, [0.0, 1.0])];
        let sigma = [1.0, self.plan.footholds()[j].side.lateral_sign()];
        let lim = self.params.step_limits;
        let lift = rel(self.target(from));
        let kinematic = [0, 1].map(|a| {
            let (lo, hi) = step_bound_in_frame(&lim, sigma[1], 0.0, a, [0.0; 2]);
            // The foot may always stay where it stands (as the MPC's bound lets it).
            let stay = sigma[a] * lift[a];
            (lo.min(stay), hi.max(stay))
        });
        // Along an axis whose footholds the walk does not go on from
        // (`mpc.reanchor_footholds`), a support that a recovery step put off its reference
        // leaves the later references where they were: the walk is taken from where the support
        // is.
        let moved = {
            let (at, r) = (
                self.target(support),
                self.plan.footholds()[support].reference,
            );
            let d = unrotate(base.yaw, [at[0] - r[0], at[1] - r[1]]);
            [0, 1].map(|a| {
                if self.params.mpc.reanchor_footholds[a] {
                    0.0
                } else {
                    d[a]
                }
            })
        };
        let shifted = |v: [f64; 2]| [v[0] + moved[0], v[1] + moved[1]];
        let reference = shifted(rel(self.plan.footholds()[j].reference));
        let omega = self.omega;
        let cp_ref = |at: f64| shifted(rel(Axis::BOTH.map(|a| self.plan.cp_ref(at, a, omega))));
        let foot = &self.params.foot;
        let margin = self.params.mpc.support_sole_margin_m;
        let half = [foot.length_m, foot.width_m].map(|l| (0.5 * l - margin).max(0.0));
        // Until this step's single support begins (now, if under way), the capture point keeps
        // its error from the walk's reference (eq. 17), which grows as it does from a ZMP that the
        // ankle may move off the reference by the sole less its margin. On the support, the ZMP
        // goes where the capture point lands nearest to the walk's own at the touchdown, which lies
        // where it does from the reference foothold whenever the step lands (the walk after it
        // moves with it): the step that catches it lands its difference from that off its
        // reference.
        let starts = seg.t0.max(t);
        let start_cp = {
            let (xi, r, r_s) = (rel(xi_w), cp_ref(t), cp_ref(starts));
            let error = crate::timing::roll(
                [xi[0] - r[0], xi[1] - r[1]],
                &[crate::timing::Phase {
                    duration: starts - t,
                    centre: [0.0; 2],
                    half,
                }],
                self.omega,
            );
            [r_s[0] + error[0], r_s[1] + error[1]]
        };
        let walk_cp = cp_ref(seg.t1);
        let centre = rel(self.target(support));
        // The step after this one, from its foothold: the walk's own step (x, y), its limits
        // (eq. 14, for the other side's foot) and the support the capture point's residual grows
        // over until it lands (the double support and the shortest single support: this rule
        // may bring that step forward too).
        let next = self.plan.footholds().get(j + 1).map(|f| {
            let from = &self.plan.footholds()[j];
            let r = from.reference;
            let walk = unrotate(base.yaw, [f.reference[0] - r[0], f.reference[1] - r[1]]);
            let sigma = [1.0, f.side.lateral_sign()];
            // Eq. 14 in the frame of the foothold it steps from, as the MPC bounds it.
            let turn = angle_diff(from.yaw, base.yaw);
            let limits = [0, 1].map(|a| step_bound_in_frame(&lim, sigma[1], turn, a, walk));
            (walk, sigma, limits)
        });
        let grows_over = crate::timing::Phase {
            duration: tp.double_support_s + tp.single_support_min_s,
            centre: [0.0; 2],
            half,
        };
        let dt = tp.control_period_s;
        let earliest = t + self.params.swing.freeze_s + dt;
        let evaluate = |t1: f64| -> Option<crate::timing::Candidate> {
            if t1 < earliest - 1e-9 {
                return None;
            }
            let reach: [(f64, f64); 2] = match swing {
                Some(mut sw) => {
                    if t1 != sw.end_time() && !sw.retime(t, t1) {
                        return None;
                    }
                    [0, 1].map(|a| {
                        let (lo, hi) = sw.reachable(t, dirs[a], max_acc);
                        let o = along(base.pos, dirs[a]);
                        let (p, q) = (sigma[a] * (lo - o), sigma[a] * (hi - o));
                        (p.min(q), p.max(q))
                    })
                }
                None => {
                    let d = crate::timing::rest_to_rest_reach(t1 - seg.t0, max_acc);
                    [0, 1].map(|a| {
                        let c = sigma[a] * lift[a];
                        (c - d, c + d)
                    })
                }
            };
            let sole = crate::timing::Phase {
                duration: t1 - starts,
                centre,
                half,
            };
            let cp = crate::timing::landing(start_cp, walk_cp, &sole, self.omega);
            let mut residual = [0.0; 2];
            let mut violation = 0.0;
            for a in 0..2 {
                let (k, r) = (kinematic[a], reach[a]);
                let both = (k.0.max(r.0), k.1.min(r.1));
                let limits = if both.0 <= both.1 { both } else { r };
                let need = sigma[a] * (reference[a] + cp[a] - walk_cp[a]);
                let walk = sigma[a] * reference[a];
                let (lo, hi) = crate::timing::shrunk(limits, tp.step_margin_m, walk);
                let excess = need - need.clamp(lo, hi);
                violation += excess * excess;
                residual[a] = sigma[a] * excess;
            }
            // What this step cannot take is left to the next one, after it has grown over this
            // step's support (eq. 15-16): a step brought forward that lands before the capture
            // point has come over to its side leaves the next step out of reach.
            if let Some((walk, sigma, limits)) = next {
                let grown = crate::timing::roll(residual, &[grows_over], self.omega);
                violation += (0..2)
                    .map(|a| {
                        let need = sigma[a] * (walk[a] + grown[a]);
                        let (lo, hi) =
                            crate::timing::shrunk(limits[a], tp.step_margin_m, sigma[a] * walk[a]);
                        crate::timing::outside(need, (lo, hi)).powi(2)
                    })
                    .sum::<f64>();
            }
            Some(crate::timing::Candidate { t1, violation })
        };
        let Some(current) = evaluate(seg.t1) else {
            return;
        };
        // Every fourth tick from the shortest single support to T_SSP: a step brought forward
        // may go back as far when the capture point no longer needs it sooner.
        let candidates: Vec<_> = crate::timing::touchdowns(&tp, seg.t0)
            .filter_map(evaluate)
            .collect();
        let Some(t1) = crate::timing::choose(current, &candidates) else {
            return;
        };
        if !self.plan.shift_touchdown(j, t1 - seg.t1) {
            return;
        }
        // The swing lands when the plan now says, to the last bit.
        let landed = self.plan.touchdown_time(j).unwrap_or(t1);
        if let Some((_, sw)) = &mut self.swing
            && swing.is_some()
            && !sw.retime(t, landed)
        {
            self.plan.shift_touchdown(j, seg.t1 - landed);
            return;
        }
        self.retimed_step = Some(j);
        self.counters.retimed_ticks += 1;
    }

    /// Puts the swinging foot's touchdown off by one control period while the MPC's foothold
    /// for it lies on the bound its swing can still reach, before the kinematic step limit
    /// (`reach_bound` per axis, as [`PatternGenerator::tick_with_budget`] built it), and the
    /// capture point carried to the touchdown (`cp_zmp`: it and the commanded ZMP) lies beyond
    /// that bound too (without, forward pushes put the foot beyond the capture point), up to
    /// `swing.max_delay_s` per step: with the rest of the swing longer the foot reaches
    /// further, so a push late in single support is caught by the step under way instead of
    /// being left to the next one, a whole single support later.
    fn delay_if_out_of_reach(&mut self, t: f64, reach_bound: &[Option<ReachBound>; 2]) {
        // Well under a millimetre: the solution is projected onto its bounds exactly.
        const ON_BOUND_M: f64 = 1e-5;
        let dt = self.params.timing.control_period_s;
        let Some((k, sw)) = &mut self.swing else {
            return;
        };
        // How long this touchdown has been put off so far: every single support is planned
        // T_SSP long, and only a delay lengthens one.
        let seg = self.plan.segments()[self.plan.segment_index(t)];
        let delayed = seg.t1 - seg.t0 - self.params.timing.single_support_s;
        // A step the timing retimed is the timing's: the two would undo each other.
        if *k != self.next_unfixed
            || self.retimed_step == Some(*k)
            || delayed + dt > self.params.swing.max_delay_s + 1e-9
        {
            return;
        }
        // The capture point at the touchdown as planned, the ZMP held where it is (eq. 15-17).
        let grow = (self.omega * (sw.end_time() - t).max(0.0)).exp();
        let held = (0..2).any(|a| {
            reach_bound[a].is_some_and(|b| {
                let (sigma, d, (lo, hi), (k_lo, k_hi)) = (b.sigma, b.d, b.reach, b.kinematic);
                let df = self.mpc[a].last_solution().df[0];
                let step = sigma * (d + df);
                let (xi, z, reference) = (b.cp, b.zmp, b.reference);
                // The capture point as a step of this bound: where the foot would have to go.
                let cp_step = sigma * (d + z + (xi - z) * grow - reference);
                (step - lo < ON_BOUND_M && lo > k_lo + ON_BOUND_M && cp_step < lo)
                    || (hi - step < ON_BOUND_M && hi < k_hi - ON_BOUND_M && cp_step > hi)
            })
        });
        if held && sw.retime(t, sw.end_time() + dt) && self.plan.shift_touchdown(*k, dt) {
            self.counters.delayed_ticks += 1;
        }
    }

    /// Starts, re-targets and ends swings; returns both feet (left, right) at `t`.
    fn update_feet(&mut self, t: f64) -> [FootState; 2] {
        let seg = self.plan.segments()[self.plan.segment_index(t)];
        if let SegmentKind::Single { from, to, .. } = seg.kind {
            let fresh = !matches!(self.swing, Some((k, _)) if k == to);
            if fresh {
                let a = self.plan.footholds()[from].pose();
                self.swing = Some((to, self.swing_over(&seg, a, to)));
            }
            let target = self.target(to);
            if let Some((_, s)) = &mut self.swing {
                s.retarget(t, target);
            }
        } else {
            self.swing = None;
        }
        [Side::Left, Side::Right].map(|side| match &self.swing {
            Some((k, s)) if self.plan.footholds()[*k].side == side => s.sample(t),
            _ => {
                // The last foothold of this side that the foot stands on.
                let on = &self.plan.footholds()[self.standing_foothold(side, t)];
                let p = on.position();
                FootState::at_rest([p[0], p[1], 0.0], on.yaw)
            }
        })
    }

    /// The swing of single support `seg` from `from` (on the ground) to foothold `to`'s target.
    fn swing_over(&self, seg: &Segment, from: FootPose, to: usize) -> SwingTrajectory {
        let b = self.target_pose(to);
        SwingTrajectory::new(
            seg.t0,
            seg.t1,
            [from.pos[0], from.pos[1], 0.0],
            [b.pos[0], b.pos[1], 0.0],
            [from.yaw, b.yaw],
            &self.params.swing,
        )
    }

    /// Both feet (left, right) at a time `t` after the last tick, as the plan stands now: the
    /// swing under way continued to its touchdown, the swings after it from their footholds
    /// towards their targets (reference plus variation, eq. 11), neither re-targeted. What the
    /// plan's executor follows while no newer plan comes.
    pub fn feet_ahead(&self, t: f64) -> [FootState; 2] {
        let seg = self.plan.segments()[self.plan.segment_index(t)];
        let swing = match seg.kind {
            SegmentKind::Single { from, to, .. } => Some(match &self.swing {
                Some((k, s)) if *k == to => (to, *s),
                _ => (to, self.swing_over(&seg, self.target_pose(from), to)),
            }),
            _ => None,
        };
        [Side::Left, Side::Right].map(|side| match swing {
            Some((k, s)) if self.plan.footholds()[k].side == side => s.sample(t),
            _ => {
                let p = self.target_pose(self.standing_foothold(side, t));
                FootState::at_rest([p.pos[0], p.pos[1], 0.0], p.yaw)
            }
        })
    }

    /// The foothold of `side` that the foot stands on at `t` (outside its swings).
    pub fn standing_foothold(&self, side: Side, t: f64) -> usize {
        let f = self.plan.footholds();
        let landed = |j: usize| self.plan.touchdown_time(j).is_none_or(|t1| t1 <= t);
        (0..f.len())
            .rev()
            .find(|&j| f[j].side == side && landed(j))
            .unwrap_or(0)
    }
}

/// The swinging foothold's step bound `lo <= sigma (d + dF) <= hi` (eq. 14) on one axis of the
/// MPC's frame: as its swing's reach narrows it, and the kinematic one; with the foothold's
/// reference, the measured capture point as the plan takes it in and the ZMP the last plan
/// commands, along that axis.
#[derive(Debug, Clone, Copy)]
struct ReachBound {
    sigma: f64,
    d: f64,
    reference: f64,
    reach: (f64, f64),
    kinematic: (f64, f64),
    cp: f64,
    zmp: f64,
}

/// Eq. 14's limits of a step of a foot with lateral sign `side_sign` (alpha), stated along and
/// across its predecessor's sole, as `lo <= sigma x_a <= hi` along axis `a` of a frame turned
/// `-turn` from that sole (`turn`: the predecessor's heading less the frame's), for a foothold
/// whose reference lies `d` (both axes, in the frame) from the predecessor. Exact for no turn;
/// otherwise the largest box about the reference (moved into the limits if it is not) that fits
/// in the limits' rectangle along the frame's axes, so that the reference stays feasible
/// ([`inner_box_about`]).
fn step_bound_in_frame(
    lim: &crate::params::StepLimitParams,
    side_sign: f64,
    turn: f64,
    a: usize,
    d: [f64; 2],
) -> (f64, f64) {
    if turn == 0.0 {
        return if a == 0 {
            (lim.sagittal_min_m, lim.sagittal_max_m)
        } else {
            (lim.lateral_min_m, lim.lateral_max_m)
        };
    }
    let lateral = [side_sign * lim.lateral_min_m, side_sign * lim.lateral_max_m];
    let lo = [lim.sagittal_min_m, lateral[0].min(lateral[1])];
    let hi = [lim.sagittal_max_m, lateral[0].max(lateral[1])];
    let (centre, half) = inner_box_about(lo, hi, unrotate(turn, d), turn);
    let c = rotate(turn, centre);
    let sigma = if a == 0 { 1.0 } else { side_sign };
    (sigma * c[a] - half[a], sigma * c[a] + half[a])
}

/// The step bound `lo <= sigma (d + dF) <= hi` of the swinging foot's foothold (reference
/// `reference`) narrowed to the targets its swing can still reach, `reach` (world positions):
/// the MPC then never moves a foothold where the foot cannot get to smoothly. If the two do not
/// meet, the reach wins: a target outside it cannot be flown to anyway.
fn reach_in_step_bound(
    sigma: f64,
    d: f64,
    reference: f64,
    reach: (f64, f64),
    (lo, hi): (f64, f64),
) -> (f64, f64) {
    let a = sigma * (d + reach.0 - reference);
    let b = sigma * (d + reach.1 - reference);
    let (r_lo, r_hi) = (a.min(b), a.max(b));
    let (n_lo, n_hi) = (lo.max(r_lo), hi.min(r_hi));
    if n_lo <= n_hi {
        (n_lo, n_hi)
    } else {
        (r_lo, r_hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// Six 0.1 m steps, the left foot first.
    fn request() -> WalkRequest {
        WalkRequest {
            steps: 6,
            step_length_m: 0.1,
            step_width_m: 0.22,
            first_swing: Side::Left,
            start_delay_s: 0.5,
        }
    }

    fn generator() -> PatternGenerator {
        PatternGenerator::new(&WalkingParams::paper(), &request()).expect("generator")
    }

    /// The generator against a plant that follows its plan exactly.
    struct Sim {
        pg: PatternGenerator,
        com: ComEstimate,
        t: f64,
    }

    impl Sim {
        fn new() -> Self {
            Self {
                pg: generator(),
                com: ComEstimate {
                    pos: [0.0, 0.0],
                    vel: [0.0, 0.0],
                },
                t: 0.0,
            }
        }

        /// Ticks until the last tick is at or after `t_end`; returns that tick's output.
        fn run_until(&mut self, t_end: f64) -> TickOutput {
            let dt = self.pg.params().timing.control_period_s;
            loop {
                let out = self.pg.tick(self.t, &self.com, [0.0; 2]).expect("tick");
                let done = self.t >= t_end - 1e-9;
                self.t += dt;
                for axis in Axis::BOTH {
                    let s = out.plan.sample(axis, self.t);
                    self.com.pos[axis.index()] = s.pos;
                    self.com.vel[axis.index()] = s.vel;
                }
                if done {
                    return out;
                }
            }
        }
    }

    /// Touchdown times of footholds 2.. as the plan has them now.
    fn touchdowns(pg: &PatternGenerator) -> Vec<Option<f64>> {
        (2..pg.footsteps().footholds().len())
            .map(|j| pg.footsteps().touchdown_time(j))
            .collect()
    }

    /// The generator of [`generator`]'s walk with `params`, on the ideal LIPM plant (the planned
    /// ZMP realised, eq. 1) pushed along x with `force` \[N\] over `push` (start, end) \[s\], up to
    /// `t_end`.
    fn pushed_lipm(
        params: &WalkingParams,
        force: f64,
        push: (f64, f64),
        t_end: f64,
    ) -> PatternGenerator {
        let mut pg = PatternGenerator::new(params, &request()).expect("generator");
        let (w2, m) = (params.model.omega().powi(2), params.model.mass_kg);
        let dt = params.timing.control_period_s;
        let mut com = ComEstimate {
            pos: [0.0; 2],
            vel: [0.0; 2],
        };
        let mut t = 0.0;
        while t < t_end {
            let out = pg.tick(t, &com, [0.0; 2]).expect("tick");
            for _ in 0..5 {
                for axis in Axis::BOTH {
                    let a = axis.index();
                    let f = if a == 0 && (push.0..push.1).contains(&t) {
                        force
                    } else {
                        0.0
                    };
                    let acc = w2 * (com.pos[a] - out.plan.sample(axis, t).zmp) + f / m;
                    com.vel[a] += acc * dt / 5.0;
                    com.pos[a] += com.vel[a] * dt / 5.0;
                }
                t += dt / 5.0;
            }
        }
        pg
    }

    #[test]
    fn a_step_waits_only_while_its_swing_cannot_reach_the_capture_point() {
        let p = WalkingParams::paper();
        let planned = touchdowns(&generator());
        let td = planned[0].expect("first step");
        let quiet = pushed_lipm(&p, 0.0, (0.0, 0.0), td + 2.0);
        assert_eq!(quiet.counters().delayed_ticks, 0);
        assert_eq!(
            touchdowns(&quiet),
            planned,
            "undisturbed, every step on time"
        );
        // 60 N s backward over 0.2 s, late in the first step's single support: that step lands
        // later, by at most swing.max_delay_s, and the walk after it moves with it.
        let push = (td - 0.3, td - 0.1);
        let pg = pushed_lipm(&p, -300.0, push, td + 0.3);
        let late = pg.footsteps().touchdown_time(2).expect("first step") - td;
        assert!(pg.counters().delayed_ticks > 0);
        assert!(late > 0.0 && late <= p.swing.max_delay_s + 1e-9, "{late}");
        for (a, b) in touchdowns(&pg).iter().zip(&planned).skip(1) {
            assert_relative_eq!(a.expect("step") - b.expect("step"), late, epsilon = 1e-9);
        }
        // Without a step that can be delayed, the same push leaves it on time.
        let mut on_time = p;
        on_time.swing.max_delay_s = 0.0;
        let pg = pushed_lipm(&on_time, -300.0, push, td + 0.3);
        assert_eq!(pg.counters().delayed_ticks, 0);
        assert_eq!(touchdowns(&pg), planned);
    }

    #[test]
    fn a_push_brings_the_next_touchdown_forward_and_undisturbed_walking_keeps_every_time() {
        // The ideal LIPM's settings (as `push-envelope-lipm.toml`).
        let mut p = WalkingParams::paper();
        p.timing.adaptation = true;
        p.mpc.initial_state = InitialState::Measured;
        p.cp.dead_zone_m = 0.01;
        p.model.swing_leg_cmp_gain_s2 = 0.0;
        let planned = touchdowns(&generator());
        let td = planned[0].expect("first step");
        let quiet = pushed_lipm(&p, 0.0, (0.0, 0.0), td + 3.0);
        assert_eq!(quiet.counters().retimed_ticks, 0);
        assert_eq!(
            touchdowns(&quiet),
            planned,
            "undisturbed, every step on time"
        );
        // 30 N s backward over 0.2 s across the first touchdown: the step after it lands sooner,
        // no single support is shorter than the shortest allowed, and the walk after a retimed
        // step moves with it (each touchdown as much sooner as the step before it, or more).
        let push = (td - 0.1, td + 0.1);
        let pg = pushed_lipm(&p, -150.0, push, td + 1.0);
        assert!(pg.counters().retimed_ticks > 0);
        let got = touchdowns(&pg);
        assert!(got[1] < planned[1], "{got:?}");
        let min = p.timing.single_support_min_s;
        for seg in pg.footsteps().segments() {
            if let SegmentKind::Single { .. } = seg.kind {
                assert!(seg.t1 - seg.t0 >= min - 1e-9, "{seg:?}");
            }
        }
        let sooner: Vec<f64> = got
            .iter()
            .zip(&planned)
            .map(|(a, b)| b.expect("step") - a.expect("step"))
            .collect();
        assert!(sooner.windows(2).all(|w| w[1] >= w[0] - 1e-9), "{sooner:?}");
    }

    /// A walk driven by `cmd` (repeated every half second until `until`, then stopped) on the
    /// ideal LIPM plant, to `t_end`; checks at every tick in single support that the commanded
    /// ZMP lies on the support sole, along and across it. Returns the generator and the CoM.
    fn driven_lipm(
        cmd: VelocityCommand,
        until: f64,
        t_end: f64,
    ) -> (PatternGenerator, ComEstimate) {
        let mut params = WalkingParams::paper();
        params.mpc.initial_state = InitialState::Measured;
        params.model.swing_leg_cmp_gain_s2 = 0.0;
        params.cp.dead_zone_m = 0.01;
        let stance = [
            FootPose::new(0.0, 0.11, 0.0),
            FootPose::new(0.0, -0.11, 0.0),
        ];
        let mut pg =
            PatternGenerator::from_stance(&params, &Walk::Velocity(cmd), stance).expect("walk");
        let mut com = ComEstimate {
            pos: [0.0; 2],
            vel: [0.0; 2],
        };
        let dt = params.timing.control_period_s;
        let half = [0.5 * params.foot.length_m, 0.5 * params.foot.width_m];
        let mut k = 0u64;
        loop {
            let t = k as f64 * dt;
            if t > t_end {
                return (pg, com);
            }
            if k.is_multiple_of(100) && t > 0.0 {
                let c = if t < until {
                    cmd
                } else {
                    VelocityCommand::default()
                };
                pg.command_velocity(t, &c).expect("command");
            }
            let out = pg.tick(t, &com, [0.0; 2]).expect("tick");
            if out.contact != [true, true] {
                let s = usize::from(out.contact[1]);
                let foot = out.feet[s];
                let z = [out.axes[0].zmp_cmd, out.axes[1].zmp_cmd];
                let local = unrotate(foot.yaw, [z[0] - foot.pos[0], z[1] - foot.pos[1]]);
                assert!(
                    local[0].abs() <= half[0] && local[1].abs() <= half[1],
                    "{t:.3}: ZMP {local:?} off the sole turned {:.3}",
                    foot.yaw
                );
            }
            for axis in Axis::BOTH {
                let s = out.plan.sample(axis, t + dt);
                com.pos[axis.index()] = s.pos;
                com.vel[axis.index()] = s.vel;
            }
            k += 1;
        }
    }

    #[test]
    fn a_turning_walk_on_the_lipm_keeps_its_zmp_on_the_turned_soles_and_stops_between_them() {
        let cmd = VelocityCommand {
            vx_mps: 0.15,
            vy_mps: 0.0,
            yaw_rate_rps: 0.15,
        };
        let (pg, com) = driven_lipm(cmd, 10.0, 16.0);
        assert_eq!(pg.velocity_command(), None, "stopped");
        let [l, r] = pg.final_stance();
        assert_eq!(l.yaw, r.yaw, "the feet end parallel");
        assert!(l.yaw > 1.0, "it turned: {}", l.yaw);
        // Standing between the feet, where the walk ended.
        let mid = [0.5 * (l.pos[0] + r.pos[0]), 0.5 * (l.pos[1] + r.pos[1])];
        assert!(
            (com.pos[0] - mid[0]).hypot(com.pos[1] - mid[1]) < 0.01,
            "{com:?} {mid:?}"
        );
        // On an arc of radius v / w, as far round as the feet turned.
        let radius = cmd.vx_mps / cmd.yaw_rate_rps;
        let on_arc = [radius * l.yaw.sin(), radius * (1.0 - l.yaw.cos())];
        assert!(
            (mid[0] - on_arc[0]).hypot(mid[1] - on_arc[1]) < 0.15,
            "{mid:?} {on_arc:?}"
        );
    }

    #[test]
    fn a_velocity_command_lapses_and_the_robot_stops() {
        let params = WalkingParams::paper();
        let cmd = VelocityCommand {
            vx_mps: 0.1,
            ..VelocityCommand::default()
        };
        let stance = [
            FootPose::new(0.0, 0.11, 0.0),
            FootPose::new(0.0, -0.11, 0.0),
        ];
        let mut pg =
            PatternGenerator::from_stance(&params, &Walk::Velocity(cmd), stance).expect("walk");
        let com = ComEstimate {
            pos: [0.0; 2],
            vel: [0.0; 2],
        };
        let timeout = params.drive.command_timeout_s;
        pg.tick(0.0, &com, [0.0; 2]).expect("tick");
        assert_eq!(pg.velocity_command(), Some(cmd));
        pg.tick(timeout - 0.005, &com, [0.0; 2]).expect("tick");
        assert_eq!(pg.velocity_command(), Some(cmd), "held");
        pg.tick(timeout, &com, [0.0; 2]).expect("tick");
        assert_eq!(pg.velocity_command(), None, "lapsed");
        assert_eq!(pg.counters().commands_timed_out, 1);
        // The walk ends within a few steps, the feet side by side.
        let f = pg.footsteps().footholds();
        assert!(f.len() <= 6, "{} footholds", f.len());
        assert!(pg.walk_ended(pg.footsteps().end_time()));
        // Side by side, beside where the support is going (its reference plus the MPC's
        // variation, under a millimetre here).
        let [l, r] = pg.final_stance();
        assert_relative_eq!(l.pos[0], r.pos[0], epsilon = 1e-3);
        assert_relative_eq!(
            l.pos[1] - r.pos[1],
            params.drive.step_width_m,
            epsilon = 1e-3
        );
        // A command beyond the limits is refused and changes nothing.
        let before = pg.footsteps().clone();
        let fast = VelocityCommand { vx_mps: 5.0, ..cmd };
        assert!(pg.command_velocity(0.5, &fast).is_err());
        assert_eq!(pg.footsteps(), &before);
    }

    #[test]
    fn the_support_frame_follows_the_feet_on_the_ground_in_both() {
        let foot = |x: f64, y: f64| FootState::at_rest([x, y, 0.0], 0.0);
        let planned = [foot(0.0, 0.11), foot(0.0, -0.11)];
        let mut f = SupportFrame::default();
        // Left on the ground in both, right only as measured: the left one counts.
        f.update(
            &[[0.02, 0.12, 0.0], [0.5, -0.2, 0.0]],
            [true, true],
            &planned,
            [true, false],
        );
        assert_relative_eq!(f.offset()[0], 0.02, epsilon = 1e-12);
        assert_relative_eq!(f.offset()[1], 0.01, epsilon = 1e-12);
        // Both: the mean.
        f.update(
            &[[0.02, 0.12, 0.0], [0.04, -0.11, 0.0]],
            [true, true],
            &planned,
            [true, true],
        );
        assert_relative_eq!(f.offset()[0], 0.03, epsilon = 1e-12);
        assert_relative_eq!(f.offset()[1], 0.005, epsilon = 1e-12);
        // No foot on the ground in both (or a non-finite measurement): kept.
        f.update(
            &[[f64::NAN, 0.0, 0.0], [9.0, 9.0, 0.0]],
            [true, false],
            &planned,
            [true, true],
        );
        assert_relative_eq!(f.offset()[0], 0.03, epsilon = 1e-12);
        let c = f.to_plan(&ComEstimate {
            pos: [0.1, 0.2],
            vel: [0.3, 0.4],
        });
        assert_relative_eq!(c.pos[0], 0.07, epsilon = 1e-12);
        assert_relative_eq!(c.pos[1], 0.195, epsilon = 1e-12);
        assert_eq!(c.vel, [0.3, 0.4]);
    }

    #[test]
    fn plan_samples_hit_the_solved_zmp_on_the_grid() {
        let mut sim = Sim::new();
        let out = sim.run_until(1.235);
        let p = out.plan;
        for axis in Axis::BOTH {
            let sol = sim.pg.mpc[axis.index()].last_solution();
            for i in 0..p.n {
                let t = p.t0 + p.first + i as f64 * p.ts;
                let s = p.sample(axis, t);
                assert!((s.zmp - sol.zmp[i]).abs() < 1e-9, "{axis:?} sample {i}");
            }
            // Continuous across an interval boundary.
            let tb = p.t0 + p.first;
            let (a, b) = (p.sample(axis, tb - 1e-9), p.sample(axis, tb + 1e-9));
            assert!((a.pos - b.pos).abs() < 1e-9 && (a.vel - b.vel).abs() < 1e-7);
        }
        assert!((p.sample(Axis::X, p.t0).zmp - out.axes[0].zmp_cmd).abs() < 1e-9);
    }

    #[test]
    fn a_one_interval_plan_is_sampled_over_its_span() {
        let x0 = Vector3::new(0.1, 0.2, -0.3);
        let p = Plan::from_parts(1.0, 0.05, 0.1, 0.077, [x0, x0], [&[2.0], &[-1.0]]);
        assert_eq!(p.n, 1);
        assert_relative_eq!(p.valid_until(), 1.05, epsilon = 1e-12);
        let end = advance(&x0, 2.0, 0.05);
        for t in [1.0, 1.03, 1.05, 2.0] {
            let s = p.sample(Axis::X, t);
            let x = advance(&x0, 2.0, (t - 1.0).min(0.05));
            assert_relative_eq!(s.pos, x[0], epsilon = 1e-12);
        }
        assert_relative_eq!(p.sample(Axis::X, 5.0).pos, end[0], epsilon = 1e-12);
    }

    #[test]
    fn a_non_finite_time_is_refused_and_fixes_no_foothold() {
        let mut sim = Sim::new();
        sim.run_until(0.6);
        let com = sim.com;
        let before = sim.pg.footsteps().clone();
        assert_eq!(
            sim.pg.tick(f64::NAN, &com, [0.0; 2]).err(),
            Some(PatternError::BadTime)
        );
        assert_eq!(
            sim.pg.tick(f64::INFINITY, &com, [0.0; 2]).err(),
            Some(PatternError::BadTime)
        );
        assert_eq!(sim.pg.footsteps(), &before);
        // The walk goes on.
        sim.run_until(3.0);
        assert!(sim.pg.footsteps().footholds()[3].fixed.is_some());
    }

    #[test]
    fn bad_estimate_reuses_the_last_plan() {
        let mut sim = Sim::new();
        let good = sim.run_until(2.0);
        let mut com = sim.com;
        com.vel[1] = f64::NAN;
        let t = good.plan.t0 + 0.005;
        let pg = &mut sim.pg;
        let out = pg.tick(t, &com, [0.0; 2]).expect("falls back");
        assert_eq!(out.source, PlanSource::LastPlan);
        assert_eq!(out.plan, good.plan);
        let c = pg.counters();
        assert_eq!(c.fallback_last_plan, 1);
        assert_eq!(c.qp_failures, 0, "a bad estimate is not a solver failure");
        let s = out.plan.sample(Axis::Y, t);
        assert!(s.pos.is_finite() && s.zmp.is_finite());
    }

    #[test]
    fn bad_estimate_without_any_plan_is_an_error() {
        let mut pg = generator();
        let com = ComEstimate {
            pos: [f64::NAN, 0.0],
            vel: [0.0, 0.0],
        };
        assert_eq!(
            pg.tick(0.0, &com, [0.0; 2]).err(),
            Some(PatternError::NoPlan)
        );
        // Past the horizon of the last plan, a bad estimate is refused too.
        let mut sim = Sim::new();
        let out = sim.run_until(1.0);
        let mut com = sim.com;
        com.pos[0] = f64::INFINITY;
        let late = out.plan.valid_until() + 0.1;
        assert_eq!(
            sim.pg.tick(late, &com, [0.0; 2]).err(),
            Some(PatternError::NoPlan)
        );
    }

    #[test]
    fn standing_with_no_step_to_come_the_plan_does_not_follow_the_capture_point() {
        let p = WalkingParams::paper();
        assert!(p.mpc.plan_follows_cp[0] && p.mpc.footstep_adjustment);
        let stand = WalkRequest {
            steps: 0,
            step_length_m: 0.0,
            step_width_m: 0.22,
            first_swing: Side::Left,
            start_delay_s: 0.5,
        };
        let mut pg = PatternGenerator::new(&p, &stand).expect("generator");
        // An estimate 12 cm ahead of the CoM the plan holds (a tilt error at start), for 1 s:
        // the CP control shifts the ZMP (dz), and the plan's CoM with it, within the foot; the
        // plan does not run after the estimate (taken in, it went 0.62 m in that second).
        let dt = p.timing.control_period_s;
        let mut x = [0.0; 2];
        for k in 0..200 {
            let t = k as f64 * dt;
            let com = ComEstimate {
                pos: [x[0] + 0.12, x[1]],
                vel: [0.0, 0.0],
            };
            let out = pg.tick(t, &com, [0.0; 2]).expect("tick");
            for axis in Axis::BOTH {
                x[axis.index()] = out.plan.sample(axis, t + dt).pos;
            }
        }
        assert!(x[0].abs() < 0.1, "the plan's CoM ran to {x:?}");
    }

    #[test]
    fn the_feet_ahead_are_where_the_generator_then_puts_them() {
        let mut sim = Sim::new();
        let touchdown = sim.pg.footsteps().touchdown_time(2).expect("first step");
        // Mid-swing: the samples reach through this touchdown, the double support and the next
        // swing.
        let now = sim.run_until(touchdown - 0.3);
        let t = sim.t - sim.pg.params().timing.control_period_s;
        assert_eq!(sim.pg.feet_ahead(t), now.feet);
        let ahead: Vec<_> = (1..=16)
            .map(|k| (t + 0.05 * k as f64, sim.pg.feet_ahead(t + 0.05 * k as f64)))
            .collect();
        let mut lifted = [false; 2];
        for (tk, predicted) in ahead {
            let out = sim.run_until(tk - 1e-6);
            for i in 0..2 {
                let d: f64 = (0..3)
                    .map(|a| (out.feet[i].pos[a] - predicted[i].pos[a]).powi(2))
                    .sum();
                assert!(
                    d.sqrt() < 1e-3,
                    "foot {i} at {tk}: {:?} vs {predicted:?}",
                    out.feet
                );
                lifted[i] |= predicted[i].pos[2] > 0.01;
            }
        }
        assert_eq!(lifted, [true, true], "both feet swing within the samples");
    }

    #[test]
    fn a_fixed_foothold_moves_the_later_references_on_the_reanchored_axes() {
        // (axes, variation of foothold 2 in x, shift of the later references): a variation within
        // the CP control's dead zone (5 cm) is not a recovery step.
        assert_eq!(WalkingParams::paper().cp.dead_zone_m, 0.05);
        for (reanchor, dx, shift) in [
            ([true, false], -0.06, -0.06),
            ([true, false], -0.04, 0.0),
            ([false, false], -0.06, 0.0),
        ] {
            let mut sim = Sim::new();
            sim.pg.params.mpc.reanchor_footholds = reanchor;
            let freeze = sim.pg.params().swing.freeze_s;
            let touchdown = sim.pg.footsteps().touchdown_time(2).expect("first step");
            sim.run_until(touchdown - freeze - 0.01);
            let before: Vec<_> = sim
                .pg
                .footsteps()
                .footholds()
                .iter()
                .map(|f| f.reference)
                .collect();
            let targets: Vec<_> = (3..before.len()).map(|j| sim.pg.target(j)).collect();
            // Foothold 2 put back and 6 cm out by a push, then frozen.
            sim.pg.df[2] = [dx, 0.06];
            sim.pg.fix_frozen(touchdown - freeze + 1e-3);
            assert_eq!(
                sim.pg.footsteps().footholds()[2].fixed,
                Some([before[2][0] + dx, before[2][1] + 0.06])
            );
            for (j, f) in sim.pg.footsteps().footholds().iter().enumerate().skip(3) {
                assert_relative_eq!(f.reference[0], before[j][0] + shift, epsilon = 1e-12);
                assert_eq!(f.reference[1], before[j][1], "y is not re-anchored");
                // Nothing jumps: the later footholds are where they were meant to be.
                let t = sim.pg.target(j);
                assert_relative_eq!(t[0], targets[j - 3][0], epsilon = 1e-12);
                assert_relative_eq!(t[1], targets[j - 3][1], epsilon = 1e-12);
            }
            // The walk goes on from there.
            let out = sim.run_until(touchdown + 1.0);
            assert_eq!(out.source, PlanSource::Solved);
        }
    }

    #[test]
    fn swing_target_freezes_and_the_foothold_is_fixed_before_touchdown() {
        let mut sim = Sim::new();
        let freeze = sim.pg.params().swing.freeze_s;
        let touchdown = sim.pg.footsteps().touchdown_time(2).expect("first step");
        sim.run_until(touchdown - freeze - 0.01);
        assert!(sim.pg.footsteps().footholds()[2].fixed.is_none());
        let out = sim.run_until(touchdown - freeze + 0.01);
        let f = sim.pg.footsteps().footholds()[2];
        assert!(f.fixed.is_some());
        assert_eq!(out.next_foothold, 3);
        // The swing foot lands where the foothold was fixed.
        let out = sim.run_until(touchdown + 0.001);
        let left = out.feet[0].pos;
        let fixed = f.fixed.expect("fixed");
        assert!((left[0] - fixed[0]).abs() < 1e-6 && (left[1] - fixed[1]).abs() < 1e-6);
        assert!(left[2].abs() < 1e-9);
        assert!(out.contact[0] && out.contact[1]);
    }

    /// After a step longer than the backward step limit, the foot behind may stay where it
    /// stands: the bound of its step (eq. 14) holds its place, the limits elsewhere.
    #[test]
    fn the_foot_behind_a_long_step_may_stay_where_it_stands() {
        let p = WalkingParams::paper();
        let long = WalkRequest {
            steps: 5,
            step_length_m: 0.35,
            ..request()
        };
        let mut sim = Sim::new();
        sim.pg = PatternGenerator::new(&p, &long).expect("generator");
        let lim = p.step_limits;
        let mut checked = 0;
        while sim.t < 6.0 {
            let t = sim.t;
            sim.run_until(t);
            let pg = &sim.pg;
            let f = pg.next_unfixed;
            if pg.swing.is_some() || f < 3 || f >= pg.plan.footholds().len() {
                continue;
            }
            let holds = pg.plan.footholds();
            let stands = holds[..f]
                .iter()
                .rposition(|h| h.side == holds[f].side)
                .expect("the foot's last foothold");
            let stay = holds[stands].position()[0] - holds[f - 1].position()[0];
            let step = pg.inputs[0].steps[0];
            assert!(step.active);
            assert_relative_eq!(step.lo, stay.min(lim.sagittal_min_m), epsilon = 1e-12);
            assert_relative_eq!(step.hi, lim.sagittal_max_m, epsilon = 1e-12);
            if stay < lim.sagittal_min_m - 0.01 {
                checked += 1;
            }
        }
        assert!(checked > 0, "no double support after a long step");
    }
}
