//! Closed-form inverse kinematics of one 6-DOF leg (hip yaw-roll-pitch, knee, ankle pitch-roll).
//!
//! The hip axes meet in one point and so do the ankle axes, so the knee angle follows from the
//! hip-ankle distance and the rest from two rotations (the standard decomposition for such legs,
//! e.g. Kajita et al., "Introduction to Humanoid Robotics", section 2.5).

use crate::model::RobotModel;
use nalgebra::{Isometry3, Rotation3, UnitQuaternion, Vector3};

/// Which leg.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The right leg (y < 0).
    Right,
    /// The left leg (y > 0).
    Left,
}

impl Side {
    /// URDF name prefix of the leg's links and joints.
    pub fn prefix(self) -> &'static str {
        match self {
            Side::Right => "r",
            Side::Left => "l",
        }
    }
}

/// Why a leg pose has no joint solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LegIkError {
    /// The model's leg is not of the hip yaw-roll-pitch / knee / ankle pitch-roll kind.
    #[error("leg {leg}: {what}")]
    Structure {
        /// Leg prefix.
        leg: &'static str,
        /// What does not fit.
        what: String,
    },
    /// The sole target is farther from the hip than the stretched leg reaches.
    #[error(
        "leg {leg}: sole target {distance_m:.4} m from the hip, the leg reaches {reach_m:.4} m"
    )]
    OutOfReach {
        /// Leg prefix.
        leg: &'static str,
        /// Hip-ankle distance asked for.
        distance_m: f64,
        /// Stretched leg length.
        reach_m: f64,
    },
    /// A joint would have to leave its limits.
    #[error("leg {leg}: joint {joint} needs {angle_rad:.4} rad, limits [{lower}, {upper}]")]
    JointLimit {
        /// Leg prefix.
        leg: &'static str,
        /// Joint name.
        joint: String,
        /// Angle the pose needs.
        angle_rad: f64,
        /// Lower limit.
        lower: f64,
        /// Upper limit.
        upper: f64,
    },
}

/// Joint names of a leg, hip to ankle.
const LEG_JOINTS: [&str; 6] = [
    "hip_yaw",
    "hip_roll",
    "hip_pitch",
    "knee",
    "ankle_pitch",
    "ankle_roll",
];
const LEG_AXES: [[f64; 3]; 6] = [
    [0.0, 0.0, 1.0],
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 1.0, 0.0],
    [1.0, 0.0, 0.0],
];

#[derive(Debug, Clone)]
struct LegGeometry {
    dofs: [usize; 6],
    /// Each joint's name and range \[rad\], hip to ankle.
    names: [String; 6],
    limits: [(f64, f64); 6],
    hip: Vector3<f64>,
    thigh: f64,
    shank: f64,
    ankle_to_sole: f64,
}

