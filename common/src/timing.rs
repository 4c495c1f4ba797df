//! Step-timing adaptation: when a step lands (not in the paper, whose conclusion leaves step
//! timing to future work).
//!
//! The capture point diverges from the ZMP as `xi' = omega (xi - z)` (eq. 15-16), so over a
//! support of length `T` it moves `exp(omega T)` times as far from it: a step that lands sooner
//! meets a push's divergence while it is small. For each candidate touchdown time the pattern
//! generator rolls the capture point's error from the walk's reference over the time until the
//! step's single support begins ([`roll`], the ankle countering it within the sole), then over
//! that support with the ZMP where it brings the capture point nearest to the walk's own at the
//! touchdown ([`landing`]); the walk's capture point at touchdown lies where it does from the
//! foothold whenever the step lands, so the step that catches the capture point is its
//! reference moved by the difference. How far that lies outside what the step may reach (the
//! step limits of eq. 14 and the swing's reach, less a margin) decides, together with the step
//! after it: what this step cannot take grows over its support (a double support and the
//! shortest single support, [`roll`]) and must be taken by the next step within its own limits.
//! While the two steps at the current time are within ([`HOLD_M`]), the timing stays; otherwise
//! it moves to the candidate that needs the least ([`choose`]). The MPC then places the
//! footholds with that timing (eq. 9-14). The search is over a grid of times, so the MPC stays a
//! QP.

/// One support the capture point is rolled over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phase {
    /// How long it lasts \[s\].
    pub duration: f64,
    /// Its sole's centre (x, y) \[m\].
    pub centre: [f64; 2],
    /// How far from the centre the ZMP may go along each axis \[m\].
    pub half: [f64; 2],
}

/// The capture point after `phases` from `xi` (x, y): in each, the ZMP is held where the sole
/// comes nearest to the capture point at the phase's start, and the capture point moves away
/// from it by `exp(omega T)` (eq. 15-16 with a constant ZMP). A capture point over the sole
/// stays.
pub fn roll(xi: [f64; 2], phases: &[Phase], omega: f64) -> [f64; 2] {
    let mut xi = xi;
    for p in phases {
        let grow = (omega * p.duration.max(0.0)).exp();
        for a in 0..2 {
            let z = xi[a].clamp(p.centre[a] - p.half[a], p.centre[a] + p.half[a]);
            xi[a] = z + (xi[a] - z) * grow;
        }
    }
    xi
}

/// The capture point at the end of `sole` from `xi` (x, y), with the ZMP held where on the sole
/// it brings the capture point nearest to `target` then (eq. 15-16 with a constant ZMP: `z + (xi
/// - z) exp(omega T)` is affine in `z`, so the nearest is the free solution clamped to the sole).
pub fn landing(xi: [f64; 2], target: [f64; 2], sole: &Phase, omega: f64) -> [f64; 2] {
    let grow = (omega * sole.duration.max(0.0)).exp();
    [0, 1].map(|a| {
        let (lo, hi) = (sole.centre[a] - sole.half[a], sole.centre[a] + sole.half[a]);
        let z = if grow > 1.0 {
            ((target[a] - xi[a] * grow) / (1.0 - grow)).clamp(lo, hi)
        } else {
            xi[a].clamp(lo, hi)
        };
        z + (xi[a] - z) * grow
    })
}

/// How far `v` lies outside `[lo, hi]` (0 within).
pub fn outside(v: f64, (lo, hi): (f64, f64)) -> f64 {
    (lo - v).max(v - hi).max(0.0)
}

/// `[lo, hi]` less `margin` at each end (its midpoint where it is narrower than twice that),
/// but never so far that it leaves out `keep` (taken within `[lo, hi]`): the walk's own step
/// stays within.
pub fn shrunk((lo, hi): (f64, f64), margin: f64, keep: f64) -> (f64, f64) {
    let (a, b) = if hi - lo >= 2.0 * margin {
        (lo + margin, hi - margin)
    } else {
        let m = 0.5 * (lo + hi);
        (m, m)
    };
    let k = keep.clamp(lo, hi);
    (a.min(k), b.max(k))
}

/// The candidate touchdowns lie this many control periods apart.
pub const GRID_TICKS: u32 = 4;

/// The touchdowns a retimed step is tried at \[s\]: after single supports from `lift_off`, from
/// `timing.single_support_min_s` every [`GRID_TICKS`] control periods up to T_SSP (from a
/// `lift_off` of 0, the single supports themselves).
pub fn touchdowns(
    p: &crate::params::TimingParams,
    lift_off: f64,
) -> impl Iterator<Item = f64> + use<> {
    let grid = f64::from(GRID_TICKS) * p.control_period_s;
    let n = ((p.single_support_s - p.single_support_min_s) / grid + 1e-9).floor() as usize;
    let first = lift_off + p.single_support_min_s;
    (0..=n).map(move |k| first + k as f64 * grid)
}

/// How far outside its limits the step at the current timing may need to be before the timing
/// moves \[m\]: below, a capture point that wavers about the limit would move the touchdown
/// back and forth every tick.
pub const HOLD_M: f64 = 0.01;

/// A candidate touchdown time and how far outside its limits the step it needs lies (the
/// squared distance, summed over the axes) \[s\], \[m^2\].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Touchdown time \[s\].
    pub t1: f64,
    /// Squared distance outside the limits \[m^2\].
    pub violation: f64,
}

