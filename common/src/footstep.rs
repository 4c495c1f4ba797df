//! Footstep planner: from a walk request to reference footholds, the gait timeline and the
//! reference ZMP with single and double support (paper section 3.2, Figure 6 "footstep planner").
//!
//! Footholds are numbered in the order they are stood on. Footholds 0 and 1 are the initial feet
//! (0 is the foot that swings first). Foothold `k >= 2` is placed by the foot of foothold `k - 2`,
//! while foothold `k - 1` supports. The reference ZMP is a piecewise-linear blend of foothold
//! positions: constant on the support foot in single support, moving linearly from the support
//! foot to the new one in double support. The same blend weights form the selection matrix P of
//! eq. 13 (0/1 in single support, fractional in double support).

use serde::Serialize;

use crate::params::{StepLimitParams, WalkingParams};
use crate::plane::FootPose;
use crate::walk::{
    Placed, Start, check_velocity, leading_foot, list_steps, straight_steps, velocity_steps,
};
use crate::{Axis, Side};

/// Largest number of steps one request may ask for.
pub const MAX_STEPS: usize = 2000;

pub use capstep_config::{
    FootholdFrame, FootholdRequest, FootstepList, MAX_LIST_FOOTHOLDS, VelocityCommand, Walk,
    WalkRequest,
};

/// Why a walk request was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// A field is non-finite or out of its range.
    #[error("walk.{field} = {value}: allowed range is {allowed}")]
    OutOfRange {
        /// Field of the request.
        field: &'static str,
        /// Refused value.
        value: f64,
        /// Allowed range.
        allowed: String,
    },
    /// A walk can only continue after a foothold that some step lands on.
    #[error("foothold {foothold} is not a step's landing")]
    NotAStep {
        /// The foothold asked for.
        foothold: usize,
    },
    /// A footstep list that cannot be walked.
    #[error("footstep list: {0}")]
    BadList(String),
}

/// One foothold of the plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Foothold {
    /// Which foot stands here.
    pub side: Side,
    /// Position from the planner \[m\] (x, y).
    pub reference: [f64; 2],
    /// Position once it can no longer change (landed, or swing target frozen) \[m\].
    pub fixed: Option<[f64; 2]>,
    /// Heading of the sole \[rad\]; the MPC moves the position only.
    pub yaw: f64,
    /// The walking speed the step onto it was planned for (forward, leftward [m/s], turning
    /// [rad/s]): where a velocity command that follows starts its ramp.
    pub velocity: [f64; 3],
}

impl Foothold {
    /// The fixed position if there is one, else the reference.
    pub fn position(&self) -> [f64; 2] {
        self.fixed.unwrap_or(self.reference)
    }

    /// [`Foothold::position`] with the heading.
    pub fn pose(&self) -> FootPose {
        FootPose {
            pos: self.position(),
            yaw: self.yaw,
        }
    }

    fn placed(p: &Placed) -> Self {
        Self {
            side: p.side,
            reference: p.pose.pos,
            fixed: None,
            yaw: p.pose.yaw,
            velocity: p.velocity,
        }
    }
}

/// A blend `w f_a + (1 - w) f_b` of two footholds.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Anchor {
    a: usize,
    b: usize,
    w: f64,
}

impl Anchor {
    fn on(j: usize) -> Self {
        Self { a: j, b: j, w: 1.0 }
    }
    fn between(a: usize, b: usize) -> Self {
        Self { a, b, w: 0.5 }
    }
}

/// What the feet do during a segment of the timeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum SegmentKind {
    /// Both feet down, ZMP still.
    Stand,
    /// Both feet down, ZMP moving between them.
    Transfer,
    /// One foot supports while the other swings to foothold `to`.
    Single {
        /// Support foothold.
        support: usize,
        /// Foothold the swing foot leaves.
        from: usize,
        /// Foothold the swing foot lands on.
        to: usize,
    },
}

/// A piece of the timeline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Start \[s\].
    pub t0: f64,
    /// End \[s\] (infinite for the final stand).
    pub t1: f64,
    /// What the feet do.
    pub kind: SegmentKind,
    start: Anchor,
    end: Anchor,
}

/// Blend weights of at most four footholds; they sum to one.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ZmpWeights {
    /// Foothold indices.
    pub idx: [usize; 4],
    /// Weights.
    pub w: [f64; 4],
}

impl ZmpWeights {
    /// Weight of foothold `j` (0 if not involved).
    pub fn of(&self, j: usize) -> f64 {
        (0..4)
            .filter(|&i| self.idx[i] == j)
            .map(|i| self.w[i])
            .sum()
    }

