//! Planar geometry of the feet on the ground: headings kept as rotations, poses of the soles, the
//! boxes that a yawed region leaves in another frame, and whether two soles overlap.
//!
//! Angles are counter-clockwise about z. They are compared only through [`angle_diff`], never
//! across the +-pi seam, and a rotation by an angle of exactly 0 returns its vector unchanged, bit
//! for bit, so that a walk with no yaw computes what it did before headings existed.

use serde::Serialize;

/// `a` wrapped into (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

/// The turn from `b` to `a`, in (-pi, pi].
pub fn angle_diff(a: f64, b: f64) -> f64 {
    if a == b { 0.0 } else { wrap_angle(a - b) }
}

/// `v` turned by `yaw` (counter-clockwise).
pub fn rotate(yaw: f64, v: [f64; 2]) -> [f64; 2] {
    if yaw == 0.0 {
        return v;
    }
    let (s, c) = yaw.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// `v` turned by `-yaw`: a world vector in a frame of heading `yaw`.
pub fn unrotate(yaw: f64, v: [f64; 2]) -> [f64; 2] {
    rotate(-yaw, v)
}

/// A sole's place and heading on the ground (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FootPose {
    /// Sole centre, x and y \[m\].
    pub pos: [f64; 2],
    /// Heading, counter-clockwise from x \[rad\].
    pub yaw: f64,
}

impl FootPose {
    /// A pose at (x, y) with heading `yaw`.
    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { pos: [x, y], yaw }
    }

    /// The pose `local` (x, y) away in this pose's frame, turned by `dyaw` from it.
    pub fn then(&self, local: [f64; 2], dyaw: f64) -> FootPose {
        let d = rotate(self.yaw, local);
        FootPose {
            pos: [self.pos[0] + d[0], self.pos[1] + d[1]],
            yaw: if dyaw == 0.0 {
                self.yaw
            } else {
                wrap_angle(self.yaw + dyaw)
            },
        }
    }

    /// Where `other` lies in this pose's frame: its position and its heading's turn from this one.
    pub fn relative(&self, other: &FootPose) -> ([f64; 2], f64) {
        let d = [other.pos[0] - self.pos[0], other.pos[1] - self.pos[1]];
        (unrotate(self.yaw, d), angle_diff(other.yaw, self.yaw))
    }

    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        self.pos.iter().all(|v| v.is_finite()) && self.yaw.is_finite()
    }
}

/// The half sizes of the smallest box along a frame's axes that holds the box of half sizes
/// `half` turned by `delta` from it (the box of its corners): exact at `delta = 0`.
pub fn outer_box(half: [f64; 2], delta: f64) -> [f64; 2] {
    let (s, c) = (delta.sin().abs(), delta.cos().abs());
    [c * half[0] + s * half[1], s * half[0] + c * half[1]]
}

/// The half sizes of the largest box, of the same proportions as `half` (x, y), that fits inside
/// the box of half sizes `half` turned by `delta` about the same centre: the conservative region
/// that a yawed sole (or step range) leaves along the axes of a frame turned `delta` from it. Its
/// share of the sole's area is the scale squared ([`inner_box_scale`]).
pub fn inner_box(half: [f64; 2], delta: f64) -> [f64; 2] {
    let k = inner_box_scale(half, delta);
    [k * half[0], k * half[1]]
}

/// The scale of [`inner_box`]: 1 at `delta = 0`. A corner `(k a, k b)` of the inner box lies in
/// the turned box when `k (a c + b s) <= a` and `k (a s + b c) <= b`, with `c = |cos delta|`,
/// `s = |sin delta|`.
pub fn inner_box_scale(half: [f64; 2], delta: f64) -> f64 {
    if delta == 0.0 {
        return 1.0;
    }
    let [a, b] = half;
    let (s, c) = (delta.sin().abs(), delta.cos().abs());
    let kx = a / (a * c + b * s);
    let ky = b / (a * s + b * c);
    kx.min(ky).min(1.0)
}

/// The largest box along a frame's axes, centred on `point` and of the proportions of the
/// rectangle `[lo, hi]` (coordinates of a frame turned `delta` from the first), that fits in that
/// rectangle: its centre (the point, moved into the rectangle if it lies outside) and half sizes
/// along the first frame's axes. A point on the rectangle's edge leaves a box of no size.
pub fn inner_box_about(
    lo: [f64; 2],
    hi: [f64; 2],
    point: [f64; 2],
    delta: f64,
) -> ([f64; 2], [f64; 2]) {
    let q = [0, 1].map(|k| point[k].clamp(lo[k], hi[k]));
    let half = [0, 1].map(|k| 0.5 * (hi[k] - lo[k]));
    let centre = [0, 1].map(|k| 0.5 * (lo[k] + hi[k]));
    // Room from the point to the nearer edge, per axis of the rectangle.
    let room = [0, 1].map(|k| half[k] - (q[k] - centre[k]).abs());
    let (s, c) = (delta.sin().abs(), delta.cos().abs());
    let [a, b] = half;
    let k = (room[0] / (a * c + b * s))
        .min(room[1] / (a * s + b * c))
        .max(0.0);
    (q, [k * a, k * b])
}

