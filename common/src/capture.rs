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
}