    /// Weighted position along `axis` using `pos` for each foothold.
    pub fn blend(&self, axis: Axis, pos: impl Fn(usize) -> [f64; 2]) -> f64 {
        (0..4)
            .filter(|&i| self.w[i] != 0.0)
            .map(|i| self.w[i] * pos(self.idx[i])[axis.index()])
            .sum()
    }

    /// The weighted heading of the footholds of headings `yaw`, turned from that of the first
    /// foothold with weight (so that it never averages across the +-pi seam) \[rad\].
    pub fn blend_yaw(&self, yaw: impl Fn(usize) -> f64) -> f64 {
        let Some(first) = (0..4).find(|&i| self.w[i] != 0.0) else {
            return 0.0;
        };
        let base = yaw(self.idx[first]);
        let turn: f64 = (0..4)
            .filter(|&i| self.w[i] != 0.0)
            .map(|i| self.w[i] * crate::plane::angle_diff(yaw(self.idx[i]), base))
            .sum();
        if turn == 0.0 {
            base
        } else {
            crate::plane::wrap_angle(base + turn)
        }
    }
}

/// Reference footholds and the gait timeline.
#[derive(Debug, Clone, PartialEq)]
pub struct FootstepPlan {
    footholds: Vec<Foothold>,
    segments: Vec<Segment>,
    /// Touchdown time of each foothold (None for the initial feet).
    touchdown: Vec<Option<f64>>,
}

/// How many steps a velocity command is planned ahead of the step under way: past the MPC's
/// horizon by three more, so that the stop that ends every planned velocity walk lies beyond
/// what the horizon and its terminal capture point see (more than 2 s, e^-7, later).
pub fn velocity_lookahead_steps(params: &WalkingParams) -> usize {
    let horizon = params.mpc.sample_time_s * params.mpc.horizon_steps as f64;
    (horizon / params.timing.step_period_s()).ceil() as usize + 3
}

impl FootstepPlan {
    /// Plans `req` from the feet side by side around the origin, heading along x.
    pub fn new(req: &WalkRequest, params: &WalkingParams) -> Result<Self, PlanError> {
        let half = req.step_width_m / 2.0;
        let stance = [
            FootPose::new(0.0, half, 0.0),
            FootPose::new(0.0, -half, 0.0),
        ];
        Self::from_stance(&Walk::Steps(*req), params, stance)
    }

    /// Plans `walk` from the feet where they stand, `stance` (left then right sole): a walk that
    /// follows another starts from the footholds the first one reached. Each new foothold is
    /// placed from the one before it, as from the origin.
    pub fn from_stance(
        walk: &Walk,
        params: &WalkingParams,
        stance: [FootPose; 2],
    ) -> Result<Self, PlanError> {
        for (side, p) in stance.iter().enumerate() {
            for v in p.pos.iter().chain([&p.yaw]) {
                check(
                    if side == 0 {
                        "stance.left"
                    } else {
                        "stance.right"
                    },
                    *v,
                    -1e6,
                    1e6,
                    "m".into(),
                )?;
            }
        }
        let at = |side: Side| stance[side.index()];
        let (first, start_delay) = match walk {
            Walk::Steps(req) => {
                check_request(req, &params.step_limits)?;
                (req.first_swing, req.start_delay_s)
            }
            Walk::Velocity(cmd) => {
                check_velocity(cmd, params)?;
                (leading_foot(cmd), params.drive.start_delay_s)
            }
            Walk::Footsteps(list) => (
                list.footholds.first().map_or(Side::Left, |f| f.side),
                params.drive.start_delay_s,
            ),
        };
        let start = Start {
            swing: first,
            lift_off: at(first),
            support: at(first.other()),
            velocity: [0.0; 3],
        };
        let placed = match walk {
            Walk::Steps(req) => straight_steps(req, &start, req.steps, params),
            Walk::Velocity(cmd) => velocity_walk(cmd, &start, params),
            Walk::Footsteps(list) => list_steps(list, stance, None, params)?,
        };
        let mut footholds = Vec::with_capacity(placed.len() + 2);
        for side in [first, first.other()] {
            let p = at(side);
            footholds.push(Foothold {
                side,
                reference: p.pos,
                fixed: Some(p.pos),
                yaw: p.yaw,
                velocity: [0.0; 3],
            });
        }
        footholds.extend(placed.iter().map(Foothold::placed));

        let period = params.timing.step_period_s();
        let mut segments = Vec::with_capacity(2 * placed.len() + 3);
        let mut t = 0.0;
        if !placed.is_empty() {
            push_segment(
                &mut segments,
                &mut t,
                SegmentKind::Stand,
                start_delay,
                Anchor::between(0, 1),
                Anchor::between(0, 1),
            );
            // The first and last weight shifts take a whole step period: a 0.1 s shift of the
            // ZMP from between the feet onto one foot would ask for a needlessly hard start.
            push_segment(
                &mut segments,
                &mut t,
                SegmentKind::Transfer,
                period,
                Anchor::between(0, 1),
                Anchor::on(1),
            );
        }
        Ok(Self::with_timeline(footholds, segments, t, 2, params))
    }

