//! The pattern-generator node: every 5 ms, the latest state estimate in,
//! [`PatternGenerator::tick`], the plan out, valid from 5 ticks later (logical execution time).

use capstep_bus::TICK_NS;
use capstep_common::Axis;
use capstep_common::footstep::{FootstepPlan, Walk, WalkRequest};
use capstep_common::params::{QpSolverKind, WalkingParams};
use capstep_common::pattern::{
    ComEstimate, PatternError, PatternGenerator, PlanSource, SupportFrame, TickOutput,
};
use capstep_common::qp::{QpStatus, SolveBudget};
use capstep_common::swing::FootState;
use capstep_msg::topics::{PLAN_PATTERN, PLAN_WALK, STATE_ESTIMATE};
use capstep_msg::{MAX_PLAN_INTERVALS, PatternPlan, StateEstimate, WalkCommand};
pub use capstep_msg::{walk_message, walk_request};
use capstep_node::{Clock, Context, Input, Node, Output, StepError};

/// `PatternPlan.source` of a plan's source: 0 solved, 1 last plan, 2 nominal.
pub fn plan_source_code(source: PlanSource) -> u8 {
    match source {
        PlanSource::Solved => 0,
        PlanSource::LastPlan => 1,
        PlanSource::Nominal => 2,
    }
}

/// The source a `PatternPlan.source` code names (unknown codes as the nominal plan, the last
/// resort).
pub fn plan_source(code: u8) -> PlanSource {
    match code {
        0 => PlanSource::Solved,
        1 => PlanSource::LastPlan,
        _ => PlanSource::Nominal,
    }
}

/// `PatternPlan.solver` of a solver: 0 active-set, 1 Clarabel.
pub fn solver_code(solver: QpSolverKind) -> u8 {
    match solver {
        QpSolverKind::ActiveSet => 0,
        QpSolverKind::Clarabel => 1,
    }
}

/// The solver a `PatternPlan.solver` code names.
pub fn solver_kind(code: u8) -> QpSolverKind {
    match code {
        0 => QpSolverKind::ActiveSet,
        _ => QpSolverKind::Clarabel,
    }
}

/// The plan message of a tick; `t_offset` turns the generator's time into bus time \[s\]; it is
/// valid `let_ticks` after `tick` (logical execution time).
pub fn plan_message(out: &TickOutput, t_offset: f64, tick: u64, let_ticks: u64) -> PatternPlan {
    let p = &out.plan;
    let mut m = PatternPlan {
        valid_from_tick: tick + let_ticks,
        t0: p.t0 + t_offset,
        first: p.first,
        ts: p.ts,
        h_over_g: p.h_over_g,
        n: p.n.min(MAX_PLAN_INTERVALS) as u32,
        source: plan_source_code(out.source),
        solver: solver_code(out.solver),
        qp_status: out.status.map(QpStatus::code),
        qp_iterations: out.iterations,
        contact: out.contact,
        zmp_des: [out.axes[0].zmp_des, out.axes[1].zmp_des],
        cp_error: [out.axes[0].cp_error, out.axes[1].cp_error],
        cp_ref: [out.axes[0].cp_ref, out.axes[1].cp_ref],
        dz: [out.axes[0].dz, out.axes[1].dz],
        zmp_cmd: [out.axes[0].zmp_cmd, out.axes[1].zmp_cmd],
        ..PatternPlan::default()
    };
    for axis in Axis::BOTH {
        let a = axis.index();
        let x = p.state0(axis);
        m.state0[a] = [x[0], x[1], x[2]];
        for (i, u) in p.jerks(axis).iter().take(MAX_PLAN_INTERVALS).enumerate() {
            m.jerk[a][i] = *u;
        }
        m.feet[a] = out.feet[a].pos;
        m.feet_yaw[a] = out.feet[a].yaw;
    }
    m.frame_yaw = out.frame_yaw;
    m
}

/// Spacing of a plan's feet ahead \[s\]: its 16 samples reach 0.8 s, past the restart of a killed
/// pattern generator on a loaded machine (up to about 0.4 s) and within the horizon.
pub const FEET_AHEAD_DT_S: f64 = 0.05;

