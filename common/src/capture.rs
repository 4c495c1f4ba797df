//! Capturability of the LIPM with the gait's step timing (fixed, or within the limits of the
//! timing adaptation, `timing.adaptation`): whether some sequence of allowed
//! footholds can still bring the capture point to rest. It defines "fell" for plants that cannot
//! physically fall (the ideal LIPM of the offline loop).
//!
//! Per axis, with the ZMP anywhere on the current sole (not only in the MPC's small region):
//! while the CP lies outside the support interval it diverges from the nearest edge `z` as
//! `xi(t) = z + (xi_0 - z) e^(omega t)` (eq. 17); at touchdown the new foot goes as close to the CP as
//! the step limits allow, and the hull of both soles supports until the next lift-off. The CP is
//! captured when it lies within the support. Placing the foot as close
//! as possible to the CP and pushing from the nearest edge is optimal for this one-dimensional
//! problem, so a greedy roll-out over the next steps decides it.

use crate::Axis;
use crate::footstep::{FootstepPlan, SegmentKind};
use crate::params::WalkingParams;
use crate::plane::{rotate, unrotate};
use crate::swing::SwingTrajectory;

/// Steps looked ahead by [`capturable`] and [`impulse_bound`].
pub const LOOKAHEAD_STEPS: usize = 4;

/// The situation of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisSituation {
    /// Capture point \[m\].
    pub cp: f64,
    /// Current support interval (hull of the soles on the ground) \[m\].
    pub support: (f64, f64),
    /// Half size of a sole along this axis \[m\].
    pub sole_half: f64,
    /// Time until the next touchdown \[s\], if a step is still planned.
    pub time_to_touchdown: Option<f64>,
    /// Steps still planned.
    pub steps_left: usize,
    /// Step period for the steps after the next \[s\].
    pub step_period: f64,
    /// Position of the foothold the next step is measured from \[m\].
    pub predecessor: f64,
}

/// Whether the CP can be brought into a sole. `reach(k, prev)` gives the interval of allowed
/// positions of the k-th future foothold when its predecessor stands at `prev`.
pub fn capturable(s: &AxisSituation, omega: f64, reach: impl Fn(usize, f64) -> (f64, f64)) -> bool {
    if !s.cp.is_finite() {
        return false;
    }
    let (mut a, mut b) = s.support;
    let mut xi = s.cp;
    let mut tau = s.time_to_touchdown;
    let mut prev = s.predecessor;
    for k in 0..=s.steps_left.min(LOOKAHEAD_STEPS) {
        if xi >= a && xi <= b {
            return true;
        }
        if k == s.steps_left {
            return false;
        }
        let Some(t) = tau else {
            return false;
        };
        let z = xi.clamp(a, b);
        xi = z + (xi - z) * (omega * t).exp();
        let (lo, hi) = reach(k, prev);
        let c = xi.clamp(lo.min(hi), lo.max(hi));
        // After touchdown both feet are down: the hull of the new sole and its predecessor's.
        a = (c - s.sole_half).min(prev - s.sole_half);
        b = (c + s.sole_half).max(prev + s.sole_half);
        prev = c;
        tau = Some(s.step_period);
    }
    // Still outside after the look-ahead: diverging faster than the steps can follow.
    xi >= a && xi <= b
}

/// One axis of the LIPM at a push's start, for [`captures_pushed`]: where the capture point and
/// the feet are, the gait's timing from there, and the push.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PushedAxis {
    /// Capture point at the push's start \[m\].
    pub cp: f64,
    /// Support interval at the push's start (hull of the soles on the ground) \[m\].
    pub support: (f64, f64),
    /// In double support: when the other foot lifts off and the stance sole alone supports \[s
    /// from the push's start\].
    pub lift_off_s: Option<f64>,
    /// The stance foot, which the next step is measured from \[m\].
    pub stance: f64,
    /// Half size of a sole along this axis \[m\].
    pub sole_half: f64,
    /// Until the next touchdown \[s\].
    pub touchdown_s: f64,
    /// Single support of the steps after it \[s\].
    pub single_support_s: f64,
    /// Double support after each touchdown \[s\].
    pub double_support_s: f64,
    /// The push's force over the mass and omega^2, f / (m omega^2): how far it moves the point
    /// the capture point diverges from while it lasts \[m\] (signed along the axis).
    pub push_shift_m: f64,
    /// How long the push lasts from now \[s\].
    pub push_s: f64,
}