    /// This plan with its steps after foothold `k` replaced by `walk`'s: the footholds up to `k`
    /// and the timeline up to `k`'s landing stay, then the new steps go on from `k` and the
    /// foothold before it without a pause (a steps-form request gives at least one: the last
    /// brings the feet side by side; a velocity command ends in a stop beyond its look-ahead). The
    /// gait decides which foot swings, so `first_swing` and `start_delay_s` are not used, and a
    /// footstep list must start with that foot. Footholds keep their numbers and fixed positions.
    /// The new steps start from `from` (the poses of foothold `k - 1` and `k`) if given, else from
    /// those footholds' references.
    ///
    /// # Errors
    /// [`PlanError::OutOfRange`] or [`PlanError::BadList`] for an invalid request,
    /// [`PlanError::NotAStep`] when no step of this plan lands on `k`.
    pub fn continued_after(
        &self,
        k: usize,
        walk: &Walk,
        params: &WalkingParams,
        from: Option<[FootPose; 2]>,
    ) -> Result<Self, PlanError> {
        let i = self
            .segments
            .iter()
            .position(|s| matches!(s.kind, SegmentKind::Single { to, .. } if to == k))
            .ok_or(PlanError::NotAStep { foothold: k })?;
        let (other, support) = (&self.footholds[k - 1], &self.footholds[k]);
        let reference = |f: &Foothold| FootPose {
            pos: f.reference,
            yaw: f.yaw,
        };
        let [lift_off, support_pose] = from.unwrap_or([reference(other), reference(support)]);
        let start = Start {
            swing: other.side,
            lift_off,
            support: support_pose,
            velocity: support.velocity,
        };
        let placed = match walk {
            Walk::Steps(req) => {
                check_request(req, &params.step_limits)?;
                straight_steps(req, &start, req.steps.max(1), params)
            }
            Walk::Velocity(cmd) => {
                check_velocity(cmd, params)?;
                velocity_walk(cmd, &start, params)
            }
            Walk::Footsteps(list) => {
                let mut stance = [support_pose; 2];
                stance[other.side.index()] = lift_off;
                list_steps(list, stance, Some(support.side), params)?
            }
        };
        let mut footholds = self.footholds[..=k].to_vec();
        footholds.extend(placed.iter().map(Foothold::placed));
        let segments = self.segments[..i].to_vec();
        let t = self.segments[i].t0;
        // The step under way keeps its touchdown, retimed or not (shift_touchdown); a
        // difference of rounding from T_SSP is none.
        let shift = self.segments[i].t1 - t - params.timing.single_support_s;
        let shift = if shift > -1e-9 { shift.max(0.0) } else { shift };
        let mut plan = Self::with_timeline(footholds, segments, t, k, params);
        plan.shift_touchdown(k, shift);
        Ok(plan)
    }

    /// Completes a timeline that reaches `t` with the steps onto footholds `from..` (a single
    /// support, then a double support: the last one a whole step period, the ZMP ending between
    /// the feet) and the final stand.
    fn with_timeline(
        footholds: Vec<Foothold>,
        mut segments: Vec<Segment>,
        mut t: f64,
        from: usize,
        params: &WalkingParams,
    ) -> Self {
        let ssp = params.timing.single_support_s;
        let dsp = params.timing.double_support_s;
        let period = ssp + dsp;
        let n = footholds.len();
        for k in from..n {
            push_segment(
                &mut segments,
                &mut t,
                SegmentKind::Single {
                    support: k - 1,
                    from: k - 2,
                    to: k,
                },
                ssp,
                Anchor::on(k - 1),
                Anchor::on(k - 1),
            );
            if k + 1 < n {
                push_segment(
                    &mut segments,
                    &mut t,
                    SegmentKind::Transfer,
                    dsp,
                    Anchor::on(k - 1),
                    Anchor::on(k),
                );
            } else {
                push_segment(
                    &mut segments,
                    &mut t,
                    SegmentKind::Transfer,
                    period,
                    Anchor::on(k - 1),
                    Anchor::between(k - 1, k),
                );
            }
        }
        let fin = Anchor::between(n - 2, n - 1);
        push_segment(
            &mut segments,
            &mut t,
            SegmentKind::Stand,
            f64::INFINITY,
            fin,
            fin,
        );
        // Zero-length segments (no start delay, no double support) are dropped.
        segments.retain(|s| s.t1 > s.t0);
        let mut touchdown = vec![None; footholds.len()];
        for s in &segments {
            if let SegmentKind::Single { to, .. } = s.kind {
                touchdown[to] = Some(s.t1);
            }
        }
        Self {
            footholds,
            segments,
            touchdown,
        }
    }