/// The pattern-generator node: the generator and the estimate it last consumed, as a plain value
/// with a step. The process feeds it from the bus; a replay feeds it from a log.
#[derive(Debug)]
pub struct PatternGenNode {
    pg: PatternGenerator,
    params: WalkingParams,
    walk: Walk,
    walk_id: u64,
    walk_tick: u64,
    /// A request that came while walking, taken when the walk ends.
    pending: Option<(u64, Walk)>,
    com: ComEstimate,
    measured_feet: [[f64; 3]; 2],
    measured_contact: [bool; 2],
    planned: Option<([FootState; 2], [bool; 2])>,
    support: SupportFrame,
    estimate_seq: u64,
    /// Bus tick of the walk's time 0, once known.
    start_tick: Option<u64>,
    /// Where the first walk's time 0 lies on the bus clock, if it is fixed there
    /// ([`PatternGenNode::with_origin`]); else it is the first step's tick.
    origin: Option<u64>,
    /// Tick of the last announcement of the walk on `plan/walk`.
    announced: Option<u64>,
    /// Walk requests refused.
    refused: u64,
    /// In a replay, the next step's solve budget as the run spent it.
    recalled: Option<LoggedBudget>,
    /// Tick of the newest state estimate.
    estimate_tick: Option<u64>,
    /// Plans made without an estimate young enough (`cp.max_estimate_age_s`).
    pub plans_without_estimate: u64,
}

/// What became of a walk request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WalkRequestOutcome {
    /// The walk being planned or held pending (pattern-gen's own announcement, say).
    Known,
    /// Taken: the new walk starts now.
    Started,
    /// Taken while walking: its steps follow the one under way, which lands on foothold
    /// `after_foothold` as planned.
    Continued {
        /// The foothold after which the new steps begin.
        after_foothold: usize,
    },
    /// Held until the walk being planned ends (a newer request replaces it): it came in the last
    /// weight shift, with no step left to continue after.
    Pending,
}

/// Why a walk request was not taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WalkRequestError {
    /// The request itself is invalid.
    #[error("walk request {id} refused: {reason}")]
    Invalid {
        /// Its number.
        id: u64,
        /// What is wrong with it.
        reason: String,
    },
}

impl PatternGenNode {
    /// A node for `walk` with the default parameters.
    ///
    /// # Errors
    /// [`PatternError`]: the walk is refused.
    pub fn new(walk: &WalkRequest) -> Result<Self, PatternError> {
        Self::with_params(&WalkingParams::paper(), walk)
    }

    /// A node for `walk` with `params`.
    ///
    /// # Errors
    /// [`PatternError`]: the walk or the parameters are refused.
    pub fn with_params(params: &WalkingParams, walk: &WalkRequest) -> Result<Self, PatternError> {
        Ok(Self {
            pg: PatternGenerator::new(params, walk)?,
            params: *params,
            walk: Walk::Steps(*walk),
            walk_id: 0,
            walk_tick: 0,
            pending: None,
            com: ComEstimate {
                pos: [0.0; 2],
                vel: [0.0; 2],
            },
            measured_feet: [[0.0; 3]; 2],
            measured_contact: [false; 2],
            planned: None,
            support: SupportFrame::default(),
            estimate_seq: 0,
            start_tick: None,
            origin: None,
            announced: None,
            refused: 0,
            recalled: None,
            estimate_tick: None,
            plans_without_estimate: 0,
        })
    }

    /// The same node with its walk's time 0 at bus tick `origin` rather than at its first step:
    /// a node started (or restarted) after it takes the walk up where the clock has it, its
    /// footholds where the plan puts them by then and its CoM as measured; before it, the robot
    /// stands.
    pub fn with_origin(mut self, origin: u64) -> Self {
        self.origin = Some(origin);
        self
    }

    /// Ticks between two plans.
    pub fn period_ticks(&self) -> u64 {
        capstep_node::ticks(self.pg.params().timing.control_period_s)
    }

    /// The walk being planned.
    pub fn walk(&self) -> &Walk {
        &self.walk
    }