/// The touchdown to move to from `current`, if any: none while `current` needs no more than
/// [`HOLD_M`] outside; else the candidate that needs the least, the nearest to `current` among equals
/// (within a square micrometre), if it needs less than `current`.
pub fn choose(current: Candidate, candidates: &[Candidate]) -> Option<f64> {
    const EQUAL_M2: f64 = 1e-12;
    if current.violation <= HOLD_M * HOLD_M {
        return None;
    }
    let mut best: Option<Candidate> = None;
    for c in candidates.iter().filter(|c| c.violation.is_finite()) {
        best = match best {
            None => Some(*c),
            Some(b) if c.violation < b.violation - EQUAL_M2 => Some(*c),
            Some(b)
                if c.violation <= b.violation + EQUAL_M2
                    && (c.t1 - current.t1).abs() < (b.t1 - current.t1).abs() =>
            {
                Some(*c)
            }
            keep => keep,
        };
    }
    best.filter(|b| b.violation < current.violation - HOLD_M * HOLD_M)
        .map(|b| b.t1)
}

/// How far a quintic swing from rest to rest can go in `duration` \[s\] with at most `max_acc`
/// \[m/s^2\] of acceleration: its peak is `10 / sqrt(3) D / T^2`.
pub fn rest_to_rest_reach(duration: f64, max_acc: f64) -> f64 {
    max_acc * duration * duration * 3f64.sqrt() / 10.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const OMEGA: f64 = 3.5;

    #[test]
    fn a_capture_point_off_the_sole_grows_from_its_edge_and_one_over_it_stays() {
        let sole = |duration| Phase {
            duration,
            centre: [0.0; 2],
            half: [0.1, 0.05],
        };
        let xi = roll([0.3, 0.02], &[sole(0.4)], OMEGA);
        assert_relative_eq!(xi[0], 0.1 + 0.2 * (OMEGA * 0.4).exp(), epsilon = 1e-12);
        assert_eq!(xi[1], 0.02, "over the sole: captured");
        // Two phases are one of their summed length while the edge stays the nearest point.
        let two = roll([0.3, 0.02], &[sole(0.1), sole(0.3)], OMEGA);
        assert_relative_eq!(two[0], xi[0], epsilon = 1e-12);
        // A later sole under the capture point holds it.
        let caught = Phase {
            duration: 1.0,
            centre: [xi[0], 0.0],
            half: [0.1, 0.05],
        };
        assert_relative_eq!(
            roll([0.3, 0.02], &[sole(0.4), caught], OMEGA)[0],
            xi[0],
            epsilon = 1e-12
        );
    }

    #[test]
    fn the_timing_moves_only_while_the_step_it_has_is_out_of_reach() {
        let c = |t1, violation| Candidate { t1, violation };
        let others = [c(0.4, 0.0), c(0.5, 0.0), c(0.6, 1e-4), c(0.8, 4e-4)];
        assert_eq!(choose(c(0.7, 0.0), &others), None, "within: kept");
        assert_eq!(choose(c(0.7, 0.9e-4), &others), None, "within HOLD_M: kept");
        assert_eq!(
            choose(c(0.7, 9e-4), &others),
            Some(0.5),
            "the nearest within"
        );
        let worse = [c(0.5, 1e-2), c(0.9, f64::NAN)];
        assert_eq!(choose(c(0.7, 9e-4), &worse), None, "none needs less");
        let partly = [c(0.4, 2e-4), c(0.6, 5e-4)];
        assert_eq!(
            choose(c(0.7, 9e-4), &partly),
            Some(0.4),
            "the least outside"
        );
    }

    #[test]
    fn limits_shrink_to_their_middle_and_a_quintic_reaches_as_its_peak_allows() {
        let (lo, hi) = shrunk((0.0, 0.4), 0.05, 0.2);
        assert_relative_eq!(lo, 0.05, epsilon = 1e-12);
        assert_relative_eq!(hi, 0.35, epsilon = 1e-12);
        assert_eq!(shrunk((0.0, 0.06), 0.05, 0.03), (0.03, 0.03));
        // The walk's own step near a limit stays within.
        let (lo, hi) = shrunk((0.18, 0.3), 0.05, 0.22);
        assert_relative_eq!(lo, 0.22, epsilon = 1e-12);
        assert_relative_eq!(hi, 0.25, epsilon = 1e-12);
        assert_eq!(shrunk((0.0, 0.06), 0.05, 0.5), (0.03, 0.06));
        assert_relative_eq!(outside(0.5, (0.0, 0.4)), 0.1, epsilon = 1e-12);
        assert_relative_eq!(outside(-0.1, (0.0, 0.4)), 0.1, epsilon = 1e-12);
        assert_eq!(outside(0.2, (0.0, 0.4)), 0.0);
        // A rest-to-rest quintic over D in T peaks at 5.77 D / T^2.
        let d = rest_to_rest_reach(0.35, 40.0);
        let q = crate::swing::Quintic::new([0.0; 3], [d, 0.0, 0.0], 0.35);
        let peak = (0..=1000)
            .map(|k| q.eval(0.35 * k as f64 / 1000.0)[2].abs())
            .fold(0.0, f64::max);
        assert_relative_eq!(peak, 40.0, epsilon = 1e-3);
    }
}