/// Foot positions tried at a touchdown while the push still acts: where it is best to land is
/// then not where the capture point is.
pub const PLACEMENTS: usize = 9;

/// Whether some sequence of `steps` steps within `reach` (as in [`capturable`]) and some ZMP on
/// the support captures the capture point of `a` after its push.
///
/// Per axis the LIPM's capture point obeys `xid = omega (xi - p) + f / (m omega)` (eq. 17 with
/// the push's force f), that is `xid = omega (xi - (p - s))` with `s` the push's shift: with the
/// ZMP `p` anywhere on the support `[lo, hi]`, the pivot `p - s` lies in `[lo - s, hi - s]`. The
/// ZMP drives the capture point onto the support it must be on when the push is over (the
/// stance sole before the other foot lifts off), the pivot at the far end of its range, then
/// keeps it there (the pivot on it, where the range allows); where no pivot moves it that way,
/// the nearest end lets it diverge the slowest, as `q + (xi - q) e^(omega t)`. The capture point is captured once it lies on the support with
/// no push acting. At each touchdown the foot lands as close to the capture point as the step
/// limits allow, which is best once the push is over; while it still acts,
/// [`PLACEMENTS`] positions over the reach are tried.
pub fn captures_pushed(
    a: &PushedAxis,
    omega: f64,
    steps: usize,
    reach: &impl Fn(usize, f64) -> (f64, f64),
) -> bool {
    if !(a.cp.is_finite() && a.push_shift_m.is_finite()) {
        return false;
    }
    let start = Rollout {
        xi: a.cp,
        t: 0.0,
        support: a.support,
        until: a.lift_off_s.unwrap_or(a.touchdown_s),
        next: match a.lift_off_s {
            Some(_) => Next::LiftOff {
                stance: a.stance,
                touchdown: a.touchdown_s,
                k: 0,
            },
            None => Next::Touchdown {
                k: 0,
                prev: a.stance,
            },
        },
    };
    start.captures(a, omega, steps, reach)
}

/// What changes the support next in a [`Rollout`].
#[derive(Debug, Clone, Copy)]
enum Next {
    /// The other foot lifts off: the sole at `stance` alone supports until `touchdown`, where
    /// step `k` lands.
    LiftOff {
        stance: f64,
        touchdown: f64,
        k: usize,
    },
    /// Step `k` lands, measured from the foot at `prev`.
    Touchdown { k: usize, prev: f64 },
}

/// The capture point on its support from time `t` (from the push's start) until the support
/// changes at `until`.
#[derive(Debug, Clone, Copy)]
struct Rollout {
    xi: f64,
    t: f64,
    support: (f64, f64),
    until: f64,
    next: Next,
}