    /// A walk request arrived on `plan/walk` at tick `tick`. A generator whose walk has ended (or
    /// that stands: a walk of no steps) takes it at once: the new walk starts from the footholds
    /// the feet stand on, so its plans continue the standing ones, and its time (and start delay)
    /// counts from the next tick. While walking, the request takes over after the step under way
    /// ([`PatternGenerator::continue_with`]): that foot lands where it is going and the new steps
    /// follow without a pause, so a walk can be stopped early (one step, of length 0) or changed.
    /// In the walk's last weight shift, with no step left, it waits for the walk's end (the
    /// newest one waiting is taken). The walk planned or pending is not a new request.
    ///
    /// # Errors
    /// [`WalkRequestError`]: the request is invalid (checked on arrival, also while it would wait).
    pub fn on_walk_request(
        &mut self,
        m: &WalkCommand,
        tick: u64,
    ) -> Result<WalkRequestOutcome, WalkRequestError> {
        if m.id == self.walk_id || self.pending.as_ref().is_some_and(|(id, _)| *id == m.id) {
            return Ok(WalkRequestOutcome::Known);
        }
        let invalid = |reason: String| WalkRequestError::Invalid { id: m.id, reason };
        let walk = walk_request(m).map_err(|e| invalid(e.to_string()))?;
        // Checked now, so that a bad request is refused when it comes, not when it is due: the
        // walk it would start from where this one ends. Only the footstep plan depends on the
        // request (the MPC was set up from the same parameters at start), so only it is built
        // here, not a whole generator in the 200 Hz loop. A footstep list taken while walking
        // is checked against the step it follows, below.
        let p = self.params;
        let end = self.pg.final_stance();
        let check_from_end = |w: &Walk| {
            FootstepPlan::from_stance(w, &p, end)
                .map(|_| ())
                .map_err(|e| invalid(e.to_string()))
        };
        let standing = self.pg.walk_ended(self.time(tick));
        let stop = matches!(&walk, Walk::Velocity(c) if c.is_stop());
        if standing && stop && self.pending.is_none() {
            // Nothing to stop.
            return Ok(WalkRequestOutcome::Known);
        }
        if !matches!(walk, Walk::Footsteps(_)) || standing {
            check_from_end(&walk)?;
        }
        // A request refused below leaves the one waiting before it waiting.
        let previous = self.pending.replace((m.id, walk.clone()));
        match self.start_next(tick) {
            Ok(true) => return Ok(WalkRequestOutcome::Started),
            Ok(false) => {}
            Err(e) => {
                self.pending = previous;
                return Err(invalid(e.to_string()));
            }
        }
        let t = self.time(tick);
        let continued = match &walk {
            Walk::Velocity(cmd) => self.pg.command_velocity(t, cmd),
            other => self.pg.continue_with(t, other),
        };
        match continued {
            Ok(None) => {
                // Waiting for the walk's end: a list then starts from where it ends.
                if matches!(walk, Walk::Footsteps(_))
                    && let Err(e) = check_from_end(&walk)
                {
                    self.pending = previous;
                    return Err(e);
                }
                Ok(WalkRequestOutcome::Pending)
            }
            Ok(Some(after_foothold)) => {
                self.pending = None;
                self.walk = walk;
                self.walk_id = m.id;
                Ok(WalkRequestOutcome::Continued { after_foothold })
            }
            Err(e) => {
                self.pending = previous;
                Err(invalid(e.to_string()))
            }
        }
    }

    /// Starts the pending walk at `tick` if the current one has ended.
    fn start_next(&mut self, tick: u64) -> Result<bool, capstep_common::pattern::PatternError> {
        let Some((id, walk)) = self.pending.clone() else {
            return Ok(false);
        };
        if !self.pg.walk_ended(self.time(tick)) {
            return Ok(false);
        }
        self.pg = PatternGenerator::from_stance(&self.params, &walk, self.pg.final_stance())?;
        self.pending = None;
        self.walk = walk;
        self.walk_id = id;
        self.walk_tick = tick;
        self.start_tick = None;
        self.origin = None;
        // The feet stay where they are: the support frame carries on.
        self.planned = None;
        Ok(true)
    }

    /// The generator's time at `tick` \[s\] (0 before its first tick); negative before the walk's
    /// origin (the robot stands until its time comes).
    fn time(&self, tick: u64) -> f64 {
        self.start_tick
            .map_or(0.0, |s| (tick as f64 - s as f64) * TICK_NS as f64 * 1e-9)
    }

    /// The generator (its last QPs, for dumps).
    pub fn generator(&self) -> &PatternGenerator {
        &self.pg
    }

    /// Number of the walk being planned (0: the one the node was made with).
    pub fn walk_id(&self) -> u64 {
        self.walk_id
    }

    /// A state estimate arrived.
    pub fn on_estimate(&mut self, e: &StateEstimate) {
        self.com = ComEstimate {
            pos: [e.com_pos[0], e.com_pos[1]],
            vel: [e.com_vel[0], e.com_vel[1]],
        };
        self.measured_feet = e.feet;
        self.measured_contact = e.contact;
        self.estimate_seq = e.header.seq;
        self.estimate_tick = Some(e.header.tick);
    }

