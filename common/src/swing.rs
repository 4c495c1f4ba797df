//! Swing-foot trajectory (paper section 3.4).
//!
//! Horizontally the foot goes to `F_d = F_ref + dF_1` (eq. 24). Every tick the target may move, and
//! a new fifth-order polynomial is laid from the foot's current position, velocity and
//! acceleration to the target with zero velocity and acceleration at touchdown, so the motion has
//! no discontinuity. During the last `freeze_s` of single support the target is no longer
//! updated. Vertically the foot rises for `rho T_SSP` and comes down for `(1 - rho) T_SSP`, each a
//! rest-to-rest quintic; `rho < 0.5` makes the landing slower than the lift.

use crate::params::SwingParams;

/// A fifth-order polynomial in time with given position, velocity and acceleration at both ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quintic {
    c: [f64; 6],
    duration: f64,
}

impl Quintic {
    /// From `(p0, v0, a0)` at 0 to `(p1, v1, a1)` at `duration` [s] (> 0).
    pub fn new(start: [f64; 3], end: [f64; 3], duration: f64) -> Self {
        let [p0, v0, a0] = start;
        let [p1, v1, a1] = end;
        let t = duration;
        let (t2, t3, t4, t5) = (t * t, t * t * t, t * t * t * t, t * t * t * t * t);
        let c3 =
            (20.0 * (p1 - p0) - (8.0 * v1 + 12.0 * v0) * t - (3.0 * a0 - a1) * t2) / (2.0 * t3);
        let c4 = (30.0 * (p0 - p1) + (14.0 * v1 + 16.0 * v0) * t + (3.0 * a0 - 2.0 * a1) * t2)
            / (2.0 * t4);
        let c5 = (12.0 * (p1 - p0) - (6.0 * v1 + 6.0 * v0) * t - (a0 - a1) * t2) / (2.0 * t5);
        Self {
            c: [p0, v0, a0 / 2.0, c3, c4, c5],
            duration,
        }
    }

    /// A polynomial that stays at `p`.
    pub fn constant(p: f64) -> Self {
        Self {
            c: [p, 0.0, 0.0, 0.0, 0.0, 0.0],
            duration: 0.0,
        }
    }

    /// Position, velocity and acceleration at `t`, clamped to `[0, duration]`.
    pub fn eval(&self, t: f64) -> [f64; 3] {
        let t = t.clamp(0.0, self.duration);
        let c = &self.c;
        let p = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
        let v = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])));
        let a = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]));
        [p, v, a]
    }
}

/// Position [m] and velocity [m/s] of a foot, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootState {
    /// x, y, z.
    pub pos: [f64; 3],
    /// x, y, z.
    pub vel: [f64; 3],
}

/// The trajectory of one swing, from lift-off at `t0` to touchdown at `t1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwingTrajectory {
    t0: f64,
    t1: f64,
    freeze_s: f64,
    /// Start time and polynomial of the current horizontal segment, per axis.
    horizontal: [(f64, Quintic); 2],
    lift: Quintic,
    land: Quintic,
    t_apex: f64,
    target: [f64; 2],
}

impl SwingTrajectory {
    /// A swing from `from` (x, y, z) at `t0` to `to` at `t1`.
    pub fn new(t0: f64, t1: f64, from: [f64; 3], to: [f64; 3], params: &SwingParams) -> Self {
        let dur = (t1 - t0).max(1e-6);
        let t_apex = params.rho * dur;
        let apex = from[2].max(to[2]) + params.height_m;
        let horizontal = [0, 1].map(|i| {
            (
                t0,
                Quintic::new([from[i], 0.0, 0.0], [to[i], 0.0, 0.0], dur),
            )
        });
        Self {
            t0,
            t1,
            freeze_s: params.freeze_s,
            horizontal,
            lift: Quintic::new([from[2], 0.0, 0.0], [apex, 0.0, 0.0], t_apex),
            land: Quintic::new([apex, 0.0, 0.0], [to[2], 0.0, 0.0], dur - t_apex),
            t_apex,
            target: [to[0], to[1]],
        }
    }

    /// Whether the target can no longer change at `t` (last `freeze_s` of the swing).
    pub fn is_frozen(&self, t: f64) -> bool {
        t >= self.t1 - self.freeze_s
    }

    /// Current horizontal target.
    pub fn target(&self) -> [f64; 2] {
        self.target
    }

    /// Touchdown time [s].
    pub fn end_time(&self) -> f64 {
        self.t1
    }