impl Rollout {
    /// Whether the capture point is captured from here: one stretch until the push ends or the
    /// support changes, then on ([`Rollout::after`]).
    fn captures(
        mut self,
        a: &PushedAxis,
        omega: f64,
        steps: usize,
        reach: &impl Fn(usize, f64) -> (f64, f64),
    ) -> bool {
        let h = a.sole_half;
        let pushed = self.t < a.push_s;
        let (lo, hi) = self.support;
        if !pushed && self.xi >= lo && self.xi <= hi {
            return true;
        }
        let end = if pushed {
            self.until.min(a.push_s)
        } else {
            self.until
        };
        if !end.is_finite() {
            // Outside the support with no step left: it diverges for ever.
            return false;
        }
        let s = if pushed { a.push_shift_m } else { 0.0 };
        let dt = end - self.t;
        let pivots = (lo - s, hi - s);
        match self.next {
            // Before a lift-off the support shrinks: the capture point is driven onto the stance
            // sole.
            Next::LiftOff { stance, .. } => {
                self.xi = towards(self.xi, pivots, (stance - h, stance + h), omega, dt);
            }
            // Before a touchdown the support grows where the foot lands: either the capture point
            // is kept where it is, as close as the pivots allow, or, pushed off the support,
            // driven back onto it; both are tried.
            Next::Touchdown { .. } => {
                let kept = towards(self.xi, pivots, (self.xi, self.xi), omega, dt);
                let driven = towards(self.xi, pivots, (lo, hi), omega, dt);
                let other = Rollout { xi: driven, ..self };
                if driven != kept && other.after(end, a, omega, steps, reach) {
                    return true;
                }
                self.xi = kept;
            }
        }
        self.after(end, a, omega, steps, reach)
    }

    /// At `end`, where the push ended or the support changes: on from there.
    fn after(
        mut self,
        end: f64,
        a: &PushedAxis,
        omega: f64,
        steps: usize,
        reach: &impl Fn(usize, f64) -> (f64, f64),
    ) -> bool {
        let h = a.sole_half;
        self.t = end;
        if end < self.until {
            // The push ended; the support stays.
            return self.captures(a, omega, steps, reach);
        }
        match self.next {
            Next::LiftOff {
                stance,
                touchdown,
                k,
            } => {
                self.support = (stance - h, stance + h);
                self.until = touchdown;
                self.next = Next::Touchdown { k, prev: stance };
                self.captures(a, omega, steps, reach)
            }
            Next::Touchdown { k, .. } if k >= steps => {
                self.until = f64::INFINITY;
                self.captures(a, omega, steps, reach)
            }
            Next::Touchdown { k, prev } => {
                let (r0, r1) = reach(k, prev);
                if !(r0.is_finite() && r1.is_finite()) {
                    return false;
                }
                let (r0, r1) = (r0.min(r1), r0.max(r1));
                let land = |c: f64| Rollout {
                    support: ((c - h).min(prev - h), (c + h).max(prev + h)),
                    until: self.t + a.double_support_s,
                    next: Next::LiftOff {
                        stance: c,
                        touchdown: self.t + a.double_support_s + a.single_support_s,
                        k: k + 1,
                    },
                    ..self
                };
                let at_cp = self.xi.clamp(r0, r1);
                if self.t >= a.push_s {
                    return land(at_cp).captures(a, omega, steps, reach);
                }
                (0..PLACEMENTS)
                    .map(|i| r0 + (r1 - r0) * i as f64 / (PLACEMENTS - 1) as f64)
                    .chain([at_cp])
                    .any(|c| land(c).captures(a, omega, steps, reach))
            }
        }
    }
}

/// The capture point `xi` after `dt` with the pivot anywhere in `pivots`, driven towards
/// `target` as fast as it can be (the pivot at the far end of the range) until it reaches it,
/// then kept as close to it as the pivots allow.
fn towards(xi: f64, pivots: (f64, f64), target: (f64, f64), omega: f64, dt: f64) -> f64 {
    let (lo, hi) = pivots;
    let goal = xi.clamp(target.0, target.1);
    let diverge = |from: f64, pivot: f64, t: f64| pivot + (from - pivot) * (omega * t).exp();
    if goal == xi {
        let pivot = xi.clamp(lo, hi);
        return diverge(xi, pivot, dt);
    }
    // Moving up needs the pivot below the capture point, moving down above it.
    let pivot = if goal > xi { lo } else { hi };
    if (goal > xi) != (xi > pivot) {
        // Even the best pivot lets it move away from the target: as slowly as it can.
        return diverge(xi, pivot, dt);
    }
    // It reaches the target's edge after ln((goal - pivot) / (xi - pivot)) / omega.
    let reach_t = ((goal - pivot) / (xi - pivot)).ln() / omega;
    if reach_t >= dt {
        return diverge(xi, pivot, dt);
    }
    let held = goal.clamp(lo, hi);
    diverge(goal, held, dt - reach_t)
}