    /// The plan of tick `tick` (header left for the publisher), or why there is none; the solves
    /// bounded by their iterations only.
    ///
    /// # Errors
    /// [`PatternError`]: the tick is before the last one, or the walk waiting cannot start.
    pub fn plan(&mut self, tick: u64) -> Result<PatternPlan, PatternError> {
        self.step_with_budget(tick, &mut capstep_common::qp::Unlimited)
    }

    /// [`PatternGenNode::plan`] with a budget for each solve ([`ClockBudget`] under a driver,
    /// [`LoggedBudget`] in a replay).
    ///
    /// # Errors
    /// As [`PatternGenNode::plan`].
    pub fn step_with_budget(
        &mut self,
        tick: u64,
        budget: &mut dyn SolveBudget,
    ) -> Result<PatternPlan, PatternError> {
        self.start_next(tick)?;
        let start_tick = *self.start_tick.get_or_insert(self.origin.unwrap_or(tick));
        let t = self.time(tick);
        if let Some((feet, contact)) = &self.planned {
            self.support
                .update(&self.measured_feet, self.measured_contact, feet, *contact);
        }
        // An estimate too old (or none yet) describes no robot: the last plan's own state stands
        // in for it, so the plan goes on from itself without measured CP feedback.
        let max_age = capstep_node::ticks(self.params.cp.max_estimate_age_s);
        let fresh = self
            .estimate_tick
            .is_some_and(|e| tick.saturating_sub(e) <= max_age);
        let planned = (!fresh).then(|| self.pg.planned_com(t)).flatten();
        let com = planned.unwrap_or_else(|| self.support.to_plan(&self.com));
        let out = self.pg.tick_with_budget(t, &com, [0.0; 2], budget)?;
        self.planned = Some((out.feet, out.contact));
        let offset = start_tick as f64 * TICK_NS as f64 * 1e-9;
        // Logical execution time: one control period (the plan of tick k is used from tick k + 5).
        let mut m = plan_message(&out, offset, tick, self.period_ticks());
        m.support_offset = self.support.offset();
        if let Some(c) = self.pg.velocity_command() {
            m.velocity_command = [c.vx_mps, c.vy_mps, c.yaw_rate_rps];
        }
        m.feet_ahead_dt = FEET_AHEAD_DT_S;
        for (k, f) in m.feet_ahead.iter_mut().enumerate() {
            let [l, r] = self.pg.feet_ahead(t + (k + 1) as f64 * FEET_AHEAD_DT_S);
            *f = [
                l.pos[0], l.pos[1], l.pos[2], l.yaw, r.pos[0], r.pos[1], r.pos[2], r.yaw,
            ];
        }
        m.estimate_seq = if planned.is_some() {
            self.plans_without_estimate += 1;
            if self.plans_without_estimate.is_power_of_two() {
                tracing::warn!(
                    tick,
                    plans = self.plans_without_estimate,
                    "no state estimate young enough: planning from the last plan"
                );
            }
            0
        } else {
            self.estimate_seq
        };
        m.walk_tick = self.walk_tick;
        m.walk_id = self.walk_id;
        m.walks_refused = self.refused;
        m.commands_timed_out = self.pg.counters().commands_timed_out;
        m.foothold_shift = self.pg.variation(out.next_foothold);
        let footholds = self.pg.footsteps().footholds();
        for (k, j) in (out.next_foothold..footholds.len())
            .take(capstep_msg::MAX_PLAN_FOOTHOLDS)
            .enumerate()
        {
            m.foothold_ref[k] = footholds[j].reference;
            m.foothold_yaw[k] = footholds[j].yaw;
            m.foothold_target[k] = self.pg.target(j);
            m.foothold_left[k] = footholds[j].side == capstep_common::Side::Left;
            m.foothold_count = k as u32 + 1;
        }
        Ok(m)
    }
}

/// The time bound of each solve (`mpc.solver_time_limit_s`) on the driver's clock: the wall
/// clock in a process; in lockstep no time passes within a tick, so it never runs out there. The
/// clock is read here, in the node's adapter, never in the algorithm.
pub struct ClockBudget<'a> {
    clock: &'a dyn Clock,
    limit_ns: u64,
    deadline_ns: u64,
}

impl<'a> ClockBudget<'a> {
    /// A budget of `limit_s` seconds per solve on `clock`.
    pub fn new(clock: &'a dyn Clock, limit_s: f64) -> Self {
        Self {
            clock,
            limit_ns: (limit_s * 1e9) as u64,
            deadline_ns: 0,
        }
    }
}

