//! From a walk request to footholds: the three forms of `plan/walk` (straight steps, a velocity
//! command, an explicit list), and the step limits in the support foot's frame that every new
//! foothold keeps (paper eq. 14, with the feet's yaw).
//!
//! Each step lands one foot; the foot that stands is the support. A step is within the limits
//! when, in the support foot's frame (x along its sole, y to its left):
//! - `sagittal_min <= x <= sagittal_max` and `lateral_min <= sigma y <= lateral_max`, sigma = +1
//!   for a left foot landing, -1 for a right one (eq. 14's alpha), so `lateral_min` is measured
//!   across the support sole, wherever it points;
//! - its yaw against the support is within `[-yaw_in_max, yaw_out_max]` counted positive with the
//!   toes apart (`sigma (yaw - yaw_support)`), and it turned at most `yaw_step_max` from where
//!   it lifted off;
//! - the two soles, grown by [`SOLE_CLEARANCE_M`], do not overlap.
//!
//! A velocity command `(vx, vy, yaw rate)` becomes steps through the gait's period
//! `T = T_SSP + T_DSP`: a walking frame halfway between the feet advances `vx T` every step, and
//! `2 vy T` and `2 yaw_rate T` every step of the foot on the side it moves to (the leading foot
//! opens the turn or the side step, the other closes it), so the feet never cross and turning in
//! place turns about the point between the feet. The speed of each step follows the command by at
//! most `drive.acceleration_mps2 T` (and `yaw_acceleration_rps2 T`), and a step still beyond the
//! limits is brought onto them. A stop ramps the speed down the same way, then closes the feet
//! side by side.

use crate::Side;
use crate::footstep::{PlanError, check};
use crate::params::WalkingParams;
use crate::plane::{FootPose, angle_diff, soles_overlap};
use capstep_config::{
    FootholdFrame, FootstepList, MAX_LIST_FOOTHOLDS, VelocityCommand, WalkRequest,
};

/// Gap kept between the two soles, on each side of each \[m\]: what a landing a few millimetres off
/// (leg compliance) may not close.
pub const SOLE_CLEARANCE_M: f64 = 0.005;

/// Slack of the limit checks: a step exactly on a limit is within it.
const LIMIT_TOL: f64 = 1e-9;

/// Largest number of steps a stop takes (the speed ramping down, then the closing step).
const MAX_STOP_STEPS: usize = 16;

/// A new foothold from a request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placed {
    /// The foot that lands.
    pub side: Side,
    /// Where, and how it points.
    pub pose: FootPose,
    /// The walking frame's speed this step was planned for, in its own frame: forward [m/s],
    /// leftward [m/s], turning [rad/s] (the start of the next command's ramp).
    pub velocity: [f64; 3],
}

/// The feet a request starts from: the one that swings next (where it lifts off) and the support
/// it steps from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    /// The foot that swings next.
    pub swing: Side,
    /// Where it stands before it lifts off.
    pub lift_off: FootPose,
    /// The support foot's pose.
    pub support: FootPose,
    /// The speed of the step that put the support down (0 standing).
    pub velocity: [f64; 3],
}

/// Which limit a step breaks, and by how much.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepViolation {
    /// Forward distance from the support, in its frame.
    #[error("{value:.3} m forward of the support, allowed [{lo}, {hi}] m (step_limits.sagittal_*)")]
    Sagittal {
        /// The distance.
        value: f64,
        /// Lower limit.
        lo: f64,
        /// Upper limit.
        hi: f64,
    },
    /// Lateral distance from the support, away from it, in its frame.
    #[error("{value:.3} m beside the support, allowed [{lo}, {hi}] m (step_limits.lateral_*)")]
    Lateral {
        /// The distance.
        value: f64,
        /// Lower limit.
        lo: f64,
        /// Upper limit.
        hi: f64,
    },
    /// Yaw against the support, positive with the toes apart.
    #[error(
        "yaw {value:.3} rad against the support (toes apart positive), allowed [{lo}, {hi}] rad (step_limits.yaw_in_max_rad, yaw_out_max_rad)"
    )]
    YawBetweenFeet {
        /// The yaw.
        value: f64,
        /// Lower limit.
        lo: f64,
        /// Upper limit.
        hi: f64,
    },
    /// Turn of the foot from lift-off to landing.
    #[error(
        "the foot turns {value:.3} rad in one step, at most {max} rad (step_limits.yaw_step_max_rad)"
    )]
    YawStep {
        /// The turn.
        value: f64,
        /// The limit.
        max: f64,
    },
    /// The soles would overlap.
    #[error("the soles would overlap")]
    Collision,
    /// A number is not finite.
    #[error("not finite")]
    NotFinite,
}