fn geometry(model: &RobotModel, side: Side) -> Result<LegGeometry, LegIkError> {
    let leg = side.prefix();
    let structure = |what: String| LegIkError::Structure { leg, what };
    let mut dofs = [0; 6];
    let mut names: [String; 6] = Default::default();
    let mut limits = [(0.0, 0.0); 6];
    let mut offsets = [Vector3::zeros(); 6];
    for (k, name) in LEG_JOINTS.iter().enumerate() {
        let full = format!("{leg}_{name}");
        let d = model
            .dof(&full)
            .ok_or_else(|| structure(format!("no actuated joint {full}")))?;
        let j = model
            .joints()
            .nth(d)
            .ok_or_else(|| structure(format!("joint {full}")))?;
        if (j.axis.into_inner() - Vector3::from(LEG_AXES[k])).norm() > 1e-12
            || j.origin.rotation.angle() > 1e-12
        {
            return Err(structure(format!(
                "{full} must turn about {:?} with an unrotated origin",
                LEG_AXES[k]
            )));
        }
        if k > 0 && model.links()[j.parent].parent_joint != model.dof_joint(dofs[k - 1]) {
            return Err(structure(format!(
                "{full} must follow {leg}_{}",
                LEG_JOINTS[k - 1]
            )));
        }
        dofs[k] = d;
        names[k] = j.name.clone();
        limits[k] = (j.lower, j.upper);
        offsets[k] = j.origin.translation.vector;
    }
    let coincident = |k: usize| offsets[k].norm() < 1e-12;
    let straight =
        |k: usize| offsets[k].x.abs() < 1e-12 && offsets[k].y.abs() < 1e-12 && offsets[k].z < 0.0;
    if !(coincident(1) && coincident(2) && coincident(5) && straight(3) && straight(4)) {
        return Err(structure(
            "hip axes and ankle axes must meet, thigh and shank must hang straight down".into(),
        ));
    }
    // The sole frame below the ankle-roll link, through fixed joints only.
    let sole_name = format!("{leg}_sole");
    let sole = model
        .link(&sole_name)
        .ok_or_else(|| structure(format!("no link {sole_name}")))?;
    let ankle_link = model.joints().nth(dofs[5]).map(|j| j.child);
    let mut offset = Isometry3::identity();
    let mut l = sole;
    while Some(l) != ankle_link {
        let ji = model.links()[l]
            .parent_joint
            .ok_or_else(|| structure(format!("{sole_name} is not below {leg}_ankle_roll")))?;
        let j = &model.all_joints()[ji];
        if j.dof.is_some() {
            return Err(structure(format!(
                "{sole_name} must be fixed to the ankle-roll link"
            )));
        }
        offset = j.origin * offset;
        l = j.parent;
    }
    let t = offset.translation.vector;
    if offset.rotation.angle() > 1e-12 || t.x.abs() > 1e-12 || t.y.abs() > 1e-12 || t.z >= 0.0 {
        return Err(structure(format!(
            "{sole_name} must sit straight below the ankle"
        )));
    }
    Ok(LegGeometry {
        dofs,
        names,
        limits,
        hip: offsets[0],
        thigh: -offsets[3].z,
        shank: -offsets[4].z,
        ankle_to_sole: -t.z,
    })
}

/// The closed-form leg IK of a model, its legs' geometry checked and looked up once: what a
/// 1 kHz loop keeps, so that a solve looks up no joint by name and allocates nothing.
#[derive(Debug, Clone)]
pub struct LegIk {
    /// Left, right.
    legs: [LegGeometry; 2],
}

impl LegIk {
    /// The IK of `model`'s legs.
    ///
    /// # Errors
    /// [`LegIkError::Structure`] when a leg is not of this kind.
    pub fn new(model: &RobotModel) -> Result<Self, LegIkError> {
        Ok(Self {
            legs: [geometry(model, Side::Left)?, geometry(model, Side::Right)?],
        })
    }

    /// Joint angles of one leg that put its sole frame at `sole` (world) with the pelvis at
    /// `pelvis` (world). Writes the six angles into `q` at the leg's dof indices, leaves the rest
    /// alone.
    ///
    /// # Errors
    /// [`LegIkError`] when the target is out of reach or a joint would leave its limits.
    pub fn solve(
        &self,
        side: Side,
        pelvis: &Isometry3<f64>,
        sole: &Isometry3<f64>,
        q: &mut [f64],
    ) -> Result<(), LegIkError> {
        let g = match side {
            Side::Left => &self.legs[0],
            Side::Right => &self.legs[1],
        };
        solve_leg(g, side.prefix(), pelvis, sole, q)
    }
}

/// [`LegIk::solve`] for a one-off solve (the geometry is looked up each call).
///
/// # Errors
/// [`LegIkError`] when the model's leg is not of this kind, the target is out of reach, or a joint
/// would leave its limits.
pub fn leg_ik(
    model: &RobotModel,
    side: Side,
    pelvis: &Isometry3<f64>,
    sole: &Isometry3<f64>,
    q: &mut [f64],
) -> Result<(), LegIkError> {
    LegIk::new(model)?.solve(side, pelvis, sole, q)
}

