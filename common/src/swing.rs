//! Swing-foot trajectory (paper section 3.4).
//!
//! Horizontally the foot goes to `F_d = F_ref + dF_1` (eq. 24). Every tick the target may move, and
//! a new fifth-order polynomial is laid from the foot's current position, velocity and
//! acceleration to the target with zero velocity and acceleration at touchdown, so the motion has
//! no discontinuity. During the last `freeze_s` of single support the target is no longer
//! updated. Vertically the foot rises for `rho T_SSP` and comes down for `(1 - rho) T_SSP`, each a
//! quintic; `rho < 0.5` makes the landing slower than the lift. The landing ends at the ground
//! with a downward speed, so that the sole meets it at the planned touchdown (a rest-to-rest
//! landing creeps the last millimetres, and the foot took its load early), and while the foot comes
//! down it keeps a clearance proportional to its horizontal distance to the target: a target moved
//! late is approached from above, not dragged along the floor.

use crate::params::SwingParams;

/// A fifth-order polynomial in time with given position, velocity and acceleration at both ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quintic {
    c: [f64; 6],
    duration: f64,
}

impl Quintic {
    /// From `(p0, v0, a0)` at 0 to `(p1, v1, a1)` at `duration` \[s\] (> 0).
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

/// Acceleration at `s = tau / duration` of the quintic from rest at 0 to rest at 1 m at
/// `duration` \[s\]: how far each metre of end position accelerates a quintic laid over `duration`,
/// whatever its start state (`(60 s - 180 s^2 + 120 s^3) / duration^2`).
pub fn target_acceleration(s: f64, duration: f64) -> f64 {
    s * (60.0 + s * (-180.0 + 120.0 * s)) / (duration * duration)
}

/// Position \[m\], velocity [m/s] and heading of a foot, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootState {
    /// x, y, z.
    pub pos: [f64; 3],
    /// x, y, z.
    pub vel: [f64; 3],
    /// Heading of the sole, counter-clockwise from x \[rad\].
    pub yaw: f64,
    /// Its rate [rad/s].
    pub yaw_rate: f64,
}

impl FootState {
    /// A foot at rest at `pos` with heading `yaw`.
    pub fn at_rest(pos: [f64; 3], yaw: f64) -> Self {
        Self {
            pos,
            vel: [0.0; 3],
            yaw,
            yaw_rate: 0.0,
        }
    }
}

/// `v` along the unit vector `dir`; exactly a component along an axis.
pub fn along(v: [f64; 2], dir: [f64; 2]) -> f64 {
    if dir == [1.0, 0.0] {
        v[0]
    } else if dir == [0.0, 1.0] {
        v[1]
    } else {
        v[0] * dir[0] + v[1] * dir[1]
    }
}

/// The trajectory of one swing, from lift-off at `t0` to touchdown at `t1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwingTrajectory {
    t0: f64,
    t1: f64,
    freeze_s: f64,
    /// Start time and polynomial of the current horizontal segment, per axis.
    horizontal: [(f64, Quintic); 2],
    /// Start time and polynomial of the heading, turned from `yaw0` \[rad\]: rest to rest over the
    /// swing (the MPC moves no foothold's heading).
    yaw: (f64, Quintic),
    yaw0: f64,
    lift: Quintic,
    land: Quintic,
    /// When `land` starts \[s\]: the apex, or the last delay's time if it came during the landing.
    land_from: f64,
    t_apex: f64,
    target: [f64; 2],
    /// Height of the ground at the target \[m\].
    ground: f64,
    /// Largest clearance above the ground (the apex's) \[m\].
    apex_clearance: f64,
    clearance_slope: f64,
}