impl SolveBudget for ClockBudget<'_> {
    fn begin(&mut self) {
        self.deadline_ns = self.clock.now_ns().saturating_add(self.limit_ns);
    }
    fn exhausted(&mut self) -> bool {
        self.clock.now_ns() >= self.deadline_ns
    }
}

/// A replay's budget: runs out at once for the solves that ran out of time in the log (the
/// plan's `qp_status`, axis x then y), never for the others, so the replay takes the same
/// fallback.
#[derive(Debug, Clone, Copy)]
pub struct LoggedBudget {
    timed_out: [bool; 2],
    next: usize,
    current: bool,
}

impl LoggedBudget {
    /// The budget of the tick whose plan is `logged`.
    pub fn of(logged: &PatternPlan) -> Self {
        Self {
            timed_out: logged.qp_status.map(|s| s == QpStatus::TimeLimit.code()),
            next: 0,
            current: false,
        }
    }
}

impl SolveBudget for LoggedBudget {
    fn begin(&mut self) {
        self.current = self.timed_out.get(self.next).copied().unwrap_or(false);
        self.next += 1;
    }
    fn exhausted(&mut self) -> bool {
        self.current
    }
}

/// Announces the walk again every second, so that a recorder that joins late has it.
const ANNOUNCE_TICKS: u64 = 1000;

capstep_node::ports! {
    /// pattern-gen's inputs.
    pub struct PatternGenInputs {
        /// The state estimate (the newest).
        estimate: Input<StateEstimate>,
        /// Walk requests (and its own announcements, which it knows).
        walk: Input<WalkCommand>,
    }
}

capstep_node::ports! {
    /// pattern-gen's outputs.
    pub struct PatternGenOutputs {
        /// The plan, every period.
        plan: Output<PatternPlan>,
        /// The walk it plans: at its first step, at once when it takes a request, then every
        /// second.
        walk: Output<WalkCommand>,
    }
}

impl Node for PatternGenNode {
    type Inputs = PatternGenInputs;
    type Outputs = PatternGenOutputs;