fn solve_leg(
    g: &LegGeometry,
    leg: &'static str,
    pelvis: &Isometry3<f64>,
    sole: &Isometry3<f64>,
    q: &mut [f64],
) -> Result<(), LegIkError> {
    let hip = pelvis * nalgebra::Point3::from(g.hip);
    let foot_rot = sole.rotation;
    let ankle = sole.translation.vector + foot_rot * Vector3::new(0.0, 0.0, g.ankle_to_sole);
    // Hip seen from the ankle, in the foot frame.
    let r = foot_rot.inverse() * (hip.coords - ankle);
    let c = r.norm();
    let (a, b) = (g.thigh, g.shank);
    let reach = a + b;
    if c > reach + 1e-12 || c < (a - b).abs() {
        return Err(LegIkError::OutOfReach {
            leg,
            distance_m: c,
            reach_m: reach,
        });
    }
    let cos_knee = ((c * c - a * a - b * b) / (2.0 * a * b)).clamp(-1.0, 1.0);
    let knee = cos_knee.acos();
    let alpha = ((a / c) * (std::f64::consts::PI - knee).sin())
        .clamp(-1.0, 1.0)
        .asin();
    // The roll that keeps the hip above the ankle (|roll| <= pi/2).
    let mut ankle_roll = r.y.atan2(r.z);
    if ankle_roll > std::f64::consts::FRAC_PI_2 {
        ankle_roll -= std::f64::consts::PI;
    } else if ankle_roll < -std::f64::consts::FRAC_PI_2 {
        ankle_roll += std::f64::consts::PI;
    }
    let ankle_pitch = -r.x.atan2(r.z.signum() * (r.y * r.y + r.z * r.z).sqrt()) - alpha;
    // What is left for the hip: pelvis^-1 * foot * Rx(-roll) * Ry(-(pitch + knee)).
    let rest: Rotation3<f64> = (pelvis.rotation.inverse()
        * foot_rot
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -ankle_roll)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -(ankle_pitch + knee)))
    .to_rotation_matrix();
    let m = rest.matrix();
    let hip_yaw = (-m[(0, 1)]).atan2(m[(1, 1)]);
    let (sz, cz) = hip_yaw.sin_cos();
    let hip_roll = m[(2, 1)].atan2(-m[(0, 1)] * sz + m[(1, 1)] * cz);
    let hip_pitch = (-m[(2, 0)]).atan2(m[(2, 2)]);
    let angles = [hip_yaw, hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll];
    for (k, &angle) in angles.iter().enumerate() {
        let (lower, upper) = g.limits[k];
        if angle < lower - 1e-9 || angle > upper + 1e-9 {
            return Err(LegIkError::JointLimit {
                leg,
                joint: g.names[k].clone(),
                angle_rad: angle,
                lower,
                upper,
            });
        }
    }
    for (k, &angle) in angles.iter().enumerate() {
        q[g.dofs[k]] = angle;
    }
    Ok(())
}