/// Checks the step of `side` from `lift_off` to `to` beside `support` against the limits.
pub fn check_step(
    side: Side,
    support: &FootPose,
    lift_off: &FootPose,
    to: &FootPose,
    params: &WalkingParams,
) -> Result<(), StepViolation> {
    if !(support.is_finite() && lift_off.is_finite() && to.is_finite()) {
        return Err(StepViolation::NotFinite);
    }
    let lim = &params.step_limits;
    let sigma = side.lateral_sign();
    let (r, dyaw) = support.relative(to);
    let within = |v: f64, lo: f64, hi: f64| v >= lo - LIMIT_TOL && v <= hi + LIMIT_TOL;
    if !within(r[0], lim.sagittal_min_m, lim.sagittal_max_m) {
        return Err(StepViolation::Sagittal {
            value: r[0],
            lo: lim.sagittal_min_m,
            hi: lim.sagittal_max_m,
        });
    }
    if !within(sigma * r[1], lim.lateral_min_m, lim.lateral_max_m) {
        return Err(StepViolation::Lateral {
            value: sigma * r[1],
            lo: lim.lateral_min_m,
            hi: lim.lateral_max_m,
        });
    }
    if !within(sigma * dyaw, -lim.yaw_in_max_rad, lim.yaw_out_max_rad) {
        return Err(StepViolation::YawBetweenFeet {
            value: sigma * dyaw,
            lo: -lim.yaw_in_max_rad,
            hi: lim.yaw_out_max_rad,
        });
    }
    let turn = angle_diff(to.yaw, lift_off.yaw);
    if turn.abs() > lim.yaw_step_max_rad + LIMIT_TOL {
        return Err(StepViolation::YawStep {
            value: turn,
            max: lim.yaw_step_max_rad,
        });
    }
    if soles_overlap(support, to, sole_half(params), SOLE_CLEARANCE_M) {
        return Err(StepViolation::Collision);
    }
    Ok(())
}

fn sole_half(params: &WalkingParams) -> [f64; 2] {
    [0.5 * params.foot.length_m, 0.5 * params.foot.width_m]
}

/// The nearest step to `to` that [`check_step`] accepts: the yaw brought into its two ranges,
/// then the position into the box, then moved out sideways while the soles would overlap.
pub fn clamp_step(
    side: Side,
    support: &FootPose,
    lift_off: &FootPose,
    to: &FootPose,
    params: &WalkingParams,
) -> FootPose {
    let lim = &params.step_limits;
    let sigma = side.lateral_sign();
    let (r, dyaw) = support.relative(to);
    // The yaw against the support, within both ranges where they meet (the turn from lift-off
    // wins where they do not: it is what the leg can do in one swing).
    let (lo, hi) = if sigma > 0.0 {
        (-lim.yaw_in_max_rad, lim.yaw_out_max_rad)
    } else {
        (-lim.yaw_out_max_rad, lim.yaw_in_max_rad)
    };
    let lift = angle_diff(lift_off.yaw, support.yaw);
    let (t_lo, t_hi) = (lift - lim.yaw_step_max_rad, lift + lim.yaw_step_max_rad);
    let (a, b) = (lo.max(t_lo), hi.min(t_hi));
    let dyaw = if a <= b {
        dyaw.clamp(a, b)
    } else {
        dyaw.clamp(t_lo, t_hi)
    };
    let x = r[0].clamp(lim.sagittal_min_m, lim.sagittal_max_m);
    let mut y = sigma * (sigma * r[1]).clamp(lim.lateral_min_m, lim.lateral_max_m);
    let mut pose = support.then([x, y], dyaw);
    while soles_overlap(support, &pose, sole_half(params), SOLE_CLEARANCE_M)
        && sigma * y < lim.lateral_max_m
    {
        y = sigma * (sigma * y + 0.005).min(lim.lateral_max_m);
        pose = support.then([x, y], dyaw);
    }
    pose
}