impl SwingTrajectory {
    /// A swing from `from` (x, y, z) at `t0` to `to` at `t1`, turning from heading `yaw` (from,
    /// to) the shorter way.
    pub fn new(
        t0: f64,
        t1: f64,
        from: [f64; 3],
        to: [f64; 3],
        yaw: [f64; 2],
        params: &SwingParams,
    ) -> Self {
        let dur = (t1 - t0).max(1e-6);
        let turn = crate::plane::angle_diff(yaw[1], yaw[0]);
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
            yaw: (t0, Quintic::new([0.0; 3], [turn, 0.0, 0.0], dur)),
            yaw0: yaw[0],
            lift: Quintic::new([from[2], 0.0, 0.0], [apex, 0.0, 0.0], t_apex),
            land: Quintic::new(
                [apex, 0.0, 0.0],
                [to[2], -params.touchdown_speed_mps, 0.0],
                dur - t_apex,
            ),
            land_from: t0 + t_apex,
            t_apex,
            target: [to[0], to[1]],
            ground: to[2],
            apex_clearance: apex - to[2],
            clearance_slope: params.clearance_slope,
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

    /// Touchdown time \[s\].
    pub fn end_time(&self) -> f64 {
        self.t1
    }

    /// The horizontal state (position, velocity, acceleration) at `t` along the unit vector
    /// `dir`: each axis' quintic is linear in its ends, so the swing seen along any direction is
    /// a quintic of the same kind.
    fn state_along(&self, t: f64, dir: [f64; 2]) -> [f64; 3] {
        let [x, y] = self.horizontal.map(|(ts, q)| q.eval(t - ts));
        [0, 1, 2].map(|k| along([x[k], y[k]], dir))
    }

    /// The projections on the unit vector `dir` (an axis of the world, or of a frame turned from
    /// it as the MPC's support frame) of the targets that a swing re-planned at `t` can still
    /// reach with at most `max_acc` [m/s^2] of acceleration along it, as an interval `(lo, hi)`;
    /// the current target alone once frozen (or when no target keeps within `max_acc`).
    ///
    /// The re-planned quintic's acceleration is affine in the target (`A0(tau) + D A1(tau)`,
    /// `D` the distance from the foot's position now), so each instant bounds `D` to an
    /// interval; their intersection over 128 instants of the remaining swing is the answer
    /// (the cubic's peak between two of them exceeds `max_acc` by well under 1 %).
    pub fn reachable(&self, t: f64, dir: [f64; 2], max_acc: f64) -> (f64, f64) {
        let target = along(self.target, dir);
        let held = (target, target);
        if self.is_frozen(t) || !(t.is_finite() && max_acc > 0.0) {
            return held;
        }
        let t = t.max(self.t0);
        let rest = self.t1 - t;
        let now = self.state_along(t, dir);
        let (v0, a0) = (now[1], now[2]);
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        let (vr, r2) = (v0 / rest, rest * rest);
        const SAMPLES: usize = 128;
        for k in 1..=SAMPLES {
            // The quintic from (p, v0, a0) to (p + D, 0, 0) over `rest`, at s = tau / rest:
            // acc = a0 (1 - 9s + 18s^2 - 10s^3) + v0/rest (-36s + 96s^2 - 60s^3)
            //     + D/rest^2 (60s - 180s^2 + 120s^3).
            let s = k as f64 / SAMPLES as f64;
            let a_free = a0 * (1.0 + s * (-9.0 + s * (18.0 - 10.0 * s)))
                + vr * (s * (-36.0 + s * (96.0 - 60.0 * s)));
            let unit = target_acceleration(s, 1.0);
            if unit.abs() < 1e-9 {
                continue;
            }
            let per_d = r2 / unit;
            let (p, q) = ((-max_acc - a_free) * per_d, (max_acc - a_free) * per_d);
            lo = lo.max(p.min(q));
            hi = hi.min(p.max(q));
        }
        if lo > hi {
            return held;
        }
        (now[0] + lo, now[0] + hi)
    }

    /// Moves the horizontal target at time `t` (eq. 24): a new quintic from the current state to
    /// `target` at touchdown. Returns false, changing nothing, once frozen.
    pub fn retarget(&mut self, t: f64, target: [f64; 2]) -> bool {
        if self.is_frozen(t) || !(target[0].is_finite() && target[1].is_finite()) {
            return false;
        }
        let t = t.max(self.t0);
        for i in 0..2 {
            if target[i] != self.target[i] {
                self.lay_horizontal(i, t, target[i], self.t1);
            }
        }
        self.target = target;
        true
    }

    /// The foot's heading at `t`: angle and rate.
    fn heading(&self, t: f64) -> (f64, f64) {
        let (ts, q) = self.yaw;
        let [turn, rate, _] = q.eval(t - ts);
        let yaw = if turn == 0.0 {
            self.yaw0
        } else {
            crate::plane::wrap_angle(self.yaw0 + turn)
        };
        (yaw, rate)
    }

    /// Lays axis `i`'s horizontal quintic anew at `t`, from the foot's state then to rest at
    /// `target` at `t1`.
    fn lay_horizontal(&mut self, i: usize, t: f64, target: f64, t1: f64) {
        let (ts, q) = self.horizontal[i];
        let now = q.eval(t - ts);
        self.horizontal[i] = (t, Quintic::new(now, [target, 0.0, 0.0], t1 - t));
    }

    /// Moves the touchdown at time `t` to `t1`: the horizontal motion and, if it has begun, the
    /// landing are laid anew from the foot's current state over the rest, so the foot goes on
    /// smoothly, lands at the same speed and the freeze moves with the touchdown. An earlier
    /// touchdown leaves the landing at least `freeze_s` (from the apex while the foot still
    /// rises). Returns false, changing nothing, once frozen, for a `t1` that is not finite or
    /// is the current touchdown, or one earlier than that.
    pub fn retime(&mut self, t: f64, t1: f64) -> bool {
        if self.is_frozen(t) || !t1.is_finite() || t1 == self.t1 {
            return false;
        }
        let land_from = (self.t0 + self.t_apex).max(t);
        if t1 < self.t1 && t1 < land_from + self.freeze_s {
            return false;
        }
        let t = t.max(self.t0);
        for i in 0..2 {
            self.lay_horizontal(i, t, self.target[i], t1);
        }
        let (ts, q) = self.yaw;
        let turn = q.eval(f64::INFINITY)[0];
        self.yaw = (t, Quintic::new(q.eval(t - ts), [turn, 0.0, 0.0], t1 - t));
        let end = [self.ground, self.land.eval(f64::INFINITY)[1], 0.0];
        if t - self.t0 < self.t_apex {
            let apex = self.lift.eval(f64::INFINITY);
            self.land = Quintic::new(apex, end, t1 - self.t0 - self.t_apex);
        } else {
            let now = self.land.eval(t - self.land_from);
            self.land = Quintic::new(now, end, t1 - t);
            self.land_from = t;
        }
        self.t1 = t1;
        true
    }

    /// The horizontal acceleration along the unit vector `dir` at `tau` [m/s^2] if the swing
    /// were re-targeted at `t` to a target whose projection on `dir` is `target` (the other
    /// component unchanged), and how it changes per metre of target: re-laid from the foot's
    /// state at `t`, the quintic is affine in its end position. Zero outside the swing; once frozen the swing
    /// goes on as it is, with no change per metre.
    pub fn acceleration_if_retargeted(
        &self,
        t: f64,
        tau: f64,
        dir: [f64; 2],
        target: f64,
    ) -> (f64, f64) {
        if !(tau > self.t0 && tau < self.t1) {
            return (0.0, 0.0);
        }
        let now = self.state_along(tau, dir)[2];
        if self.is_frozen(t) || tau <= t {
            return (now, 0.0);
        }
        let t = t.max(self.t0);
        let per_m = target_acceleration((tau - t) / (self.t1 - t), self.t1 - t);
        (now + per_m * (target - along(self.target, dir)), per_m)
    }

    /// Foot state at `t` (held at the ends outside the swing).
    pub fn sample(&self, t: f64) -> FootState {
        let h = self.horizontal.map(|(ts, q)| q.eval(t - ts));
        let tau = t - self.t0;
        let mut z = if tau < self.t_apex {
            self.lift.eval(tau)
        } else if t < self.t1 {
            self.land.eval(t - self.land_from)
        } else {
            [self.ground, 0.0, 0.0]
        };
        if tau >= self.t_apex && t < self.t1 {
            // The clearance over the horizontal distance d still to go: slope * d, at most the
            // apex's (so it never lifts the foot above where the landing began).
            let (dx, dy) = (self.target[0] - h[0][0], self.target[1] - h[1][0]);
            let d = dx.hypot(dy);
            let rise = self.clearance_slope * d;
            if d > 0.0 && self.ground + rise.min(self.apex_clearance) > z[0] {
                let d_rate = -(dx * h[0][1] + dy * h[1][1]) / d;
                let capped = rise >= self.apex_clearance;
                z = [
                    self.ground + rise.min(self.apex_clearance),
                    if capped {
                        0.0
                    } else {
                        self.clearance_slope * d_rate
                    },
                    0.0,
                ];
            }
            if z[0] < self.ground {
                z = [self.ground, 0.0, 0.0];
            }
        }
        let (yaw, yaw_rate) = self.heading(t);
        FootState {
            pos: [h[0][0], h[1][0], z[0]],
            vel: [h[0][1], h[1][1], z[1]],
            yaw,
            yaw_rate,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const X: [f64; 2] = [1.0, 0.0];
    const AXES: [[f64; 2]; 2] = [X, [0.0, 1.0]];
    use approx::assert_relative_eq;

    fn params() -> SwingParams {
        SwingParams {
            rho: 0.4,
            freeze_s: 0.1,
            height_m: 0.05,
            max_acceleration_mps2: 20.0,
            touchdown_speed_mps: 0.0,
            clearance_slope: 0.0,
            max_delay_s: 0.1,
            early_contact_height_m: 0.0,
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

    /// Largest horizontal acceleration of `s` over `[from, to]`, sampled every 0.1 ms.
    fn peak_acc(s: &SwingTrajectory, from: f64, to: f64) -> f64 {
        let mut peak = 0.0f64;
        let mut t = from;
        while t <= to {
            for (ts, q) in s.horizontal {
                peak = peak.max(q.eval(t - ts)[2].abs());
            }
            t += 1e-4;
        }
        peak
    }

    #[test]
    fn retargeting_is_smooth_and_lands_on_the_new_target() {
        let mut s = SwingTrajectory::new(
            0.0,
            0.7,
            [0.0, 0.1, 0.0],
            [0.2, 0.1, 0.0],
            [0.0; 2],
            &params(),
        );
        let max_acc = 20.0;
        let mut prev = s.sample(0.0);
        let mut t = 0.0;
        let dt = 0.001;
        while t < 0.7 {
            t += dt;
            // The target creeps outward every tick, as the MPC's dF_1 would, and jumps 8 cm
            // 0.13 s before touchdown; each request is clamped to what the foot can reach.
            let want = [
                0.2 + 0.1 * t + if t > 0.57 { 0.08 } else { 0.0 },
                0.1 - 0.05 * t,
            ];
            let target = [0, 1].map(|i| {
                let (lo, hi) = s.reachable(t, AXES[i], max_acc);
                want[i].clamp(lo, hi)
            });
            s.retarget(t, target);
            let cur = s.sample(t);
            for i in 0..2 {
                // |dv| per tick bounded by the acceleration limit (+1 % for the sampling).
                assert!(
                    (cur.vel[i] - prev.vel[i]).abs() <= 1.01 * max_acc * dt,
                    "velocity jump at {t} axis {i}: {}",
                    cur.vel[i] - prev.vel[i]
                );
                assert!((cur.pos[i] - prev.pos[i]).abs() <= 1.5 * dt, "jump at {t}");
            }
            prev = cur;
        }
        assert!(peak_acc(&s, 0.0, 0.7) <= 1.01 * max_acc);
        let end = s.sample(0.7);
        // The late jump was taken in part: as far as the limit allowed.
        assert!(s.target()[0] > 0.2 + 0.1 * 0.6 + 0.005, "{:?}", s.target());
        assert!(
            s.target()[0] < 0.2 + 0.1 * 0.6 + 0.08 - 0.005,
            "{:?}",
            s.target()
        );
        assert_relative_eq!(end.pos[0], s.target()[0], epsilon = 1e-9);
        assert_relative_eq!(end.pos[2], 0.0, epsilon = 1e-12);
        assert!(end.vel.iter().all(|v| v.abs() < 1e-9));
    }

    #[test]
    fn a_late_unclamped_jump_is_what_the_limit_prevents() {
        // 5 cm asked 0.1 s before touchdown, unclamped: about 26 m/s^2 (5.77 D / T^2 at rest).
        let mut p = params();
        p.freeze_s = 0.05;
        let mut s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.2, 0.0, 0.0], [0.0; 2], &p);
        s.retarget(0.6, [0.25, 0.0]);
        let peak = peak_acc(&s, 0.6, 0.7);
        assert!(peak > 25.0 && peak < 30.0, "{peak}");
        // Clamped, the same request keeps within the limit and still moves the target.
        let mut s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.2, 0.0, 0.0], [0.0; 2], &p);
        let (lo, hi) = s.reachable(0.6, X, 20.0);
        assert!(lo < 0.2 && hi > 0.2 && hi < 0.25, "{lo} {hi}");
        s.retarget(0.6, [0.25f64.clamp(lo, hi), 0.0]);
        let peak = peak_acc(&s, 0.6, 0.7);
        assert!(peak <= 20.0 * 1.005 && peak > 19.0, "{peak}");
        // Frozen: only the current target.
        assert_eq!(s.reachable(0.66, X, 20.0), (s.target()[0], s.target()[0]));
    }

    #[test]
    fn frozen_target_is_not_changed() {
        let mut s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.1, 0.0, 0.0], [0.0; 2], &params());
        assert!(!s.retarget(0.65, [0.5, 0.0]));
        assert_eq!(s.target(), [0.1, 0.0]);
        assert!(s.retarget(0.5, [0.12, 0.0]));
    }

    #[test]
    fn vertical_profile_lifts_fast_and_lands_slowly() {
        let s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.2, 0.0, 0.0], [0.0; 2], &params());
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

    #[test]
    fn the_landing_meets_the_ground_at_touchdown_with_its_speed() {
        let p = SwingParams {
            touchdown_speed_mps: 0.3,
            ..params()
        };
        let s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.0, 0.0, 0.0], [0.0; 2], &p);
        let before = s.sample(0.7 - 1e-9);
        assert_relative_eq!(before.pos[2], 0.0, epsilon = 1e-9);
        assert_relative_eq!(before.vel[2], -0.3, epsilon = 1e-6);
        // Never below the ground on the way, and held there after touchdown.
        assert!((0..=700).all(|k| s.sample(k as f64 * 1e-3).pos[2] >= 0.0));
        assert_eq!(s.sample(0.75).pos[2], 0.0);
        assert_eq!(s.sample(0.75).vel[2], 0.0);
        // Rest-to-rest, the last 0.1 s stay within 5 mm of the ground; with the speed they do not.
        let rest = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.0, 0.0, 0.0], [0.0; 2], &params());
        assert!(rest.sample(0.6).pos[2] < 0.005);
        assert!(s.sample(0.6).pos[2] > 0.02, "{}", s.sample(0.6).pos[2]);
    }

    #[test]
    fn a_retimed_swing_goes_on_smoothly_and_lands_at_the_new_time_with_its_speed() {
        let p = SwingParams {
            touchdown_speed_mps: 0.3,
            ..params()
        };
        // Later and earlier, before the apex (0.28 s) and during the landing.
        for (at, t1) in [(0.2, 0.75), (0.5, 0.75), (0.2, 0.45), (0.35, 0.5)] {
            let mut s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.2, 0.1, 0.0], [0.0; 2], &p);
            let before = s.sample(at);
            assert!(s.retime(at, t1), "{at} -> {t1}");
            assert_eq!(s.end_time(), t1);
            let after = s.sample(at);
            for i in 0..3 {
                assert_relative_eq!(after.pos[i], before.pos[i], epsilon = 1e-12);
                assert_relative_eq!(after.vel[i], before.vel[i], epsilon = 1e-9);
            }
            if t1 > 0.7 {
                assert!(
                    s.sample(0.7).pos[2] > 0.005,
                    "in the air: {:?}",
                    s.sample(0.7)
                );
            }
            // On the target at the new touchdown, at its speed.
            let land = s.sample(t1 - 1e-9);
            assert_relative_eq!(land.pos[0], 0.2, epsilon = 1e-6);
            assert_relative_eq!(land.pos[1], 0.1, epsilon = 1e-6);
            assert_relative_eq!(land.pos[2], 0.0, epsilon = 1e-6);
            assert_relative_eq!(land.vel[2], -0.3, epsilon = 1e-4);
            assert!((0..=750).all(|k| s.sample(k as f64 * 1e-3).pos[2] >= 0.0));
            // The freeze moves with the touchdown.
            assert!(!s.is_frozen(t1 - 0.11));
            assert!(s.is_frozen(t1 - 0.1));
        }
        let mut s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.2, 0.1, 0.0], [0.0; 2], &p);
        assert!(!s.retime(0.3, 0.7), "the same time");
        assert!(!s.retime(0.3, f64::NAN), "not a time");
        assert!(!s.retime(0.65, 0.8), "frozen");
        assert!(
            !s.retime(0.2, 0.37),
            "landing from the apex in less than the freeze"
        );
        assert!(
            !s.retime(0.45, 0.54),
            "landing from now in less than the freeze"
        );
        assert_eq!(s.end_time(), 0.7);
    }

    #[test]
    fn a_target_moved_late_is_approached_from_above() {
        let p = SwingParams {
            clearance_slope: 0.6,
            ..params()
        };
        let mut with = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.0, 0.0, 0.0], [0.0; 2], &p);
        let mut without =
            SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.0, 0.0, 0.0], [0.0; 2], &params());
        // The foot is low (about 1 cm) when the target moves 0.2 m back.
        let t_move = 0.58;
        assert!(without.sample(t_move).pos[2] < 0.01);
        assert!(with.retarget(t_move, [-0.2, 0.0]) && without.retarget(t_move, [-0.2, 0.0]));
        let h = 1e-6;
        for k in 0..=11 {
            let t = t_move + 0.01 * k as f64;
            let (a, b) = (with.sample(t), without.sample(t));
            let d = (a.pos[0] + 0.2).abs();
            assert!(a.pos[2] >= (0.6 * d).min(0.05) - 1e-12, "t {t}: {a:?}");
            assert!(a.pos[2] >= b.pos[2]);
            // The vertical velocity is the derivative of the height.
            let dz = (with.sample(t + h).pos[2] - with.sample(t - h).pos[2]) / (2.0 * h);
            assert_relative_eq!(a.vel[2], dz, epsilon = 1e-4);
        }
        // Where the target stays put the slope changes nothing.
        let still = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.0, 0.0, 0.0], [0.0; 2], &p);
        let plain = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.0, 0.0, 0.0], [0.0; 2], &params());
        for k in 0..=700 {
            assert_eq!(still.sample(k as f64 * 1e-3), plain.sample(k as f64 * 1e-3));
        }
    }
    #[test]
    fn the_acceleration_of_a_retarget_is_predicted_exactly_and_is_affine_in_the_target() {
        let mut s = SwingTrajectory::new(0.0, 0.7, [0.0; 3], [0.1, 0.0, 0.0], [0.0; 2], &params());
        let t = 0.35;
        let (now, per_m) = s.acceleration_if_retargeted(t, 0.5, X, 0.1);
        let (moved, per_m2) = s.acceleration_if_retargeted(t, 0.5, X, 0.3);
        assert_eq!(per_m, per_m2);
        assert!(per_m.abs() > 1.0);
        assert_relative_eq!(moved, now + 0.2 * per_m, epsilon = 1e-9);
        // What the prediction said is what the retargeted swing does.
        let before = s;
        assert!(s.retarget(t, [0.3, 0.0]));
        for tau in [0.36, 0.45, 0.5, 0.6, 0.69] {
            let predicted = before.acceleration_if_retargeted(t, tau, X, 0.3).0;
            let h = 1e-6;
            let fd = (s.sample(tau + h).vel[0] - s.sample(tau - h).vel[0]) / (2.0 * h);
            assert_relative_eq!(predicted, fd, epsilon = 1e-3);
        }
        // Frozen, outside the swing or before `t`: no change per metre.
        assert_eq!(s.acceleration_if_retargeted(0.65, 0.68, X, 0.5).1, 0.0);
        assert_eq!(s.acceleration_if_retargeted(t, 0.8, X, 0.5), (0.0, 0.0));
        assert_eq!(s.acceleration_if_retargeted(t, 0.3, X, 0.5).1, 0.0);
    }
}