/// The standing posture: soles flat on the ground at `(0, -+half_width, 0)`, pelvis upright, placed
/// so that the whole-body CoM is `com_height` above the mid-point between the soles. Returns the
/// pelvis pose and the joint positions.
///
/// # Errors
/// [`LegIkError`] when no pelvis height between crouched and stretched gives that CoM height.
pub fn stand(
    model: &RobotModel,
    com_height: f64,
    half_width: f64,
) -> Result<(Isometry3<f64>, Vec<f64>), LegIkError> {
    let mut q = vec![0.0; model.dof_count()];
    let right = Isometry3::translation(0.0, -half_width, 0.0);
    let left = Isometry3::translation(0.0, half_width, 0.0);
    let ik = LegIk::new(model)?;
    let com_at = |x: f64, z: f64, q: &mut Vec<f64>| -> Result<Vector3<f64>, LegIkError> {
        let pelvis = Isometry3::translation(x, 0.0, z);
        ik.solve(Side::Right, &pelvis, &right, q)?;
        ik.solve(Side::Left, &pelvis, &left, q)?;
        Ok(model.com(&model.stance(&pelvis, q)))
    };
    let g = &ik.legs[1];
    let reach = g.thigh + g.shank;
    let dy = half_width - g.hip.y.abs();
    let mut x = 0.0;
    let mut z = 0.0;
    // The bent legs carry mass forward: alternate a bisection on the height (the CoM rises with
    // the pelvis) with a shift of the pelvis that puts the CoM back over the soles.
    for _ in 0..20 {
        let stretched =
            g.ankle_to_sole + (reach * reach - dy * dy - x * x).max(0.0).sqrt() - g.hip.z;
        let (mut lo, mut hi) = (stretched * 0.6, stretched - 1e-6);
        if com_at(x, lo, &mut q)?.z > com_height || com_at(x, hi, &mut q)?.z < com_height {
            return Err(LegIkError::OutOfReach {
                leg: "both",
                distance_m: com_height,
                reach_m: stretched,
            });
        }
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if com_at(x, mid, &mut q)?.z < com_height {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        z = 0.5 * (lo + hi);
        let com = com_at(x, z, &mut q)?;
        if com.x.abs() < 1e-12 {
            break;
        }
        x -= com.x;
    }
    com_at(x, z, &mut q)?;
    Ok((Isometry3::translation(x, 0.0, z), q))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Vector3;

    #[test]
    fn ik_inverts_forward_kinematics() {
        let model = RobotModel::builtin().expect("model");
        let n = model.dof_count();
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut rand = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut checked = 0;
        for _ in 0..500 {
            let mut q = vec![0.0; n];
            for (v, j) in q.iter_mut().zip(model.joints()) {
                // Stay off the limits so that IK's branch (knee bent forward) is the only one.
                *v = j.lower + (0.1 + 0.8 * rand()) * (j.upper - j.lower);
            }
            // Walking-like hip pitch and knee: the hip stays above the ankle.
            let knee = model.dof("r_knee").expect("knee");
            q[knee] = 0.2 + 1.6 * rand();
            let pitch = model.dof("r_hip_pitch").expect("pitch");
            q[pitch] = -1.0 + 1.4 * rand();
            let pelvis = Isometry3::new(
                Vector3::new(rand() - 0.5, rand() - 0.5, 0.8 + 0.2 * rand()),
                Vector3::new(0.3 * rand() - 0.15, 0.3 * rand() - 0.15, rand() * 3.0),
            );
            let s = model.stance(&pelvis, &q);
            let sole = s[model.link("r_sole").expect("sole")];
            let mut out = vec![0.0; n];
            leg_ik(&model, Side::Right, &pelvis, &sole, &mut out).expect("reachable");
            let s2 = model.stance(&pelvis, &out);
            let sole2 = s2[model.link("r_sole").expect("sole")];
            assert!((sole2.translation.vector - sole.translation.vector).norm() < 1e-9);
            assert!((sole2.rotation.inverse() * sole.rotation).angle() < 1e-9);
            for name in LEG_JOINTS {
                let d = model.dof(&format!("r_{name}")).expect("dof");
                assert_relative_eq!(out[d], q[d], epsilon = 1e-7);
            }
            checked += 1;
        }
        assert_eq!(checked, 500);
    }

    #[test]
    fn standing_posture_puts_the_com_at_the_asked_height() {
        let model = RobotModel::builtin().expect("model");
        let (pelvis, q) = stand(&model, 0.77, 0.11).expect("stand");
        let s = model.stance(&pelvis, &q);
        let com = model.com(&s);
        assert_relative_eq!(com.z, 0.77, epsilon = 1e-9);
        assert!(com.x.abs() < 1e-9 && com.y.abs() < 1e-9, "{com}");
        for side in ["r", "l"] {
            let sole = s[model.link(&format!("{side}_sole")).expect("sole")];
            assert!(sole.translation.z.abs() < 1e-9 && sole.rotation.angle() < 1e-9);
        }
        // A walking crouch: knees bent, not stretched, not folded.
        let knee = q[model.dof("r_knee").expect("knee")];
        assert!((0.3..1.5).contains(&knee), "knee {knee}");
        assert!(stand(&model, 1.2, 0.11).is_err());
    }

    #[test]
    fn unreachable_targets_are_errors() {
        let model = RobotModel::builtin().expect("model");
        let mut q = vec![0.0; model.dof_count()];
        let pelvis = Isometry3::translation(0.0, 0.0, 0.9);
        let far = Isometry3::translation(0.0, -0.1, -0.5);
        let e = leg_ik(&model, Side::Right, &pelvis, &far, &mut q).expect_err("too far");
        assert!(matches!(e, LegIkError::OutOfReach { .. }), "{e}");
        // Crossing the legs far to the other side needs more hip roll than allowed.
        let crossed = Isometry3::translation(0.0, 0.5, 0.3);
        let e = leg_ik(&model, Side::Right, &pelvis, &crossed, &mut q).expect_err("limit");
        assert!(matches!(e, LegIkError::JointLimit { .. }), "{e}");
        assert!(q.iter().all(|&v| v == 0.0), "q untouched on error");
    }
}
