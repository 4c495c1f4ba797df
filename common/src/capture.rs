//! Capturability of the LIPM with the gait's fixed step timing: whether some sequence of allowed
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

/// Steps looked ahead by [`capturable`].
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
const PLACEMENTS: usize = 9;

/// Whether some sequence of `steps` steps within `reach` (as in [`capturable`]) and some ZMP on
/// the support captures the capture point of `a` after its push.
///
/// Per axis the LIPM's capture point obeys `xid = omega (xi - p) + f / (m omega)` (eq. 17 with
/// the push's force f), that is `xid = omega (xi - (p - s))` with `s` the push's shift: with the
/// ZMP `p` anywhere on the support `[lo, hi]`, the pivot `p - s` lies in `[lo - s, hi - s]`. The
/// best ZMP puts the pivot as close to the capture point as it can: on it if it is in that range
/// (the capture point stands still), else at the nearest end, from which it diverges as
/// `q + (xi - q) e^(omega t)`. The capture point is captured once it lies on the support with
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
    fn captures(
        mut self,
        a: &PushedAxis,
        omega: f64,
        steps: usize,
        reach: &impl Fn(usize, f64) -> (f64, f64),
    ) -> bool {
        let h = a.sole_half;
        loop {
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
            let pivot = self.xi.clamp(lo - s, hi - s);
            self.xi = pivot + (self.xi - pivot) * (omega * (end - self.t)).exp();
            self.t = end;
            if end < self.until {
                // The push ended; the support stays.
                continue;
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
                }
                Next::Touchdown { k, prev } => {
                    if k >= steps {
                        self.until = f64::INFINITY;
                        continue;
                    }
                    let (r0, r1) = reach(k, prev);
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
                        self = land(at_cp);
                        continue;
                    }
                    return (0..PLACEMENTS)
                        .map(|i| r0 + (r1 - r0) * i as f64 / (PLACEMENTS - 1) as f64)
                        .chain([at_cp])
                        .any(|c| land(c).captures(a, omega, steps, reach));
                }
            }
        }
    }
}

/// The largest `x` in `[0, max]` for which `holds(x)` (assumed to hold below some value and not
/// above it), to within `resolution`; 0 if it holds nowhere above 0.
pub fn largest_holding(max: f64, resolution: f64, holds: impl Fn(f64) -> bool) -> f64 {
    if holds(max) {
        return max;
    }
    let (mut lo, mut hi) = (0.0, max);
    while hi - lo > resolution {
        let mid = 0.5 * (lo + hi);
        if holds(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