    /// All footholds, in stepping order.
    pub fn footholds(&self) -> &[Foothold] {
        &self.footholds
    }

    /// Fixes foothold `j` at `pos` (it landed, or its swing target froze).
    pub fn fix(&mut self, j: usize, pos: [f64; 2]) {
        if let Some(f) = self.footholds.get_mut(j) {
            f.fixed = Some(pos);
        }
    }

    /// Moves the reference of every foothold after `j` by `d` \[m\].
    pub fn shift_after(&mut self, j: usize, d: [f64; 2]) {
        for f in self.footholds.iter_mut().skip(j + 1) {
            f.reference[0] += d[0];
            f.reference[1] += d[1];
        }
    }

    /// Lands foothold `j` `dt` \[s\] later (earlier for a negative `dt`): its single support
    /// lasts that much longer and the rest of the timeline moves with it. Returns false, changing
    /// nothing, if `j` is no step of the plan, `dt` is not finite, or the single support would
    /// not last a positive time.
    pub fn shift_touchdown(&mut self, j: usize, dt: f64) -> bool {
        let Some(i) = self
            .segments
            .iter()
            .position(|s| matches!(s.kind, SegmentKind::Single { to, .. } if to == j))
        else {
            return false;
        };
        let seg = self.segments[i];
        if !(dt.is_finite() && seg.t1 + dt > seg.t0) {
            return false;
        }
        self.segments[i].t1 += dt;
        for s in &mut self.segments[i + 1..] {
            s.t0 += dt;
            s.t1 += dt;
        }
        for t in self.touchdown.iter_mut().skip(j).flatten() {
            *t += dt;
        }
        true
    }

    /// When foothold `j` is landed on \[s\] (None for the initial feet, or beyond the plan).
    pub fn touchdown_time(&self, j: usize) -> Option<f64> {
        self.touchdown.get(j).copied().flatten()
    }

    /// Footholds under the robot at `t`: the support foot alone in single support, else the two
    /// most recently landed. Returns the indices and how many of them are valid (1 or 2).
    pub fn stance(&self, t: f64) -> ([usize; 2], usize) {
        if let SegmentKind::Single { support, .. } = self.segments[self.segment_index(t)].kind {
            return ([support, support], 1);
        }
        let last = (2..self.footholds.len())
            .rev()
            .find(|&j| self.touchdown[j].is_some_and(|t1| t1 <= t))
            .unwrap_or(1);
        ([last - 1, last], 2)
    }

    /// First foothold not yet landed on at `t` (the number of footholds when all are).
    pub fn next_touchdown(&self, t: f64) -> usize {
        (2..self.footholds.len())
            .find(|&j| self.touchdown[j].is_some_and(|t1| t1 > t))
            .unwrap_or(self.footholds.len())
    }