/// The largest `x` in `[0, max]` for which `holds(x)` (assumed to hold below some value and not
/// above it), to within `resolution`; 0 if it holds nowhere above 0.
pub fn largest_holding(max: f64, resolution: f64, holds: impl Fn(f64) -> bool) -> f64 {
    if !(max > 0.0 && max.is_finite()) || holds(max) {
        return max.max(0.0);
    }
    let (mut lo, mut hi) = (0.0, max);
    // At most 64 halvings: a resolution of 0, or finer than a double resolves, ends there.
    for _ in 0..64 {
        if hi - lo <= resolution {
            break;
        }
        let mid = 0.5 * (lo + hi);
        if holds(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// A push for [`impulse_bound`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PushAt {
    /// Its start \[s\] on the plan's timeline.
    pub start_s: f64,
    /// How long it lasts \[s\].
    pub duration_s: f64,
    /// Its horizontal direction (x, y), a unit vector.
    pub direction: [f64; 2],
}

/// The capturability bound: the largest impulse \[N s\] (up to `max_ns`, to `resolution_ns`)
/// of `push` at the centre of mass, from which the LIPM of `params` walking `plan` undisturbed
/// until the push can still be captured by [`LOOKAHEAD_STEPS`] steps within the step limits and
/// the plan's timing ([`captures_pushed`] on each axis of the stance foot's frame; the capture
/// point at the push's start is the plan's reference, eq. 17). The step under way lands within
/// what its swing can still reach ([`SwingTrajectory::reachable`], with the swing's
/// acceleration limit and its frozen target), the later ones anywhere within the step limits.
/// With `timing.adaptation` the largest over the timings it allows: the step under way (its
/// swing retimed, [`SwingTrajectory::retime`], unless frozen) or the next one after a double
/// support, and the steps after it, each landing after a single support from
/// `timing.single_support_min_s` to T_SSP on the pattern generator's grid
/// ([`crate::timing::GRID_TICKS`]).
pub fn impulse_bound(
    plan: &FootstepPlan,
    params: &WalkingParams,
    push: &PushAt,
    max_ns: f64,
    resolution_ns: f64,
) -> f64 {
    let t = push.start_s;
    let axes = [Axis::X, Axis::Y].map(|axis| pushed_axis(plan, params, push, axis));
    let swinging = swing_under_way(plan, params, t);
    let fixed = bound_with(plan, params, push, &axes, swinging, max_ns, resolution_ns);
    let p = params.timing;
    if !p.adaptation {
        return fixed;
    }
    // The adaptation's limits: the step under way (unless its target froze) and every later one
    // may land after any single support from the shortest to T_SSP, on the pattern generator's
    // grid of four ticks.
    let mut durations: Vec<f64> = crate::timing::touchdowns(&p, 0.0)
        .filter(|&d| d < p.single_support_s - 1e-9)
        .collect();
    durations.push(p.single_support_s);
    let earliest = t + params.swing.freeze_s + p.control_period_s;
    let segment = plan.segments()[plan.segment_index(t)];
    let mut firsts = vec![(axes[0].touchdown_s, swinging)];
    for &d in &durations {
        match (axes[0].lift_off_s, swinging) {
            (Some(lift_off), _) => firsts.push((lift_off + d, None)),
            (None, Some(mut sw)) => {
                let t1 = segment.t0 + d;
                if t1 >= earliest - 1e-9 && (t1 == sw.end_time() || sw.retime(t, t1)) {
                    firsts.push((t1 - t, Some(sw)));
                }
            }
            (None, None) => {}
        }
    }
    let mut best = fixed;
    for &(touchdown_s, swing) in &firsts {
        for &single_support_s in &durations {
            let timed = axes.map(|a| PushedAxis {
                touchdown_s,
                single_support_s,
                ..a
            });
            let b = bound_with(plan, params, push, &timed, swing, max_ns, resolution_ns);
            best = best.max(b);
        }
    }
    best
}

/// [`impulse_bound`] for the axes `axes` (x, y of the stance foot's frame) and the swing under
/// way `swinging`, as timed.
fn bound_with(
    plan: &FootstepPlan,
    params: &WalkingParams,
    push: &PushAt,
    axes: &[PushedAxis; 2],
    swinging: Option<SwingTrajectory>,
    max_ns: f64,
    resolution_ns: f64,
) -> f64 {
    let t = push.start_s;
    let omega = params.model.omega();
    let lim = params.step_limits;
    let footholds = plan.footholds();
    let next = plan.next_touchdown(t);
    let yaw = footholds[stance_foot(plan, t)].pose().yaw;
    let swing_reach = |axis: Axis| {
        let dir = rotate(
            yaw,
            if axis == Axis::X {
                [1.0, 0.0]
            } else {
                [0.0, 1.0]
            },
        );
        swinging
            .as_ref()
            .map(|s| s.reachable(t, dir, params.swing.max_acceleration_mps2))
    };
    let first = [swing_reach(Axis::X), swing_reach(Axis::Y)];
    // The k-th step from now is taken by the foot of the foothold two before it; beyond the
    // plan the feet go on alternating.
    let lateral_sign = |k: usize| {
        let j = next + k;
        match footholds.get(j) {
            Some(f) => f.side.lateral_sign(),
            None => {
                let last = footholds.len() - 1;
                let s = footholds[last].side.lateral_sign();
                if (j - last).is_multiple_of(2) { s } else { -s }
            }
        }
    };
    let within = |k: usize, (lo, hi): (f64, f64), a: usize| match (k, first[a]) {
        // Where the step limits and the swing's reach meet; the swing's reach if they do not.
        (0, Some((s0, s1))) if lo.max(s0) <= hi.min(s1) => (lo.max(s0), hi.min(s1)),
        (0, Some(swing)) => swing,
        _ => (lo, hi),
    };
    let reach_x =
        |k: usize, prev: f64| within(k, (prev + lim.sagittal_min_m, prev + lim.sagittal_max_m), 0);
    let reach_y = |k: usize, prev: f64| {
        let sign = lateral_sign(k);
        let (a, b) = (
            prev + sign * lim.lateral_min_m,
            prev + sign * lim.lateral_max_m,
        );
        within(k, (a.min(b), a.max(b)), 1)
    };
    let direction = unrotate(yaw, push.direction);
    let per_newton_second = 1.0 / (push.duration_s * params.model.mass_kg * omega * omega);
    largest_holding(max_ns, resolution_ns, |j| {
        let shifted = |a: &PushedAxis, d: f64| PushedAxis {
            push_shift_m: j * d * per_newton_second,
            ..*a
        };
        captures_pushed(
            &shifted(&axes[0], direction[0]),
            omega,
            LOOKAHEAD_STEPS,
            &reach_x,
        ) && captures_pushed(
            &shifted(&axes[1], direction[1]),
            omega,
            LOOKAHEAD_STEPS,
            &reach_y,
        )
    })
}

/// The swing of the step under way at `t`, as planned (none in double support).
fn swing_under_way(plan: &FootstepPlan, params: &WalkingParams, t: f64) -> Option<SwingTrajectory> {
    let segment = plan.segments()[plan.segment_index(t)];
    let SegmentKind::Single { from, to, .. } = segment.kind else {
        return None;
    };
    let f = plan.footholds();
    let (a, b) = (f[from].pose(), f[to].pose());
    Some(SwingTrajectory::new(
        segment.t0,
        segment.t1,
        [a.pos[0], a.pos[1], 0.0],
        [b.pos[0], b.pos[1], 0.0],
        [a.yaw, b.yaw],
        &params.swing,
    ))
}

/// The stance foot at `t`: the support foot in single support, the one landed last in double
/// support (the other lifts off next).
fn stance_foot(plan: &FootstepPlan, t: f64) -> usize {
    let (feet, n) = plan.stance(t);
    feet[n - 1]
}

/// One axis of the stance foot's frame at the push's start, without the push's shift.
fn pushed_axis(
    plan: &FootstepPlan,
    params: &WalkingParams,
    push: &PushAt,
    axis: Axis,
) -> PushedAxis {
    let t = push.start_s;
    let a = axis.index();
    let omega = params.model.omega();
    let stance = stance_foot(plan, t);
    let yaw = plan.footholds()[stance].pose().yaw;
    let at = |p: [f64; 2]| unrotate(yaw, p)[a];
    let cp = at([
        plan.cp_ref(t, Axis::X, omega),
        plan.cp_ref(t, Axis::Y, omega),
    ]);
    let h = params.foot.half_extent(axis);
    let (feet, n) = plan.stance(t);
    let pos: Vec<f64> = feet[..n]
        .iter()
        .map(|&j| at(plan.footholds()[j].position()))
        .collect();
    let lo = pos.iter().fold(f64::INFINITY, |m, &p| m.min(p - h));
    let hi = pos.iter().fold(f64::NEG_INFINITY, |m, &p| m.max(p + h));
    let segment = plan.segments()[plan.segment_index(t)];
    let single = matches!(segment.kind, SegmentKind::Single { .. });
    let lift_off_s = (!single).then(|| (segment.t1 - t).max(0.0));
    let p = params.timing;
    let touchdown_s = plan
        .touchdown_time(plan.next_touchdown(t))
        .map_or(f64::INFINITY, |t1| (t1 - t).max(0.0));
    PushedAxis {
        cp,
        support: (lo, hi),
        lift_off_s,
        stance: at(plan.footholds()[stance].position()),
        sole_half: h,
        touchdown_s,
        single_support_s: p.single_support_s,
        double_support_s: p.double_support_s,
        push_shift_m: 0.0,
        push_s: push.duration_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::WalkingParams;

    const OMEGA: f64 = 3.569;

    fn situation(cp: f64, steps: usize) -> AxisSituation {
        AxisSituation {
            cp,
            support: (-0.11, 0.11),
            sole_half: 0.11,
            time_to_touchdown: Some(0.4),
            steps_left: steps,
            step_period: 0.8,
            predecessor: 0.0,
        }
    }

    fn sagittal(_: usize, prev: f64) -> (f64, f64) {
        (prev - 0.3, prev + 0.4)
    }

    #[test]
    fn inside_the_sole_is_captured() {
        assert!(capturable(&situation(0.05, 0), OMEGA, sagittal));
    }

    #[test]
    fn outside_without_steps_is_not() {
        assert!(!capturable(&situation(0.12, 0), OMEGA, sagittal));
    }

    #[test]
    fn one_step_captures_a_moderate_error() {
        // From 0.15 m, pushing from the front edge: 0.11 + 0.04 e^(0.4 omega) = 0.28 m at touchdown,
        // within the 0.4 m reach.
        assert!(capturable(&situation(0.15, 3), OMEGA, sagittal));
    }

    #[test]
    fn a_large_error_is_not_capturable() {
        // 0.11 + 0.3 e^(1.43) = 1.36 m: beyond the reach of the next steps.
        assert!(!capturable(&situation(0.41, 3), OMEGA, sagittal));
    }

    #[test]
    fn the_boundary_is_monotonic() {
        let mut last = true;
        for i in 0..200 {
            let ok = capturable(&situation(0.11 + i as f64 * 0.002, 3), OMEGA, sagittal);
            assert!(last || !ok, "capturable again at step {i}");
            last = ok;
        }
        assert!(!last);
    }

    #[test]
    fn landing_between_the_feet_is_captured() {
        // Lateral: support on the right foot at 0, the left foot must land 0.18..0.30 to its left.
        // A CP just left of the right sole ends between the feet at touchdown: double support holds it.
        let s = AxisSituation {
            cp: 0.072,
            support: (-0.07, 0.07),
            sole_half: 0.07,
            time_to_touchdown: Some(0.3),
            steps_left: 3,
            step_period: 0.8,
            predecessor: 0.0,
        };
        assert!(capturable(&s, OMEGA, |_, prev| (prev + 0.18, prev + 0.30)));
    }

    #[test]
    fn nan_is_never_capturable() {
        assert!(!capturable(&situation(f64::NAN, 3), OMEGA, sagittal));
    }
    /// Standing on one sole at the origin, the capture point on its centre, a push of 0.2 s
    /// whose shift is `shift`, the next touchdown after `touchdown_s`.
    fn pushed(shift: f64, touchdown_s: f64) -> PushedAxis {
        PushedAxis {
            cp: 0.0,
            support: (-0.11, 0.11),
            lift_off_s: None,
            stance: 0.0,
            sole_half: 0.11,
            touchdown_s,
            single_support_s: 0.7,
            double_support_s: 0.1,
            push_shift_m: shift,
            push_s: 0.2,
        }
    }

    fn largest_shift(touchdown_s: f64, steps: usize) -> f64 {
        largest_holding(2.0, 1e-7, |s| {
            captures_pushed(&pushed(s, touchdown_s), OMEGA, steps, &sagittal)
        })
    }

    #[test]
    fn without_a_step_the_bound_is_the_ankle_strategy_in_closed_form() {
        // Pushing from the front edge h, xi(T) = (s - h) (e^(omega T) - 1) must end on the sole:
        // s <= h e^(omega T) / (e^(omega T) - 1).
        let (h, e) = (0.11, (OMEGA * 0.2_f64).exp());
        let exact = h * e / (e - 1.0);
        let found = largest_shift(0.5, 0);
        assert!((found - exact).abs() < 1e-6, "{found} against {exact}");
        // A shift within the sole is held where it is.
        assert!(captures_pushed(&pushed(0.1, 0.5), OMEGA, 0, &sagittal));
    }

    #[test]
    fn one_step_after_the_push_in_closed_form() {
        // After the push the capture point diverges from the front edge until the touchdown at
        // tau, where the foot can land 0.4 m ahead: xi(tau) = h + (xi(T) - h) e^(omega (tau -
        // T)) <= 0.4 + h.
        let (h, reach, tau, push) = (0.11, 0.4, 0.5, 0.2);
        let e = (OMEGA * push).exp();
        let at_push_end = h + (reach + h - h) * (-OMEGA * (tau - push)).exp();
        let exact = h + at_push_end / (e - 1.0);
        let found = largest_shift(tau, 1);
        assert!((found - exact).abs() < 1e-6, "{found} against {exact}");
        // More steps and an earlier touchdown capture more.
        assert!(largest_shift(tau, 3) > found);
        assert!(largest_shift(0.3, 1) > found + 0.05);
    }

    #[test]
    fn a_step_landing_during_the_push_captures_more_than_the_ankle_alone() {
        let e = (OMEGA * 0.2_f64).exp();
        let ankle = 0.11 * e / (e - 1.0);
        let stepping = largest_shift(0.1, 2);
        assert!(stepping > ankle + 0.05, "{stepping} against {ankle}");
    }

    #[test]
    fn a_push_back_towards_the_sole_brings_an_escaping_capture_point_back() {
        // 4 cm beyond the front edge, no step: lost without a push, caught by a push backward
        // that the ZMP at the front edge turns into a pull back onto the sole.
        let out = PushedAxis {
            cp: 0.15,
            ..pushed(0.0, 0.5)
        };
        assert!(!captures_pushed(&out, OMEGA, 0, &sagittal));
        let back = PushedAxis {
            push_shift_m: -0.2,
            ..out
        };
        assert!(captures_pushed(&back, OMEGA, 0, &sagittal));
    }

    #[test]
    fn from_double_support_the_other_foot_lifts_off_first() {
        // Both soles down, 0 and 0.2 m, until 0.1 s: the capture point at 0.25 m is caught at
        // once without a push, and a push backward first has the hull to lean on.
        let both = PushedAxis {
            cp: 0.25,
            support: (-0.11, 0.31),
            lift_off_s: Some(0.1),
            stance: 0.2,
            ..pushed(0.0, 0.8)
        };
        assert!(captures_pushed(&both, OMEGA, 0, &sagittal));
        let single = PushedAxis {
            support: (0.09, 0.31),
            lift_off_s: None,
            ..both
        };
        let shift = |a: PushedAxis| {
            largest_holding(2.0, 1e-7, |s| {
                captures_pushed(
                    &PushedAxis {
                        push_shift_m: -s,
                        ..a
                    },
                    OMEGA,
                    0,
                    &sagittal,
                )
            })
        };
        assert!(
            shift(both) > shift(single),
            "{} {}",
            shift(both),
            shift(single)
        );
    }

    #[test]
    fn a_pushed_nan_is_never_captured() {
        assert!(!captures_pushed(
            &pushed(f64::NAN, 0.5),
            OMEGA,
            2,
            &sagittal
        ));
        assert!(!captures_pushed(
            &PushedAxis {
                cp: f64::NAN,
                ..pushed(0.0, 0.5)
            },
            OMEGA,
            2,
            &sagittal
        ));
    }

    /// Walking in place with the paper's parameters, the left foot first from 1 s.
    fn in_place() -> (FootstepPlan, WalkingParams) {
        let params = WalkingParams::paper();
        let req = crate::footstep::WalkRequest {
            steps: 20,
            step_length_m: 0.0,
            step_width_m: 0.22,
            first_swing: crate::Side::Left,
            start_delay_s: 1.0,
        };
        (FootstepPlan::new(&req, &params).expect("plan"), params)
    }

    fn bound_at(start_s: f64, direction: [f64; 2]) -> f64 {
        let (plan, params) = in_place();
        let push = PushAt {
            start_s,
            duration_s: 0.2,
            direction,
        };
        impulse_bound(&plan, &params, &push, 200.0, 0.01)
    }

    #[test]
    fn the_bound_mirrors_with_the_feet_and_reaches_further_forward_than_backward() {
        let period = WalkingParams::paper().timing.step_period_s();
        for t in [4.0, 4.2, 4.45, 4.6] {
            // One step later the other foot supports: a push to the left then is a push to the
            // right now.
            let (left, right) = (bound_at(t, [0.0, 1.0]), bound_at(t + period, [0.0, -1.0]));
            assert!((left - right).abs() < 0.02, "{t}: {left} {right}");
            // Forward reach (0.4 m) is longer than backward (0.3 m).
            let (fwd, back) = (bound_at(t, [1.0, 0.0]), bound_at(t, [-1.0, 0.0]));
            assert!(fwd > back && back > 10.0, "{t}: {fwd} {back}");
        }
        // Late in single support the step under way can hardly move: a backward push just before
        // a touchdown is caught by fewer means than one early in the step.
        assert!(bound_at(4.0, [-1.0, 0.0]) < bound_at(4.6, [-1.0, 0.0]));
    }

    #[test]
    fn steps_that_may_land_sooner_capture_more_around_a_touchdown() {
        let (plan, fixed) = in_place();
        let bound = |params: &WalkingParams, start_s: f64| {
            let push = PushAt {
                start_s,
                duration_s: 0.2,
                direction: [-1.0, 0.0],
            };
            impulse_bound(&plan, params, &push, 200.0, 0.01)
        };
        let mut adapted = fixed;
        adapted.timing.adaptation = true;
        // Around the touchdown (4.0 s: the swing under way frozen, landing at 4.1 s, the next
        // single support from 4.2 s) and early in a single support (4.2 s).
        for t in [4.0, 4.2] {
            let (a, f) = (bound(&adapted, t), bound(&fixed, t));
            assert!(a > 1.15 * f, "{t}: adapted {a} fixed {f}");
        }
    }
}
