//! The kinematic tree read from the URDF, forward kinematics, Jacobians and the whole-body CoM.

use nalgebra::{DMatrix, Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

/// Why a URDF cannot be used as the robot model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The XML does not parse as URDF.
    #[error("URDF does not parse: {0}")]
    Parse(String),
    /// The URDF parses but is not a model this crate can use.
    #[error("URDF {what}")]
    Invalid {
        /// What is wrong, naming the link or joint.
        what: String,
    },
}

fn invalid(what: impl Into<String>) -> ModelError {
    ModelError::Invalid { what: what.into() }
}

/// One rigid body of the tree.
#[derive(Debug, Clone)]
pub struct Link {
    /// URDF name.
    pub name: String,
    /// Mass \[kg\] (0 for a massless frame such as a sensor mount).
    pub mass: f64,
    /// Centre of mass in the link frame \[m\].
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass, in the link frame [kg m^2].
    pub inertia: Matrix3<f64>,
    /// Index of the joint that connects this link to its parent (`None` for the base).
    pub parent_joint: Option<usize>,
    /// Collision shapes in the link frame.
    pub collisions: Vec<Collision>,
}

/// A collision shape of a link.
#[derive(Debug, Clone)]
pub struct Collision {
    /// Pose of the shape in the link frame.
    pub origin: Isometry3<f64>,
    /// The shape.
    pub shape: Shape,
}

/// Collision shape geometry.
#[derive(Debug, Clone, Copy)]
pub enum Shape {
    /// Box with full side lengths \[m\].
    Box([f64; 3]),
    /// Cylinder along the local z axis: radius and length \[m\].
    Cylinder {
        /// Radius \[m\].
        radius: f64,
        /// Length \[m\].
        length: f64,
    },
}

/// Joint between two links.
#[derive(Debug, Clone)]
pub struct Joint {
    /// URDF name.
    pub name: String,
    /// Parent link index.
    pub parent: usize,
    /// Child link index.
    pub child: usize,
    /// Pose of the joint frame in the parent link frame at zero position.
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame (revolute joints).
    pub axis: Unit<Vector3<f64>>,
    /// Index into the joint-position vector, `None` for a fixed joint.
    pub dof: Option<usize>,
    /// Position limits \[rad\].
    pub lower: f64,
    /// Position limits \[rad\].
    pub upper: f64,
    /// Torque limit [N m].
    pub effort: f64,
    /// Velocity limit [rad/s].
    pub velocity: f64,
    /// Viscous damping of the joint [N m s/rad].
    pub damping: f64,
}

/// The robot: links in depth-first order (every parent before its children), the base first.
#[derive(Debug, Clone)]
pub struct RobotModel {
    /// Robot name from the URDF.
    pub name: String,
    links: Vec<Link>,
    joints: Vec<Joint>,
    /// Indices into `joints` of the actuated (revolute) joints, in dof order.
    dofs: Vec<usize>,
    total_mass: f64,
}

/// Pose of every link in the world for one configuration.
pub type Stance = Vec<Isometry3<f64>>;

fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = *p.xyz;
    let [r, pi, ya] = *p.rpy;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, ya),
    )
}

impl RobotModel {
    /// The compiled-in robot ([`crate::URDF`]).
    ///
    /// # Errors
    /// Only if the shipped URDF is broken, which the crate's tests rule out.
    pub fn builtin() -> Result<Self, ModelError> {
        Self::from_urdf_str(crate::URDF)
    }