    /// The timeline.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// Time at which the walk is over and the robot stands \[s\].
    pub fn end_time(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.t0)
    }

    /// Index of the segment containing `t` (times before 0 map to the first).
    pub fn segment_index(&self, t: f64) -> usize {
        self.segments
            .partition_point(|s| s.t1 <= t)
            .min(self.segments.len() - 1)
    }

    /// Blend weights of the reference ZMP at time `t`: the selection of eq. 13.
    pub fn weights_at(&self, t: f64) -> ZmpWeights {
        self.weights_in(self.segment_index(t), t)
    }

    fn weights_in(&self, i: usize, t: f64) -> ZmpWeights {
        let s = &self.segments[i];
        let r = if s.t1.is_finite() && s.t1 > s.t0 {
            ((t - s.t0) / (s.t1 - s.t0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (a, b) = (s.start, s.end);
        ZmpWeights {
            idx: [a.a, a.b, b.a, b.b],
            w: [
                (1.0 - r) * a.w,
                (1.0 - r) * (1.0 - a.w),
                r * b.w,
                r * (1.0 - b.w),
            ],
        }
    }

    /// Reference ZMP at `t` along `axis`, with fixed footholds where they are and the others at
    /// their reference.
    pub fn zmp_ref(&self, t: f64, axis: Axis) -> f64 {
        self.weights_at(t)
            .blend(axis, |j| self.footholds[j].position())
    }

    /// Reference capture point at `t`: the bounded solution of `xid = omega (xi - z_ref)`
    /// (eq. 17) for the piecewise-linear reference ZMP, found backwards from the final stand
    /// where xi = z. It is the xi_ref of the capture-point control law (eq. 18-19).
    pub fn cp_ref(&self, t: f64, axis: Axis, omega: f64) -> f64 {
        self.cp_ref_with(t, omega, |j| self.footholds[j].position()[axis.index()])
    }

    /// How the reference capture point at `t` moves with foothold `j`: `d xi_ref(t) / d F_j`.
    /// Eq. 17 is linear in the reference ZMP, itself a blend of the footholds with weights that
    /// sum to one, so this is the reference capture point of a plan with foothold `j` at 1 and
    /// every other at 0.
    pub fn cp_ref_sensitivity(&self, t: f64, j: usize, omega: f64) -> f64 {
        self.cp_ref_with(t, omega, |k| if k == j { 1.0 } else { 0.0 })
    }

    /// Eq. 17's bounded solution with foothold positions `pos` along one axis. A segment that
    /// starts `CP_HORIZON_OMEGA / omega` after `t` weighs less than e^-37 (below the precision of
    /// a double) in it, so the walk back starts there, where `xi ~ z`: the cost is bounded by
    /// that window, not by the length of the walk.
    fn cp_ref_with(&self, t: f64, omega: f64, pos: impl Fn(usize) -> f64) -> f64 {
        let z_at = |i: usize, t: f64| {
            let w = self.weights_in(i, t);
            (0..4)
                .filter(|&k| w.w[k] != 0.0)
                .map(|k| w.w[k] * pos(w.idx[k]))
                .sum::<f64>()
        };
        let cur = self.segment_index(t);
        let horizon = t + CP_HORIZON_OMEGA / omega;
        let last = self
            .segments
            .partition_point(|s| s.t0 <= horizon)
            .min(self.segments.len() - 1)
            .max(cur);
        // xi at the end of segment i, walking back from the final stand (or the window's end).
        let mut xi_end = z_at(last, self.segments[last].t0);
        for i in (cur..last).rev() {
            let s = &self.segments[i];
            let (z0, z1) = (z_at(i, s.t0), z_at(i, s.t1));
            let slope = (z1 - z0) / (s.t1 - s.t0);
            if i == cur {
                let z = z_at(i, t);
                return z
                    + slope / omega
                    + (xi_end - z1 - slope / omega) * (omega * (t - s.t1)).exp();
            }
            xi_end =
                z0 + slope / omega + (xi_end - z1 - slope / omega) * (-omega * (s.t1 - s.t0)).exp();
        }
        // In the final stand.
        z_at(last, t)
    }
}

/// omega times the look-ahead of [`FootstepPlan::cp_ref`]: e^-37 < 1e-16.
const CP_HORIZON_OMEGA: f64 = 37.0;

fn check_request(req: &WalkRequest, limits: &StepLimitParams) -> Result<(), PlanError> {
    check(
        "steps",
        req.steps as f64,
        0.0,
        MAX_STEPS as f64,
        "steps".into(),
    )?;
    check(
        "step_width_m",
        req.step_width_m,
        limits.lateral_min_m,
        limits.lateral_max_m,
        "m (step_limits.lateral_min_m..lateral_max_m)".into(),
    )?;
    check(
        "step_length_m",
        req.step_length_m,
        limits.sagittal_min_m,
        limits.sagittal_max_m,
        "m (step_limits.sagittal_min_m..sagittal_max_m)".into(),
    )?;
    check("start_delay_s", req.start_delay_s, 0.0, 3600.0, "s".into())?;
    Ok(())
}

/// A velocity walk from `start`: the look-ahead's steps at the command, then the stop (the
/// stop alone for a zero command).
fn velocity_walk(
    cmd: &capstep_config::VelocityCommand,
    start: &Start,
    params: &WalkingParams,
) -> Vec<Placed> {
    let count = if cmd.is_stop() {
        0
    } else {
        velocity_lookahead_steps(params)
    };
    velocity_steps(cmd, start, count, true, params)
}

fn push_segment(
    segments: &mut Vec<Segment>,
    t: &mut f64,
    kind: SegmentKind,
    dur: f64,
    start: Anchor,
    end: Anchor,
) {
    segments.push(Segment {
        t0: *t,
        t1: *t + dur,
        kind,
        start,
        end,
    });
    *t += dur;
}

/// `value` of request field `field` within `[lo, hi]` (in `unit`), or the error that names it.
pub(crate) fn check(
    field: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    unit: String,
) -> Result<(), PlanError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(PlanError::OutOfRange {
            field,
            value,
            allowed: format!("[{lo}, {hi}] {unit}"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::WalkingParams;
    use approx::assert_relative_eq;

    fn request(steps: usize, length: f64) -> WalkRequest {
        WalkRequest {
            steps,
            step_length_m: length,
            step_width_m: 0.22,
            first_swing: Side::Left,
            start_delay_s: 0.5,
        }
    }

    fn plan(steps: usize, length: f64) -> FootstepPlan {
        let p = WalkingParams::paper();
        FootstepPlan::new(&request(steps, length), &p).expect("plan")
    }

    #[test]
    fn a_walk_continued_after_a_step_keeps_everything_up_to_it_and_goes_on_without_a_pause() {
        let p = WalkingParams::paper();
        let walk = plan(10, 0.1);
        let stop = request(2, 0.0);
        let k = 4;
        let c = walk
            .continued_after(k, &Walk::Steps(stop), &p, None)
            .expect("continued");
        // Footholds up to k, and the timeline up to k's landing, are the original ones.
        assert_eq!(&c.footholds()[..=k], &walk.footholds()[..=k]);
        let landed = walk.touchdown_time(k).expect("k is a step");
        let kept = walk.segments().iter().filter(|s| s.t1 <= landed).count();
        assert_eq!(&c.segments()[..kept], &walk.segments()[..kept]);
        assert_eq!(c.touchdown_time(k), Some(landed));
        // Two new steps, alternating feet, in place from k: the second beside the first.
        assert_eq!(c.footholds().len(), k + 3);
        let f = c.footholds();
        for j in k + 1..f.len() {
            assert_eq!(f[j].side, f[j - 2].side);
            assert_relative_eq!(f[j].reference[0], f[k].reference[0]);
            assert_relative_eq!((f[j].reference[1] - f[j - 1].reference[1]).abs(), 0.22);
        }
        // The next single support follows k's double support at once.
        let step = p.timing.single_support_s + p.timing.double_support_s;
        assert_relative_eq!(c.touchdown_time(k + 1).expect("step"), landed + step);
        assert_relative_eq!(c.touchdown_time(k + 2).expect("step"), landed + 2.0 * step);
        assert_relative_eq!(c.end_time(), landed + 3.0 * step);
        // Up to the next landing the reference ZMP is the original one (onto k, then on it),
        // and so continuous where the new steps begin; then it stays in place.
        for t in [
            landed - 0.01,
            landed,
            landed + 0.05,
            landed + 0.1,
            landed + 0.5,
        ] {
            assert_relative_eq!(
                c.zmp_ref(t, Axis::X),
                walk.zmp_ref(t, Axis::X),
                epsilon = 1e-9
            );
        }
        assert_relative_eq!(c.zmp_ref(landed + 1.5, Axis::X), f[k].reference[0]);
        assert!(walk.zmp_ref(landed + 1.5, Axis::X) > f[k].reference[0] + 0.05);
    }

    #[test]
    fn a_walk_continues_only_after_a_step_and_only_with_a_valid_request() {
        let p = WalkingParams::paper();
        let walk = plan(4, 0.1);
        for k in [0, 1, 6, 60] {
            let e = walk
                .continued_after(k, &Walk::Steps(request(2, 0.0)), &p, None)
                .expect_err("not a step");
            assert_eq!(e, PlanError::NotAStep { foothold: k });
        }
        let e = walk
            .continued_after(3, &Walk::Steps(request(2, 0.9)), &p, None)
            .expect_err("too long");
        assert!(e.to_string().contains("walk.step_length_m"), "{e}");
        // A request of no steps still closes the walk with one step beside the last.
        let c = walk
            .continued_after(3, &Walk::Steps(request(0, 0.0)), &p, None)
            .expect("continued");
        assert_eq!(c.footholds().len(), 5);
        assert_relative_eq!(c.footholds()[4].reference[0], c.footholds()[3].reference[0]);
    }

    #[test]
    fn a_plan_from_a_stance_is_the_plan_from_the_origin_moved_there() {
        let p = WalkingParams::paper();
        let req = WalkRequest {
            first_swing: Side::Right,
            ..request(5, 0.15)
        };
        let origin = FootstepPlan::new(&req, &p).expect("plan");
        let d = [1.2, -0.4];
        let stance = [
            FootPose::new(1.2, -0.29, 0.0),
            FootPose::new(1.2, -0.51, 0.0),
        ];
        let moved = FootstepPlan::from_stance(&Walk::Steps(req), &p, stance).expect("plan");
        assert_eq!(moved.segments(), origin.segments());
        for (a, b) in origin.footholds().iter().zip(moved.footholds()) {
            assert_eq!(a.side, b.side);
            for k in 0..2 {
                assert_relative_eq!(b.reference[k], a.reference[k] + d[k], epsilon = 1e-12);
            }
        }
        let bad = [
            FootPose::new(f64::NAN, 0.0, 0.0),
            FootPose::new(0.0, 0.0, 0.0),
        ];
        assert!(FootstepPlan::from_stance(&Walk::Steps(req), &p, bad).is_err());
    }

    #[test]
    fn footholds_alternate_and_advance() {
        let pl = plan(4, 0.2);
        let f = pl.footholds();
        assert_eq!(f.len(), 6);
        for k in 2..6 {
            assert_eq!(f[k].side, f[k - 2].side);
            assert_ne!(f[k].side, f[k - 1].side);
            let dy = f[k].reference[1] - f[k - 1].reference[1];
            assert_relative_eq!(dy, f[k].side.lateral_sign() * 0.22, epsilon = 1e-12);
        }
        assert_relative_eq!(f[4].reference[0], 0.6, epsilon = 1e-12);
        // The last step closes the feet.
        assert_relative_eq!(f[5].reference[0], f[4].reference[0], epsilon = 1e-12);
    }

    #[test]
    fn zmp_ref_is_continuous_and_on_the_support_foot_in_single_support() {
        let pl = plan(3, 0.1);
        let mut prev = pl.zmp_ref(0.0, Axis::Y);
        let mut t = 0.0;
        while t < pl.end_time() + 1.0 {
            let z = pl.zmp_ref(t, Axis::Y);
            assert!((z - prev).abs() < 0.22 * 0.001 / 0.1 + 1e-9, "jump at {t}");
            prev = z;
            if let SegmentKind::Single { support, .. } = pl.segments()[pl.segment_index(t)].kind {
                assert_relative_eq!(z, pl.footholds()[support].position()[1], epsilon = 1e-12);
            }
            t += 0.001;
        }
        let w = pl.weights_at(1.0);
        assert_relative_eq!(w.w.iter().sum::<f64>(), 1.0, epsilon = 1e-12);
    }

    #[test]
    fn cp_ref_of_a_long_walk_looks_ahead_a_bounded_window_and_is_linear_in_the_footholds() {
        let omega = (9.81f64 / 0.77).sqrt();
        // 400 steps: the walk back from the final stand would take 800 segments per call.
        let long = plan(400, 0.15);
        let short = plan(20, 0.15);
        for t in [0.3, 1.234, 5.0, 9.9] {
            for axis in [Axis::X, Axis::Y] {
                // The first 20 steps are the same in both; what lies beyond weighs nothing.
                let (a, b) = (long.cp_ref(t, axis, omega), short.cp_ref(t, axis, omega));
                assert!((a - b).abs() < 1e-12, "{t} {axis:?}: {a} vs {b}");
            }
        }
        // The sensitivity to a foothold is the finite difference of moving it.
        let mut moved = short.clone();
        let j = 5;
        let t = short.touchdown_time(4).expect("step 4") + 0.05;
        let base = short.cp_ref(t, Axis::X, omega);
        let p = short.footholds()[j].reference;
        moved.fix(j, [p[0] + 0.1, p[1]]);
        let d = (moved.cp_ref(t, Axis::X, omega) - base) / 0.1;
        let s = short.cp_ref_sensitivity(t, j, omega);
        assert!(s > 0.01 && s < 1.0, "{s}");
        assert_relative_eq!(d, s, epsilon = 1e-9);
        // Weights of every foothold sum to one (a plan moved as a whole moves its CP with it).
        let total: f64 = (0..short.footholds().len())
            .map(|k| short.cp_ref_sensitivity(t, k, omega))
            .sum();
        assert_relative_eq!(total, 1.0, epsilon = 1e-12);
    }

    #[test]
    fn cp_ref_obeys_the_cp_dynamics() {
        let pl = plan(5, 0.15);
        let omega = (9.81f64 / 0.77).sqrt();
        for axis in [Axis::X, Axis::Y] {
            let mut t = 0.01;
            while t < pl.end_time() + 0.5 {
                let dt = 1e-5;
                let d =
                    (pl.cp_ref(t + dt, axis, omega) - pl.cp_ref(t - dt, axis, omega)) / (2.0 * dt);
                let rhs = omega * (pl.cp_ref(t, axis, omega) - pl.zmp_ref(t, axis));
                // Away from the kinks of z_ref the central difference is exact to O(dt^2).
                let near_kink = pl.segments().iter().any(|s| (s.t0 - t).abs() < 2.0 * dt);
                if !near_kink {
                    assert!((d - rhs).abs() < 1e-5, "axis {axis:?} t {t}: {d} vs {rhs}");
                }
                t += 0.0137;
            }
            // At rest in the end.
            let end = pl.end_time() + 10.0;
            assert_relative_eq!(
                pl.cp_ref(end, axis, omega),
                pl.zmp_ref(end, axis),
                epsilon = 1e-12
            );
        }
    }

    #[test]
    fn bad_requests_name_the_field() {
        let p = WalkingParams::paper();
        let mut req = WalkRequest {
            steps: 2,
            step_length_m: 0.0,
            step_width_m: 0.1,
            first_swing: Side::Right,
            start_delay_s: 0.0,
        };
        let e = FootstepPlan::new(&req, &p).expect_err("too narrow");
        assert!(e.to_string().contains("walk.step_width_m"), "{e}");
        req.step_width_m = 0.2;
        req.step_length_m = f64::NAN;
        let e = FootstepPlan::new(&req, &p).expect_err("nan");
        assert!(e.to_string().contains("walk.step_length_m"), "{e}");
    }

    #[test]
    fn a_retimed_touchdown_moves_the_rest_of_the_walk_with_it() {
        let mut p = plan(4, 0.2);
        let before = p.clone();
        let t2 = p.touchdown_time(2).expect("step");
        assert!(p.shift_touchdown(3, 0.05));
        assert_eq!(
            p.touchdown_time(2),
            Some(t2),
            "an earlier step keeps its time"
        );
        for j in 3..p.footholds().len() {
            let (a, b) = (p.touchdown_time(j), before.touchdown_time(j));
            assert_relative_eq!(a.expect("step"), b.expect("step") + 0.05, epsilon = 1e-12);
        }
        assert_relative_eq!(p.end_time(), before.end_time() + 0.05, epsilon = 1e-12);
        // The support before the touchdown lasts longer; what follows is shifted, not changed.
        let t3 = p.touchdown_time(3).expect("step");
        assert_eq!(p.stance(t3 - 0.01).1, 1, "still in single support");
        let later = t3 + 0.3;
        assert_relative_eq!(
            p.zmp_ref(later, Axis::X),
            before.zmp_ref(later - 0.05, Axis::X),
            epsilon = 1e-12
        );
        // A walk continued after the delayed step keeps its touchdown.
        let w = WalkingParams::paper();
        let go_on = p
            .continued_after(3, &Walk::Steps(request(2, 0.1)), &w, None)
            .expect("continued");
        assert_eq!(go_on.touchdown_time(3), Some(t3));
        assert!(!p.shift_touchdown(0, 0.05), "an initial foot is no step");
        assert!(!p.shift_touchdown(3, f64::NAN));
        let ssp = w.timing.single_support_s + 0.05;
        assert!(
            !p.shift_touchdown(3, -ssp - 0.01),
            "a single support of less than no time"
        );
        assert_eq!(p.touchdown_time(3), Some(t3));
        // Earlier: the walk after it comes sooner by as much, and a continued walk keeps it.
        assert!(p.shift_touchdown(3, -0.3));
        assert_relative_eq!(
            p.touchdown_time(3).expect("step"),
            t3 - 0.3,
            epsilon = 1e-12
        );
        assert_relative_eq!(p.end_time(), before.end_time() - 0.25, epsilon = 1e-12);
        let go_on = p
            .continued_after(3, &Walk::Steps(request(2, 0.1)), &w, None)
            .expect("continued");
        assert_relative_eq!(
            go_on.touchdown_time(3).expect("step"),
            t3 - 0.3,
            epsilon = 1e-12
        );
    }

    #[test]
    fn zero_steps_is_standing() {
        let pl = plan(0, 0.0);
        assert_eq!(pl.segments().len(), 1);
        assert_eq!(pl.segments()[0].kind, SegmentKind::Stand);
        assert_relative_eq!(pl.zmp_ref(3.0, Axis::Y), 0.0, epsilon = 1e-12);
    }
}