/// The steps-form request's footholds from `start`: `count` steps, each `step_length_m` ahead of
/// its support along the support's heading and `step_width_m` beside it, the last beside the one
/// before (the feet side by side).
pub fn straight_steps(
    req: &WalkRequest,
    start: &Start,
    count: usize,
    params: &WalkingParams,
) -> Vec<Placed> {
    let period = params.timing.step_period_s();
    let mut side = start.swing;
    let mut support = start.support;
    (0..count)
        .map(|k| {
            let last = k + 1 == count;
            let length = if last { 0.0 } else { req.step_length_m };
            let pose = support.then([length, side.lateral_sign() * req.step_width_m], 0.0);
            let placed = Placed {
                side,
                pose,
                velocity: [length / period, 0.0, 0.0],
            };
            support = pose;
            side = side.other();
            placed
        })
        .collect()
}

/// Checks a velocity command against `[drive]`.
///
/// # Errors
/// [`PlanError::OutOfRange`] naming the component and its allowed range.
pub fn check_velocity(cmd: &VelocityCommand, params: &WalkingParams) -> Result<(), PlanError> {
    let d = &params.drive;
    check(
        "vx_mps",
        cmd.vx_mps,
        -d.backward_max_mps,
        d.forward_max_mps,
        "m/s (drive.backward_max_mps, drive.forward_max_mps)".into(),
    )?;
    check(
        "vy_mps",
        cmd.vy_mps,
        -d.lateral_max_mps,
        d.lateral_max_mps,
        "m/s (drive.lateral_max_mps)".into(),
    )?;
    check(
        "yaw_rate_rps",
        cmd.yaw_rate_rps,
        -d.yaw_rate_max_rps,
        d.yaw_rate_max_rps,
        "rad/s (drive.yaw_rate_max_rps)".into(),
    )
}

/// The foot a velocity command starting from standing swings first: the one on the side it
/// turns or steps to (it leads), else the left.
pub fn leading_foot(cmd: &VelocityCommand) -> Side {
    let lead = if cmd.yaw_rate_rps != 0.0 {
        cmd.yaw_rate_rps
    } else {
        cmd.vy_mps
    };
    if lead < 0.0 { Side::Right } else { Side::Left }
}

/// `count` steps of a velocity command from `start` (see the module's doc), then, if `stop`, the
/// speed ramped down to zero and the feet closed side by side. With `stop` and no `count` this is
/// how a walk driven by velocity comes to stand.
pub fn velocity_steps(
    cmd: &VelocityCommand,
    start: &Start,
    count: usize,
    stop: bool,
    params: &WalkingParams,
) -> Vec<Placed> {
    let d = &params.drive;
    let period = params.timing.step_period_s();
    let half_width = 0.5 * d.step_width_m;
    let rate = [
        d.acceleration_mps2 * period,
        d.acceleration_mps2 * period,
        d.yaw_acceleration_rps2 * period,
    ];
    let mut side = start.swing;
    let mut support = start.support;
    let mut lift_off = start.lift_off;
    // The walking frame: half a step width inside the support.
    let mut body = support.then([0.0, -side.other().lateral_sign() * half_width], 0.0);
    let mut v = start.velocity;
    let mut out = Vec::with_capacity(count + 4);
    let mut closed = false;
    let mut k = 0;
    while k < count || (stop && !closed && k < count + MAX_STOP_STEPS) {
        let goal = if k < count {
            [cmd.vx_mps, cmd.vy_mps, cmd.yaw_rate_rps]
        } else {
            [0.0; 3]
        };
        for i in 0..3 {
            v[i] += (goal[i] - v[i]).clamp(-rate[i], rate[i]);
        }
        let sigma = side.lateral_sign();
        let dy = if sigma * v[1] > 0.0 {
            2.0 * v[1] * period
        } else {
            0.0
        };
        let dyaw = if sigma * v[2] > 0.0 {
            2.0 * v[2] * period
        } else {
            0.0
        };
        body = body.then([v[0] * period, dy], dyaw);
        let wanted = body.then([0.0, sigma * half_width], 0.0);
        let pose = clamp_step(side, &support, &lift_off, &wanted, params);
        if pose != wanted {
            // The walk goes on from where the limits put the foot.
            body = pose.then([0.0, -sigma * half_width], 0.0);
        }
        // Standing still, a step that moves nothing closes the feet: they share the walking frame.
        closed = k >= count && v == [0.0; 3] && pose == wanted;
        out.push(Placed {
            side,
            pose,
            velocity: v,
        });
        lift_off = support;
        support = pose;
        side = side.other();
        k += 1;
    }
    out
}