    /// Reads a URDF with one floating base, revolute and fixed joints.
    ///
    /// # Errors
    /// [`ModelError`] naming the link or joint that is not usable.
    pub fn from_urdf_str(xml: &str) -> Result<Self, ModelError> {
        let robot = urdf_rs::read_from_string(xml).map_err(|e| ModelError::Parse(e.to_string()))?;
        let children: std::collections::HashSet<&str> =
            robot.joints.iter().map(|j| j.child.link.as_str()).collect();
        let roots: Vec<&urdf_rs::Link> = robot
            .links
            .iter()
            .filter(|l| !children.contains(l.name.as_str()))
            .collect();
        let [root] = roots.as_slice() else {
            return Err(invalid(format!(
                "must have exactly one root link, has {}",
                roots.len()
            )));
        };
        let mut links: Vec<Link> = Vec::with_capacity(robot.links.len());
        let mut joints: Vec<Joint> = Vec::with_capacity(robot.joints.len());
        let mut dofs = Vec::new();
        let convert_link = |l: &urdf_rs::Link, parent_joint| -> Result<Link, ModelError> {
            let i = &l.inertial;
            if !(i.mass.value >= 0.0 && i.mass.value.is_finite()) {
                return Err(invalid(format!(
                    "link {}: mass must be finite and >= 0",
                    l.name
                )));
            }
            if pose(&i.origin).rotation.angle() > 1e-12 {
                return Err(invalid(format!(
                    "link {}: inertial origin must not be rotated",
                    l.name
                )));
            }
            let t = &i.inertia;
            let inertia = Matrix3::new(
                t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz,
            );
            let collisions = l
                .collision
                .iter()
                .map(|c| {
                    let shape = match &c.geometry {
                        urdf_rs::Geometry::Box { size } => Shape::Box(**size),
                        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
                            radius: *radius,
                            length: *length,
                        },
                        other => {
                            return Err(invalid(format!(
                                "link {}: collision geometry {other:?} is not supported (box, cylinder)",
                                l.name
                            )));
                        }
                    };
                    Ok(Collision {
                        origin: pose(&c.origin),
                        shape,
                    })
                })
                .collect::<Result<_, _>>()?;
            Ok(Link {
                name: l.name.clone(),
                mass: i.mass.value,
                com: Vector3::from(*i.origin.xyz),
                inertia,
                parent_joint,
                collisions,
            })
        };
        links.push(convert_link(root, None)?);
        // Depth-first from the root, children in file order: parents come before children and
        // each leg's joints stay together (hip to ankle), the order of the joint vector.
        let children_of = |name: &str| -> Vec<&urdf_rs::Joint> {
            robot
                .joints
                .iter()
                .filter(|j| j.parent.link == name)
                .collect()
        };
        let mut stack: Vec<(&urdf_rs::Joint, usize)> = children_of(&root.name)
            .into_iter()
            .rev()
            .map(|j| (j, 0))
            .collect();
        if robot.joints.len() > robot.links.len() {
            return Err(invalid("has more joints than links (a loop)"));
        }
        while let Some((j, next)) = stack.pop() {
            {
                let child = robot
                    .links
                    .iter()
                    .find(|l| l.name == j.child.link)
                    .ok_or_else(|| {
                        invalid(format!(
                            "joint {}: child link {} does not exist",
                            j.name, j.child.link
                        ))
                    })?;
                let dof = match j.joint_type {
                    urdf_rs::JointType::Revolute => {
                        dofs.push(joints.len());
                        Some(dofs.len() - 1)
                    }
                    urdf_rs::JointType::Fixed => None,
                    ref other => {
                        return Err(invalid(format!(
                            "joint {}: type {other:?} is not supported (revolute, fixed)",
                            j.name
                        )));
                    }
                };
                let axis = Vector3::from(*j.axis.xyz);
                let axis = Unit::try_new(axis, 1e-9)
                    .ok_or_else(|| invalid(format!("joint {}: axis is zero", j.name)))?;
                if dof.is_some() && !(j.limit.lower < j.limit.upper && j.limit.effort > 0.0) {
                    return Err(invalid(format!(
                        "joint {}: needs lower < upper and effort > 0",
                        j.name
                    )));
                }
                let child_index = links.len();
                links.push(convert_link(child, Some(joints.len()))?);
                joints.push(Joint {
                    name: j.name.clone(),
                    parent: next,
                    child: child_index,
                    origin: pose(&j.origin),
                    axis,
                    dof,
                    lower: j.limit.lower,
                    upper: j.limit.upper,
                    effort: j.limit.effort,
                    velocity: j.limit.velocity,
                    damping: j.dynamics.as_ref().map_or(0.0, |d| d.damping),
                });
                if links.len() > robot.links.len() {
                    return Err(invalid("has a link with two parents"));
                }
                stack.extend(
                    children_of(&child.name)
                        .into_iter()
                        .rev()
                        .map(|c| (c, child_index)),
                );
            }
        }
        if links.len() != robot.links.len() {
            return Err(invalid("has links not connected to the root"));
        }
        let total_mass = links.iter().map(|l| l.mass).sum();
        Ok(Self {
            name: robot.name,
            links,
            joints,
            dofs,
            total_mass,
        })
    }

    /// All links, the base first, parents before children.
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    /// All joints (fixed ones included), in the order their child links appear.
    pub fn all_joints(&self) -> &[Joint] {
        &self.joints
    }

    /// The actuated joints in dof order.
    pub fn joints(&self) -> impl ExactSizeIterator<Item = &Joint> + '_ {
        self.dofs.iter().map(|&j| &self.joints[j])
    }

    /// Number of actuated joints.
    pub fn dof_count(&self) -> usize {
        self.dofs.len()
    }

    /// The dof index of the actuated joint `name`.
    pub fn dof(&self, name: &str) -> Option<usize> {
        self.joints().position(|j| j.name == name)
    }

    /// Index into [`Self::all_joints`] of the joint that moves dof `dof`.
    pub fn dof_joint(&self, dof: usize) -> Option<usize> {
        self.dofs.get(dof).copied()
    }

    /// The index of link `name`.
    pub fn link(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// Total mass \[kg\].
    pub fn total_mass(&self) -> f64 {
        self.total_mass
    }

    /// World pose of every link for base pose `base` and joint positions `q` (dof order).
    ///
    /// # Panics
    /// If `q` does not hold [`Self::dof_count`] values (a programming error, not input).
    pub fn forward(&self, base: &Isometry3<f64>, q: &[f64], out: &mut Stance) {
        assert_eq!(q.len(), self.dofs.len(), "joint vector length");
        out.clear();
        out.push(*base);
        for j in &self.joints {
            let mut local = j.origin;
            if let Some(d) = j.dof {
                local *= UnitQuaternion::from_axis_angle(&j.axis, q[d]);
            }
            out.push(out[j.parent] * local);
        }
    }

    /// [`Self::forward`] into a new vector.
    pub fn stance(&self, base: &Isometry3<f64>, q: &[f64]) -> Stance {
        let mut out = Vec::with_capacity(self.links.len());
        self.forward(base, q, &mut out);
        out
    }

    /// Whole-body centre of mass in the world.
    pub fn com(&self, stance: &Stance) -> Vector3<f64> {
        let mut sum = Vector3::zeros();
        for (l, x) in self.links.iter().zip(stance) {
            sum += l.mass * (x * Point3::from(l.com)).coords;
        }
        sum / self.total_mass
    }

    fn ancestors(&self, mut link: usize) -> Vec<usize> {
        let mut chain = Vec::new();
        while let Some(j) = self.links[link].parent_joint {
            chain.push(j);
            link = self.joints[j].parent;
        }
        chain
    }

    /// Geometric Jacobian (6 x (6 + dofs)) of a point fixed to `link`, given in the world:
    /// rows linear then angular velocity in the world; columns base linear velocity (world),
    /// base angular velocity (world), then the joint rates.
    pub fn point_jacobian(
        &self,
        stance: &Stance,
        link: usize,
        point: &Vector3<f64>,
    ) -> DMatrix<f64> {
        let n = self.dofs.len();
        let mut jac = DMatrix::zeros(6, 6 + n);
        let base = stance[0].translation.vector;
        for k in 0..3 {
            jac[(k, k)] = 1.0;
            jac[(k + 3, k + 3)] = 1.0;
        }
        // Base rotation moves the point about the base origin: v = w x (p - p_base).
        let r = point - base;
        let skew = r.cross_matrix();
        for a in 0..3 {
            for b in 0..3 {
                jac[(a, 3 + b)] = -skew[(a, b)];
            }
        }
        for ji in self.ancestors(link) {
            let j = &self.joints[ji];
            let Some(d) = j.dof else { continue };
            // The child link frame is the joint frame (URDF), so the axis turns with it.
            let frame = stance[j.child];
            let axis = frame.rotation * j.axis.into_inner();
            let lin = axis.cross(&(point - frame.translation.vector));
            for k in 0..3 {
                jac[(k, 6 + d)] = lin[k];
                jac[(k + 3, 6 + d)] = axis[k];
            }
        }
        jac
    }

    /// Jacobian (3 x (6 + dofs)) of the whole-body centre of mass, same columns as
    /// [`Self::point_jacobian`].
    pub fn com_jacobian(&self, stance: &Stance) -> DMatrix<f64> {
        let n = self.dofs.len();
        let mut jac = DMatrix::zeros(3, 6 + n);
        for (i, l) in self.links.iter().enumerate() {
            if l.mass == 0.0 {
                continue;
            }
            let c = (stance[i] * Point3::from(l.com)).coords;
            let jl = self.point_jacobian(stance, i, &c);
            jac += jl.rows(0, 3) * (l.mass / self.total_mass);
        }
        jac
    }

    /// Clamps `q` into the joint limits and reports whether it had to.
    pub fn clamp_to_limits(&self, q: &mut [f64]) -> bool {
        let mut clamped = false;
        for (v, j) in q.iter_mut().zip(self.joints()) {
            let c = v.clamp(j.lower, j.upper);
            clamped |= c != *v;
            *v = c;
        }
        clamped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn model() -> RobotModel {
        RobotModel::builtin().expect("shipped URDF")
    }

    #[test]
    fn what_a_viewer_draws_is_what_the_simulator_collides() {
        let urdf = urdf_rs::read_from_string(crate::URDF).expect("URDF");
        for l in &urdf.links {
            let shapes = |g: Vec<(&urdf_rs::Pose, &urdf_rs::Geometry)>| format!("{g:?}");
            let visual = l.visual.iter().map(|v| (&v.origin, &v.geometry)).collect();
            let collision = l
                .collision
                .iter()
                .map(|c| (&c.origin, &c.geometry))
                .collect();
            assert_eq!(shapes(visual), shapes(collision), "link {}", l.name);
        }
    }

    #[test]
    fn shipped_robot_is_hubo_sized() {
        let m = model();
        assert_relative_eq!(m.total_mass(), 83.0, epsilon = 1e-9);
        assert_eq!(m.dof_count(), 13);
        // Depth-first: the waist, then each leg from hip to ankle.
        let names: Vec<&str> = m.joints().map(|j| j.name.as_str()).collect();
        assert_eq!(&names[..3], &["waist_yaw", "r_hip_yaw", "r_hip_roll"]);
        assert_eq!(names[6], "r_ankle_roll");
        assert_eq!(names[12], "l_ankle_roll");
        for name in ["r_hip_yaw", "l_ankle_roll", "waist_yaw"] {
            assert!(m.dof(name).is_some(), "{name}");
        }
        // Standing straight, the top of the torso is at about 1.73 m.
        let q = vec![0.0; m.dof_count()];
        let s = m.stance(&Isometry3::identity(), &q);
        let sole = s[m.link("r_sole").expect("r_sole")].translation.z;
        let torso = m.link("torso").expect("torso");
        let c = &m.links()[torso].collisions[0];
        let Shape::Box([_, _, height]) = c.shape else {
            panic!("torso collision is a box")
        };
        let top = (s[torso] * c.origin).translation.z + height / 2.0;
        assert_relative_eq!(top - sole, 1.73, epsilon = 0.01);
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let m = model();
        let n = m.dof_count();
        let q: Vec<f64> = (0..n).map(|i| 0.1 * ((i as f64) * 1.3).sin()).collect();
        let base = Isometry3::new(Vector3::new(0.1, -0.2, 0.9), Vector3::new(0.05, -0.1, 0.2));
        let s = m.stance(&base, &q);
        let foot = m.link("l_sole").expect("l_sole");
        let p = s[foot].translation.vector;
        let jac = m.point_jacobian(&s, foot, &p);
        let jc = m.com_jacobian(&s);
        let h = 1e-6;
        for d in 0..n {
            let mut qp = q.clone();
            qp[d] += h;
            let sp = m.stance(&base, &qp);
            let dp = (sp[foot].translation.vector - p) / h;
            let dc = (m.com(&sp) - m.com(&s)) / h;
            for k in 0..3 {
                assert_relative_eq!(jac[(k, 6 + d)], dp[k], epsilon = 1e-5);
                assert_relative_eq!(jc[(k, 6 + d)], dc[k], epsilon = 1e-5);
            }
            let rot = (sp[foot].rotation * s[foot].rotation.inverse()).scaled_axis() / h;
            for k in 0..3 {
                assert_relative_eq!(jac[(k + 3, 6 + d)], rot[k], epsilon = 1e-5);
            }
        }
        // Base rotation about world z.
        let tilt = Isometry3::rotation(Vector3::new(0.0, 0.0, h));
        let sp = m.stance(&(tilt * base), &q);
        let dp = (sp[foot].translation.vector - p) / h;
        // (tilt about the world origin also translates the base; remove that part.)
        let dbase = (sp[0].translation.vector - base.translation.vector) / h;
        for k in 0..3 {
            assert_relative_eq!(jac[(k, 5)], dp[k] - dbase[k], epsilon = 1e-5);
        }
    }

    #[test]
    fn bad_urdf_names_the_problem() {
        let e =
            RobotModel::from_urdf_str("<robot name='x'><link name='a'/><link name='b'/></robot>")
                .expect_err("two roots");
        assert!(e.to_string().contains("exactly one root"), "{e}");
        let bad_joint = "<robot name='x'><link name='a'/><link name='b'/>\
            <joint name='j' type='prismatic'><parent link='a'/><child link='b'/>\
            <limit lower='0' upper='1' effort='1' velocity='1'/></joint></robot>";
        let e = RobotModel::from_urdf_str(bad_joint).expect_err("prismatic");
        assert!(e.to_string().contains("joint j"), "{e}");
        assert!(RobotModel::from_urdf_str("<robot").is_err());
    }
}