    fn name(&self) -> &'static str {
        "pattern-gen"
    }

    fn ports(&self) -> (PatternGenInputs, PatternGenOutputs) {
        (
            PatternGenInputs {
                estimate: Input::new(&STATE_ESTIMATE).latest_only(),
                walk: Input::new(&PLAN_WALK),
            },
            PatternGenOutputs {
                plan: Output::new(&PLAN_PATTERN),
                walk: Output::new(&PLAN_WALK),
            },
        )
    }

    fn period_ticks(&self) -> u64 {
        PatternGenNode::period_ticks(self)
    }

    fn step(
        &mut self,
        ctx: &Context<'_>,
        inputs: &PatternGenInputs,
        out: &mut PatternGenOutputs,
    ) -> Result<(), StepError> {
        let tick = ctx.tick;
        for m in inputs.walk.samples() {
            match self.on_walk_request(m, tick) {
                Ok(WalkRequestOutcome::Known | WalkRequestOutcome::Pending) => {}
                // Announced at once: the tick a replay re-creates the walk at.
                Ok(WalkRequestOutcome::Started | WalkRequestOutcome::Continued { .. }) => {
                    self.announced = None;
                }
                Err(err) => {
                    // Each said: requests come at an operator's pace (teleop and viz check theirs
                    // before they send), and the plan carries the count.
                    self.refused += 1;
                    tracing::warn!(tick, refused = self.refused, "{err}");
                }
            }
        }
        if let Some(e) = inputs.estimate.latest() {
            self.on_estimate(e);
        }
        let walk_before = self.walk_id();
        let t0 = ctx.clock.now_ns();
        let plan = match self.recalled.take() {
            Some(mut logged) => self.step_with_budget(tick, &mut logged),
            None => {
                let limit = self.params.mpc.solver_time_limit_s;
                self.step_with_budget(tick, &mut ClockBudget::new(ctx.clock, limit))
            }
        };
        let compute_ns = ctx.clock.now_ns().saturating_sub(t0);
        // A pending walk the step started is announced at once too.
        if self.walk_id() != walk_before {
            self.announced = None;
        }
        let plan = plan.map(|m| {
            out.plan.push(PatternPlan {
                compute_us: compute_ns as f64 * 1e-3,
                ..m
            })
        });
        if self.announced.is_none_or(|a| tick >= a + ANNOUNCE_TICKS) {
            out.walk.push(WalkCommand {
                origin_tick: self.start_tick.unwrap_or(tick),
                ..walk_message(self.walk_id(), self.walk())
            });
            self.announced = Some(tick);
        }
        Ok(plan?)
    }

    /// A solve the run's clock cut short is cut short again.
    fn recall(&mut self, recorded: &PatternGenOutputs) {
        self.recalled = recorded.plan.pending().next().map(LoggedBudget::of);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstep_common::Side;

    fn standing() -> WalkRequest {
        WalkRequest {
            steps: 0,
            step_length_m: 0.0,
            step_width_m: 0.22,
            first_swing: Side::Left,
            start_delay_s: 1.0,
        }
    }

    /// Estimates of a robot standing still with its CoM at `com` and its soles at `feet`.
    fn standing_estimate(seq: u64, com: [f64; 2], feet: [[f64; 3]; 2]) -> StateEstimate {
        let mut e = StateEstimate {
            com_pos: [com[0], com[1], 0.77],
            cp: com,
            contact: [true, true],
            feet,
            ..StateEstimate::default()
        };
        e.header.seq = seq;
        e
    }

    /// A budget spent from the start: every solve runs out of time at once.
    struct Spent;
    impl SolveBudget for Spent {
        fn exhausted(&mut self) -> bool {
            true
        }
    }

    #[test]
    fn a_solve_out_of_time_falls_back_is_logged_and_is_re_created_by_the_replay_budget() {
        let walk = WalkRequest {
            steps: 4,
            ..standing()
        };
        let feet = [[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]];
        let run = |timed_out: &[u64], replayed: Option<&[PatternPlan]>| {
            let mut node = PatternGenNode::new(&walk).expect("node");
            let mut plans = Vec::new();
            for k in 0..60u64 {
                node.on_estimate(&standing_estimate(k + 1, [0.0, 0.0], feet));
                let tick = 1000 + 5 * k;
                let p = match replayed {
                    Some(log) => {
                        node.step_with_budget(tick, &mut LoggedBudget::of(&log[k as usize]))
                    }
                    None if timed_out.contains(&k) => node.step_with_budget(tick, &mut Spent),
                    None => node.plan(tick),
                }
                .expect("plan");
                plans.push(p);
            }
            plans
        };
        let live = run(&[20, 21, 40], None);
        for k in [20, 21, 40] {
            let p = &live[k];
            assert_eq!(p.qp_status, [QpStatus::TimeLimit.code(); 2], "tick {k}");
            assert_eq!(p.source, 1, "the last plan is reused");
            assert_eq!(p.solver, 0);
        }
        assert_eq!(live[22].qp_status, [QpStatus::Solved.code(); 2]);
        assert_eq!(live[22].source, 0);
        // A replay fed the logged statuses takes the same fallbacks: the same plans bit for bit.
        let replay = run(&[], Some(&live));
        assert_eq!(replay, live);
        // Without them it would not (the timed-out ticks would solve).
        let unbounded = run(&[], None);
        assert_ne!(unbounded[20], live[20]);
    }

    #[test]
    fn the_cp_error_is_taken_against_the_support_not_the_odometry_frame() {
        let shifted =
            |feet: [[f64; 3]; 2], d: [f64; 2]| feet.map(|f| [f[0] + d[0], f[1] + d[1], f[2]]);
        let d = [0.05, -0.03];
        // The whole robot stands d away from the plan's footholds (leg odometry drifted): no
        // CP error. Only its CoM d away from the soles: a CP error of d.
        for (com_moves_alone, want) in [(false, [0.0, 0.0]), (true, d)] {
            let mut node = PatternGenNode::new(&standing()).expect("node");
            let planned = node.plan(0).expect("plan").feet;
            let feet = if com_moves_alone {
                planned
            } else {
                shifted(planned, d)
            };
            let mut last = None;
            for k in 1..400u64 {
                let mut e = standing_estimate(k, d, feet);
                e.header.tick = 5 * k;
                node.on_estimate(&e);
                last = Some(node.plan(5 * k).expect("plan"));
            }
            let p = last.expect("plans");
            for a in 0..2 {
                assert!(
                    (p.cp_error[a] - want[a]).abs() < 1e-3,
                    "{com_moves_alone}: axis {a}: {:?}",
                    p.cp_error
                );
                let offset = if com_moves_alone { 0.0 } else { d[a] };
                assert!((p.support_offset[a] - offset).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn a_request_starts_a_walk_when_standing_takes_over_after_the_step_under_way_and_waits_in_the_last_shift()
     {
        // Planning from its own plans with no CP feedback (no estimates here), the generator keeps
        // the reference footholds, so where each walk leaves the feet is known.
        let params = WalkingParams::with_overrides_str(
            "mpc = { initial_state = \"plan\" }\ncp = { feedback = false }",
        )
        .expect("params");
        let mut node = PatternGenNode::with_params(&params, &standing()).expect("node");
        for k in 0..100 {
            let p = node.plan(1000 + 5 * k).expect("plan");
            assert_eq!(p.contact, [true, true], "standing");
            assert_eq!(p.walk_tick, 0);
        }
        // Its own announcement is not a request.
        assert_eq!(
            node.on_walk_request(&walk_message(0, &Walk::Steps(standing())), 1500),
            Ok(WalkRequestOutcome::Known)
        );
        let walk = WalkRequest {
            steps: 8,
            step_length_m: 0.1,
            start_delay_s: 0.5,
            ..standing()
        };
        assert_eq!(
            node.on_walk_request(&walk_message(1, &Walk::Steps(walk)), 1500),
            Ok(WalkRequestOutcome::Started)
        );
        assert_eq!((node.walk(), node.walk_id()), (&Walk::Steps(walk), 1));
        let plans: Vec<PatternPlan> = (0..600)
            .map(|k| node.plan(1500 + 5 * k).expect("plan"))
            .collect();
        assert!(plans.iter().all(|p| p.walk_tick == 1500));
        // Its time counts from the request: the first lift-off comes as many plans after it as
        // for a generator started with this walk.
        let lift = |plans: &[PatternPlan]| {
            plans
                .iter()
                .position(|p| p.contact != [true, true])
                .expect("a step")
        };
        let mut direct = PatternGenNode::with_params(&params, &walk).expect("node");
        let reference: Vec<PatternPlan> = (0..600)
            .map(|k| direct.plan(7000 + 5 * k).expect("plan"))
            .collect();
        assert!(lift(&plans) > 100, "standing through the start delay");
        assert_eq!(lift(&plans), lift(&reference));
        // From here a robot that follows its plans exactly: each estimate is the last plan's state.
        let stop = WalkRequest {
            steps: 1,
            step_length_m: 0.0,
            ..walk
        };
        let next = WalkRequest {
            steps: 2,
            start_delay_s: 0.2,
            ..walk
        };
        let bad = WalkRequest {
            step_width_m: -1.0,
            ..walk
        };
        let mut plans: Vec<PatternPlan> = Vec::new();
        for k in 0..2000 {
            let tick = 4500 + 5 * k;
            if tick == 4500 {
                // 3.0 s into the walk the left foot swings to foothold 4 (x = 0.3): the stop
                // lets it land there and closes with the right foot beside it.
                assert_eq!(
                    node.on_walk_request(&walk_message(2, &Walk::Steps(stop)), tick),
                    Ok(WalkRequestOutcome::Continued { after_foothold: 4 })
                );
                assert_eq!((node.walk(), node.walk_id()), (&Walk::Steps(stop), 2));
            }
            if tick == 6300 {
                // 4.8 s: the closing step has landed, the weight shifts to between the feet;
                // the next walk waits for the end (5.2 s), and a bad one is refused at once.
                assert_eq!(
                    node.on_walk_request(&walk_message(3, &Walk::Steps(next)), tick),
                    Ok(WalkRequestOutcome::Pending)
                );
                assert_eq!(
                    node.on_walk_request(&walk_message(3, &Walk::Steps(next)), tick + 100),
                    Ok(WalkRequestOutcome::Known)
                );
                assert!(matches!(
                    node.on_walk_request(&walk_message(4, &Walk::Steps(bad)), tick),
                    Err(WalkRequestError::Invalid { id: 4, .. })
                ));
                assert_eq!(node.walk_id(), 2);
            }
            if let Some(p) = plans.last() {
                let mut e = StateEstimate {
                    com_pos: [p.state0[0][0], p.state0[1][0], 0.77],
                    com_vel: [p.state0[0][1], p.state0[1][1], 0.0],
                    contact: p.contact,
                    feet: p.feet,
                    ..StateEstimate::default()
                };
                e.header.seq = k;
                node.on_estimate(&e);
            }
            plans.push(node.plan(tick).expect("plan"));
        }
        let feet_x = |p: &PatternPlan| [p.feet[0][0], p.feet[1][0]];
        // The feet never jump: at most a swing's few millimetres from one plan to the next.
        for w in plans.windows(2) {
            for side in 0..2 {
                let d = (w[1].feet[side][0] - w[0].feet[side][0]).abs();
                assert!(d < 0.01, "{:?} -> {:?}", w[0].feet, w[1].feet);
            }
        }
        // The stopped walk stands at x = 0.3 (eight steps would have gone to 0.7), on the same
        // time axis, before the next walk starts from there and ends 0.1 m further.
        let switch = plans
            .iter()
            .position(|p| p.walk_tick != 1500)
            .expect("the pending walk started");
        assert_eq!(plans[switch].walk_tick, 6700, "at the stopped walk's end");
        assert_eq!(node.walk_id(), 3);
        let before = &plans[switch - 1];
        assert_eq!(before.contact, [true, true]);
        for x in feet_x(before) {
            assert!((x - 0.3).abs() < 1e-3, "{:?}", before.feet);
        }
        assert!(
            plans[..switch]
                .iter()
                .all(|p| feet_x(p).iter().all(|x| *x < 0.3 + 1e-3))
        );
        for x in feet_x(plans.last().expect("plans")) {
            assert!((x - 0.4).abs() < 1e-3, "{:?}", plans.last().map(|p| p.feet));
        }
        assert!(plans[switch..].iter().any(|p| p.contact != [true, true]));
    }

    #[test]
    fn under_the_lockstep_driver_it_announces_its_walk_at_start_and_every_second_as_in_a_process() {
        let mut ls = capstep_node::lockstep::Lockstep::new(false);
        ls.add(PatternGenNode::new(&standing()).expect("node"))
            .expect("add");
        let mut walk = ls.subscriber(&PLAN_WALK, None).expect("walk");
        let estimate = ls.publisher(&STATE_ESTIMATE).expect("estimate");
        let mut ticks = Vec::new();
        for tick in 0..2600 {
            if tick % 5 == 0 {
                let feet = [[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]];
                ls.publish(&estimate, tick, standing_estimate(tick + 1, [0.0; 2], feet));
            }
            ls.step(tick);
            while let Some(m) = ls.receive(&mut walk, tick) {
                ticks.push(m.header.tick);
            }
        }
        assert_eq!(ticks, [0, 1000, 2000]);
    }

    #[test]
    fn with_its_estimate_stale_it_plans_from_its_last_plan_without_cp_feedback() {
        // The plan does not follow the capture point here: a 10 cm error is beyond its dead zone,
        // so the plan would take it in, and the CP error below would be the plan's own drift
        // from it, not the decay this test looks for.
        let params =
            WalkingParams::with_overrides_str("mpc = { plan_follows_cp = [false, false] }")
                .expect("params");
        let mut ls = capstep_node::lockstep::Lockstep::new(false);
        let node = ls
            .add(PatternGenNode::with_params(&params, &standing()).expect("node"))
            .expect("add");
        let mut plans = ls.subscriber(&PLAN_PATTERN, None).expect("plans");
        let estimate = ls.publisher(&STATE_ESTIMATE).expect("estimate");
        let feet = [[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]];
        let mut got = Vec::new();
        // The truth until 1000; then an estimate 10 cm off (the estimator going wrong) until
        // 1200; then none (it died) until 2300; then the truth again.
        for tick in 0..2500u64 {
            let com = match tick {
                0..1000 | 2300.. => Some([0.0; 2]),
                1000..1200 => Some([0.1, 0.0]),
                _ => None,
            };
            if let Some(com) = com {
                ls.publish(&estimate, tick, standing_estimate(0, com, feet));
            }
            ls.step(tick);
            while let Some(p) = ls.receive(&mut plans, tick) {
                got.push(p);
            }
        }
        let at = |tick: u64| {
            got.iter()
                .find(|p| p.header.tick == tick)
                .copied()
                .expect("a plan")
        };
        // The wrong estimate fed back while it was young ...
        assert!(at(1200).cp_error[0] > 0.05, "{:?}", at(1200).cp_error);
        assert_ne!(at(1215).estimate_seq, 0, "16 ms old: still used");
        // ... and not once it was too old: the plans say so, and the filtered CP error decays
        // from the plan's own state (a frozen estimate would hold it at 10 cm).
        let stale: Vec<_> = got.iter().filter(|p| p.estimate_seq == 0).collect();
        assert_eq!(stale.first().map(|p| p.header.tick), Some(1220));
        assert_eq!(stale.last().map(|p| p.header.tick), Some(2295));
        assert!(
            at(2295).cp_error[0].abs() < 0.005,
            "{:?}",
            at(2295).cp_error
        );
        assert_eq!(ls.node(&node).plans_without_estimate, stale.len() as u64);
        // With the estimates back, they are used again.
        assert_ne!(at(2300).estimate_seq, 0);
    }
}