/// Whether two soles of half sizes `half` (along and across the sole) at poses `a` and `b`
/// overlap, grown by `margin` on every side (separating axes: two rectangles are apart when
/// their projections on one of the four edge directions are).
pub fn soles_overlap(a: &FootPose, b: &FootPose, half: [f64; 2], margin: f64) -> bool {
    let h = [half[0] + margin, half[1] + margin];
    let d = [b.pos[0] - a.pos[0], b.pos[1] - a.pos[1]];
    let axes = |yaw: f64| [rotate(yaw, [1.0, 0.0]), rotate(yaw, [0.0, 1.0])];
    let (ua, ub) = (axes(a.yaw), axes(b.yaw));
    let dot = |p: [f64; 2], q: [f64; 2]| p[0] * q[0] + p[1] * q[1];
    // Half the extent of a rectangle with edge directions `u` along direction `n`.
    let extent =
        |u: &[[f64; 2]; 2], n: [f64; 2]| h[0] * dot(u[0], n).abs() + h[1] * dot(u[1], n).abs();
    ua.iter()
        .chain(ub.iter())
        .all(|&n| dot(d, n).abs() <= extent(&ua, n) + extent(&ub, n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn angles_wrap_and_differ_across_the_seam() {
        assert_relative_eq!(wrap_angle(3.0 * PI), PI, epsilon = 1e-12);
        assert_relative_eq!(wrap_angle(-PI), PI, epsilon = 1e-12);
        assert_relative_eq!(angle_diff(-3.1, 3.1), 2.0 * PI - 6.2, epsilon = 1e-12);
        assert_eq!(angle_diff(0.7, 0.7), 0.0);
    }

    #[test]
    fn a_pose_round_trips_through_its_relative_form() {
        let a = FootPose::new(1.0, -2.0, 3.0);
        let b = a.then([0.3, -0.2], 0.5);
        let (d, dyaw) = a.relative(&b);
        assert_relative_eq!(d[0], 0.3, epsilon = 1e-12);
        assert_relative_eq!(d[1], -0.2, epsilon = 1e-12);
        assert_relative_eq!(dyaw, 0.5, epsilon = 1e-12);
        // Across the seam: 3.0 + 0.5 wraps.
        assert!(b.yaw < 0.0);
        // No turn, no change, bit for bit.
        let v = [0.1 + 0.2, -0.3];
        assert_eq!(rotate(0.0, v), v);
        let q = rotate(FRAC_PI_2, [1.0, 0.0]);
        assert_relative_eq!(q[0], 0.0, epsilon = 1e-12);
        assert_relative_eq!(q[1], 1.0, epsilon = 1e-12);
    }

    #[test]
    fn the_inner_box_fits_in_the_turned_box_and_touches_it() {
        let half = [0.075, 0.05];
        for delta in [0.0, 0.1, 0.3, -0.6, 1.2, FRAC_PI_2] {
            let [u, v] = inner_box(half, delta);
            // Every corner, in the turned box's own frame, lies inside it.
            let mut touches = false;
            for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                let p = unrotate(delta, [sx * u, sy * v]);
                assert!(p[0].abs() <= half[0] + 1e-12 && p[1].abs() <= half[1] + 1e-12);
                touches |=
                    (p[0].abs() - half[0]).abs() < 1e-9 || (p[1].abs() - half[1]).abs() < 1e-9;
            }
            assert!(touches, "{delta}: not the largest");
        }
        assert_eq!(inner_box(half, 0.0), half);
    }

    #[test]
    fn the_box_about_a_point_fits_and_keeps_the_point() {
        let (lo, hi) = ([-0.3, 0.18], [0.4, 0.3]);
        for (point, delta) in [
            ([0.12, 0.22], 0.24),
            ([0.0, 0.25], -0.4),
            ([0.39, 0.29], 0.1),
        ] {
            let (c, h) = inner_box_about(lo, hi, point, delta);
            assert_eq!(c, point, "inside: the box is about the point");
            for (sx, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                // The corner, seen from the rectangle's frame (turned delta from the box's).
                let p = unrotate(delta, [sx * h[0], sy * h[1]]);
                let q = [c[0] + p[0], c[1] + p[1]];
                for k in 0..2 {
                    assert!(
                        q[k] >= lo[k] - 1e-12 && q[k] <= hi[k] + 1e-12,
                        "{point:?} {delta}: {q:?}"
                    );
                }
            }
        }
        // A point outside is moved to the edge, which leaves no room.
        let (c, h) = inner_box_about(lo, hi, [0.0, 0.1], 0.2);
        assert_eq!(c, [0.0, 0.18]);
        assert_eq!(h, [0.0, 0.0]);
    }

    #[test]
    fn soles_overlap_where_they_meet_and_not_apart() {
        let half = [0.095, 0.07];
        let a = FootPose::new(0.0, 0.0, 0.0);
        assert!(!soles_overlap(&a, &FootPose::new(0.0, 0.2, 0.0), half, 0.0));
        assert!(soles_overlap(&a, &FootPose::new(0.0, 0.13, 0.0), half, 0.0));
        // Beside it at 0.16 m but turned toes-in by 0.6 rad: the toes meet.
        assert!(soles_overlap(
            &a,
            &FootPose::new(0.0, 0.16, -0.6),
            half,
            0.0
        ));
        assert!(!soles_overlap(
            &a,
            &FootPose::new(0.0, 0.16, 0.0),
            half,
            0.0
        ));
        // The margin counts on both soles.
        assert!(soles_overlap(
            &a,
            &FootPose::new(0.0, 0.16, 0.0),
            half,
            0.011
        ));
    }
}