/// A footstep list's footholds from the feet at `stance` (left, right), checked one by one against
/// the limits from the foot each steps beside. `support` is the foot the list's first step is taken
/// from, when walking (the one landing at the step under way); standing, it is the foot that does
/// not swing first. A list in the support frame is written in that foot's frame.
///
/// # Errors
/// [`PlanError::BadList`]: empty, too long, not alternating, starting with the wrong foot, or a
/// step beyond the limits (named with its index and the limit).
pub fn list_steps(
    list: &FootstepList,
    stance: [FootPose; 2],
    support: Option<Side>,
    params: &WalkingParams,
) -> Result<Vec<Placed>, PlanError> {
    let bad = |reason: String| Err(PlanError::BadList(reason));
    let Some(first) = list.footholds.first() else {
        return bad("no footholds".into());
    };
    if list.footholds.len() > MAX_LIST_FOOTHOLDS {
        return bad(format!(
            "{} footholds, at most {MAX_LIST_FOOTHOLDS}",
            list.footholds.len()
        ));
    }
    let support_side = support.unwrap_or(first.side.other());
    if first.side == support_side {
        return bad(format!(
            "foothold 0 is for the {} foot, which supports the first step: the {} foot swings first",
            first.side.name(),
            support_side.other().name()
        ));
    }
    let at = |s: Side| stance[s.index()];
    let frame = at(support_side);
    let mut feet = [at(Side::Left), at(Side::Right)];
    let mut out = Vec::with_capacity(list.footholds.len());
    let mut prev = support_side;
    for (k, f) in list.footholds.iter().enumerate() {
        if f.side == prev {
            return bad(format!(
                "foothold {k}: the {} foot twice in a row",
                f.side.name()
            ));
        }
        let given = FootPose::new(f.x_m, f.y_m, f.yaw_rad);
        if !given.is_finite() {
            return bad(format!("foothold {k}: not finite"));
        }
        let pose = match list.frame {
            FootholdFrame::World => {
                FootPose::new(f.x_m, f.y_m, crate::plane::wrap_angle(f.yaw_rad))
            }
            FootholdFrame::Support => frame.then(given.pos, crate::plane::wrap_angle(f.yaw_rad)),
        };
        let support_pose = feet[f.side.other().index()];
        check_step(f.side, &support_pose, &feet[f.side.index()], &pose, params).map_err(|e| {
            PlanError::BadList(format!("foothold {k} ({} foot): {e}", f.side.name()))
        })?;
        out.push(Placed {
            side: f.side,
            pose,
            velocity: [0.0; 3],
        });
        feet[f.side.index()] = pose;
        prev = f.side;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::footstep::{FootholdRequest, FootstepPlan, Walk};
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn params() -> WalkingParams {
        WalkingParams::paper()
    }

    fn standing() -> [FootPose; 2] {
        [
            FootPose::new(0.0, 0.11, 0.0),
            FootPose::new(0.0, -0.11, 0.0),
        ]
    }

    /// Every step of `plan` from its support and lift-off, checked against the limits.
    fn assert_within_limits(plan: &FootstepPlan, p: &WalkingParams) {
        let f = plan.footholds();
        for k in 2..f.len() {
            let r = check_step(
                f[k].side,
                &f[k - 1].pose(),
                &f[k - 2].pose(),
                &f[k].pose(),
                p,
            );
            assert_eq!(
                r,
                Ok(()),
                "step {k}: {:?} from {:?}",
                f[k].pose(),
                f[k - 1].pose()
            );
        }
    }

    #[test]
    fn a_turn_in_place_turns_about_the_point_between_the_feet_and_closes_them() {
        let p = params();
        let cmd = VelocityCommand {
            vx_mps: 0.0,
            vy_mps: 0.0,
            yaw_rate_rps: p.drive.yaw_rate_max_rps,
        };
        let plan = FootstepPlan::from_stance(&Walk::Velocity(cmd), &p, standing()).expect("plan");
        assert_within_limits(&plan, &p);
        let f = plan.footholds();
        // Left first (it leads a left turn); the feet open by at most 2 w T, then close.
        assert_eq!(f[2].side, Side::Left);
        let period = p.timing.step_period_s();
        assert_relative_eq!(
            f[2].yaw,
            2.0 * cmd.yaw_rate_rps.min(p.drive.yaw_acceleration_rps2 * period) * period,
            epsilon = 1e-12
        );
        for k in 2..f.len() {
            // Every foot half a step width from the turning point.
            let d = f[k].reference[0].hypot(f[k].reference[1]);
            assert_relative_eq!(d, 0.5 * p.drive.step_width_m, epsilon = 1e-9);
        }
        // It ends with the feet side by side, parallel.
        let (a, b) = (&f[f.len() - 2], &f[f.len() - 1]);
        assert_eq!(a.yaw, b.yaw);
        let (r, _) = a.pose().relative(&b.pose());
        assert_relative_eq!(r[0], 0.0, epsilon = 1e-9);
        assert_relative_eq!(r[1].abs(), p.drive.step_width_m, epsilon = 1e-9);
        assert!(f.last().expect("footholds").yaw > 0.5, "it turned");
    }

    #[test]
    fn a_side_step_is_led_by_the_foot_on_that_side() {
        let p = params();
        let cmd = VelocityCommand {
            vx_mps: 0.0,
            vy_mps: -p.drive.lateral_max_mps,
            yaw_rate_rps: 0.0,
        };
        let plan = FootstepPlan::from_stance(&Walk::Velocity(cmd), &p, standing()).expect("plan");
        assert_within_limits(&plan, &p);
        let f = plan.footholds();
        assert_eq!(f[2].side, Side::Right, "the right foot leads to the right");
        for k in 3..f.len() {
            let wide = (f[k].reference[1] - f[k - 1].reference[1]).abs();
            if f[k].side == Side::Right {
                assert!(wide >= p.drive.step_width_m - 1e-9);
            } else {
                // The other closes to the step width.
                assert_relative_eq!(wide, p.drive.step_width_m, epsilon = 1e-9);
            }
        }
        assert!(
            f.last().expect("footholds").reference[1] < -0.1,
            "it went right"
        );
    }

    #[test]
    fn the_speed_ramps_within_the_acceleration_limit_and_a_stop_closes_the_feet() {
        let p = params();
        let period = p.timing.step_period_s();
        let cmd = VelocityCommand {
            vx_mps: p.drive.forward_max_mps,
            ..VelocityCommand::default()
        };
        let start = Start {
            swing: Side::Left,
            lift_off: standing()[0],
            support: standing()[1],
            velocity: [0.0; 3],
        };
        let steps = velocity_steps(&cmd, &start, 6, true, &p);
        let mut prev = 0.0;
        for s in &steps {
            assert!((s.velocity[0] - prev).abs() <= p.drive.acceleration_mps2 * period + 1e-12);
            prev = s.velocity[0];
        }
        assert!(
            steps[5].velocity[0] > 0.99 * cmd.vx_mps,
            "it reaches the command"
        );
        let last = &steps[steps.len() - 1];
        let before = &steps[steps.len() - 2];
        assert_eq!(last.velocity, [0.0; 3]);
        assert_relative_eq!(last.pose.pos[0], before.pose.pos[0], epsilon = 1e-12);
        // A zero command from a walk at speed: the ramp down alone.
        let walking = Start {
            velocity: [cmd.vx_mps, 0.0, 0.0],
            ..start
        };
        let stop = velocity_steps(&VelocityCommand::default(), &walking, 0, true, &p);
        assert!(stop.len() >= 2 && stop.len() <= 4, "{}", stop.len());
    }

    #[test]
    fn a_footstep_list_is_taken_in_either_frame_and_refused_beyond_the_limits() {
        let p = params();
        let foot = |x: f64, y: f64, yaw: f64, side: Side| FootholdRequest {
            x_m: x,
            y_m: y,
            yaw_rad: yaw,
            side,
        };
        let list = FootstepList {
            frame: FootholdFrame::World,
            footholds: vec![
                foot(0.2, 0.11, 0.2, Side::Left),
                foot(0.35, -0.11, 0.2, Side::Right),
                foot(0.35, 0.11, 0.2, Side::Left),
            ],
        };
        let plan = FootstepPlan::from_stance(&Walk::Footsteps(list.clone()), &p, standing())
            .expect("plan");
        assert_within_limits(&plan, &p);
        assert_relative_eq!(plan.footholds()[4].yaw, 0.2);
        // The same list in the support's frame, from a stance turned and moved: the footholds
        // turn and move with it.
        let turned = [
            FootPose::new(1.0, 1.0, 1.0),
            FootPose::new(1.0, 1.0, 1.0).then([0.0, -0.22], 0.0),
        ];
        let local = FootstepList {
            frame: FootholdFrame::Support,
            footholds: list
                .footholds
                .iter()
                .map(|f| {
                    let (r, _) = standing()[1].relative(&FootPose::new(f.x_m, f.y_m, 0.0));
                    foot(r[0], r[1], f.yaw_rad, f.side)
                })
                .collect(),
        };
        let moved = FootstepPlan::from_stance(&Walk::Footsteps(local), &p, turned).expect("plan");
        assert_within_limits(&moved, &p);
        assert_relative_eq!(moved.footholds()[4].yaw, 1.2, epsilon = 1e-12);
        let refused = |footholds: Vec<FootholdRequest>, what: &str| {
            let e = FootstepPlan::from_stance(
                &Walk::Footsteps(FootstepList {
                    frame: FootholdFrame::World,
                    footholds,
                }),
                &p,
                standing(),
            )
            .expect_err(what);
            assert!(e.to_string().contains(what), "{what}: {e}");
        };
        refused(
            vec![foot(0.6, 0.11, 0.0, Side::Left)],
            "forward of the support",
        );
        // Crossed: the left foot on the right of the right one.
        refused(vec![foot(0.1, -0.3, 0.0, Side::Left)], "beside the support");
        refused(
            vec![foot(0.1, 0.11, 0.35, Side::Left)],
            "turns 0.350 rad in one step",
        );
        refused(
            vec![foot(0.1, 0.11, -0.2, Side::Left)],
            "toes apart positive",
        );
        refused(
            vec![
                foot(0.1, 0.11, 0.0, Side::Left),
                foot(0.2, 0.11, 0.0, Side::Left),
            ],
            "twice in a row",
        );
        refused(vec![foot(f64::NAN, 0.11, 0.0, Side::Left)], "not finite");
        refused(vec![], "no footholds");
        refused(
            vec![foot(0.1, 0.11, 0.0, Side::Left); MAX_LIST_FOOTHOLDS + 1],
            "at most",
        );
    }

    proptest! {
        /// Over any sequence of commands within `[drive]`, each held for a few steps, the
        /// planned footholds keep every limit, and a stop at the end closes the feet.
        #[test]
        fn no_command_sequence_asks_for_a_step_the_limits_refuse(
            commands in prop::collection::vec(
                ((-1.0f64..1.0), (-1.0f64..1.0), (-1.0f64..1.0), 1usize..4),
                1..8,
            ),
            yaw0 in -3.2f64..3.2,
        ) {
            let p = params();
            let d = p.drive;
            let scale = |u: f64, lo: f64, hi: f64| if u >= 0.0 { u * hi } else { -u * lo };
            let s0 = FootPose::new(0.5, -0.3, yaw0);
            let mut stance = [s0.then([0.0, 0.11], 0.0), s0.then([0.0, -0.11], 0.0)];
            let mut start = Start { swing: Side::Left, lift_off: stance[0], support: stance[1], velocity: [0.0; 3] };
            let mut all = Vec::new();
            for (k, (ux, uy, uw, n)) in commands.iter().enumerate() {
                let cmd = VelocityCommand {
                    vx_mps: scale(*ux, -d.backward_max_mps, d.forward_max_mps),
                    vy_mps: uy * d.lateral_max_mps,
                    yaw_rate_rps: uw * d.yaw_rate_max_rps,
                };
                prop_assert!(check_velocity(&cmd, &p).is_ok());
                let last = k + 1 == commands.len();
                let steps = velocity_steps(&cmd, &start, *n, last, &p);
                for s in &steps {
                    let (support, lift_off) = (start.support, start.lift_off);
                    prop_assert_eq!(check_step(s.side, &support, &lift_off, &s.pose, &p), Ok(()));
                    start = Start { swing: s.side.other(), lift_off: support, support: s.pose, velocity: s.velocity };
                    stance[s.side.index()] = s.pose;
                    all.push(*s);
                }
            }
            let (a, b) = (all[all.len() - 2], all[all.len() - 1]);
            prop_assert_eq!(b.velocity, [0.0; 3]);
            let (r, dyaw) = a.pose.relative(&b.pose);
            prop_assert!(r[0].abs() < 1e-9 && dyaw.abs() < 1e-9, "not side by side: {:?} {}", r, dyaw);
        }
    }
}