    /// Moves the horizontal target at time `t` (eq. 24): a new quintic from the current state to
    /// `target` at touchdown. Returns false, changing nothing, once frozen.
    pub fn retarget(&mut self, t: f64, target: [f64; 2]) -> bool {
        if self.is_frozen(t) || !(target[0].is_finite() && target[1].is_finite()) {
            return false;
        }
        let t = t.max(self.t0);
        for i in 0..2 {
            if target[i] == self.target[i] {
                continue;
            }
            let (ts, q) = self.horizontal[i];
            let now = q.eval(t - ts);
            self.horizontal[i] = (t, Quintic::new(now, [target[i], 0.0, 0.0], self.t1 - t));
        }
        self.target = target;
        true
    }

    /// Foot state at `t` (held at the ends outside the swing).
    pub fn sample(&self, t: f64) -> FootState {
        let h = self.horizontal.map(|(ts, q)| q.eval(t - ts));
        let tau = t - self.t0;
        let z = if tau < self.t_apex {
            self.lift.eval(tau)
        } else {
            self.land.eval(tau - self.t_apex)
        };
        FootState {
            pos: [h[0][0], h[1][0], z[0]],
            vel: [h[0][1], h[1][1], z[1]],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn params() -> SwingParams {
        SwingParams {
            rho: 0.4,
            freeze_s: 0.1,
            height_m: 0.05,
        }
    }

    #[test]
    fn quintic_meets_its_boundary_conditions() {
        let q = Quintic::new([0.1, -0.3, 2.0], [0.4, 0.2, -1.0], 0.6);
        let s = q.eval(0.0);
        let e = q.eval(0.6);
        for (a, b) in s.iter().zip([0.1, -0.3, 2.0]) {
            assert_relative_eq!(*a, b, epsilon = 1e-12);
        }
        for (a, b) in e.iter().zip([0.4, 0.2, -1.0]) {
            assert_relative_eq!(*a, b, epsilon = 1e-10);
        }
        // Velocity is the derivative of position.
        let h = 1e-6;
        let d = (q.eval(0.3 + h)[0] - q.eval(0.3 - h)[0]) / (2.0 * h);
        assert_relative_eq!(d, q.eval(0.3)[1], epsilon = 1e-6);
    }

    #[test]
    fn retargeting_is_smooth_and_lands_on_the_new_target() {
        let mut s = SwingTrajectory::new(0.0, 0.7, [0.0, 0.1, 0.0], [0.2, 0.1, 0.0], &params());
        let mut prev = s.sample(0.0);
        let mut t = 0.0;
        let dt = 0.001;
        while t < 0.7 {
            t += dt;
            // The target creeps outward every tick, as the MPC's dF_1 would.
            s.retarget(t, [0.2 + 0.1 * t, 0.1 - 0.05 * t]);
            let cur = s.sample(t);
            for i in 0..3 {
                assert!((cur.pos[i] - prev.pos[i]).abs() < 2.0 * dt, "jump at {t}");
                assert!(
                    (cur.vel[i] - prev.vel[i]).abs() < 0.2,
                    "velocity jump at {t} axis {i}"
                );
            }
            prev = cur;
        }
        let end = s.sample(0.7);
        // Frozen at 0.6 s: the target of that instant.
        assert_relative_eq!(end.pos[0], s.target()[0], epsilon = 1e-9);
        assert_relative_eq!(s.target()[0], 0.2 + 0.1 * 0.6, epsilon = 0.002);
        assert_relative_eq!(end.pos[2], 0.0, epsilon = 1e-12);
        assert!(end.vel.iter().all(|v| v.abs() < 1e-9));
    }

    #[test]
    fn frozen_target_is_not_changed() {
        let mut s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.1, 0.0, 0.0], &params());
        assert!(!s.retarget(0.65, [0.5, 0.0]));
        assert_eq!(s.target(), [0.1, 0.0]);
        assert!(s.retarget(0.5, [0.12, 0.0]));
    }

    #[test]
    fn vertical_profile_lifts_fast_and_lands_slowly() {
        let s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.2, 0.0, 0.0], &params());
        let apex = s.sample(0.4 * 0.7);
        assert_relative_eq!(apex.pos[2], 0.05, epsilon = 1e-12);
        // Peak vertical speed when lifting exceeds the one when landing.
        let up = (0..280)
            .map(|k| s.sample(k as f64 * 0.001).vel[2])
            .fold(0.0, f64::max);
        let down = (280..700)
            .map(|k| s.sample(k as f64 * 0.001).vel[2])
            .fold(0.0, f64::min);
        assert!(up > -down, "{up} vs {down}");
    }
}
