//! The MJCF model of the robot for MuJoCo, written from the [`RobotModel`] so that the simulator
//! and the controller share one description. Every URDF link becomes a body (fixed joints weld it
//! to its parent) with a site at its origin named like the link; every actuated joint becomes a
//! hinge driven by a torque motor named like the joint.

use crate::model::{RobotModel, Shape};
use nalgebra::Isometry3;
use std::fmt::Write;

/// What the MJCF needs beyond the URDF.
#[derive(Debug, Clone)]
pub struct MjcfOptions {
    /// Physics step \[s\].
    pub timestep_s: f64,
    /// Reflected rotor inertia per dof (in the model's dof order) [kg m^2].
    pub armature: Vec<f64>,
    /// Sliding friction coefficient between soles and ground.
    pub friction: f64,
    /// Extra MJCF put into the world body (debris, markers).
    pub world_extra: String,
}

fn fmt_pose(out: &mut String, x: &Isometry3<f64>) {
    let t = x.translation.vector;
    let q = x.rotation;
    // `{:?}` prints the shortest text that reads back to the same f64.
    let _ = write!(
        out,
        r#" pos="{:?} {:?} {:?}" quat="{:?} {:?} {:?} {:?}""#,
        t.x, t.y, t.z, q.w, q.i, q.j, q.k
    );
}

/// Writes the MJCF text of `model`. Sensors: gyro and accelerometer at the `imu` link, force and
/// torque at each `<side>_foot` link (the F/T sensors between ankle and foot), and the whole-body
/// CoM velocity (`com_velocity`, ground truth).
pub fn to_mjcf(model: &RobotModel, options: &MjcfOptions) -> String {
    let links = model.links();
    let joints = model.all_joints();
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
    for j in joints {
        children[j.parent].push(j.child);
    }
    let mut out = String::new();
    let _ = writeln!(out, r#"<mujoco model="{}">"#, model.name);
    out.push_str(
        "  <compiler angle=\"radian\" inertiafromgeom=\"false\" autolimits=\"true\" boundmass=\"0\" boundinertia=\"0\"/>\n",
    );
    let _ = writeln!(
        out,
        r#"  <option timestep="{:?}" integrator="implicitfast" cone="elliptic"/>"#,
        options.timestep_s
    );
    let _ = writeln!(
        out,
        "  <default>\n    <geom contype=\"1\" conaffinity=\"0\" condim=\"3\" friction=\"{:?} 0.005 0.0001\" rgba=\"0.6 0.6 0.7 1\"/>\n  </default>",
        options.friction
    );
    out.push_str("  <worldbody>\n");
    out.push_str(
        "    <geom name=\"floor\" type=\"plane\" size=\"0 0 1\" contype=\"0\" conaffinity=\"1\" rgba=\"0.8 0.8 0.8 1\"/>\n",
    );
    out.push_str(&options.world_extra);
    // Depth-first, as MJCF nests bodies.
    let mut stack: Vec<(usize, usize)> = vec![(0, 0)];
    let mut open: Vec<usize> = Vec::new();
    while let Some((link, depth)) = stack.pop() {
        while open.len() > depth {
            open.pop();
            let _ = writeln!(out, "{}</body>", "  ".repeat(open.len() + 2));
        }
        let indent = "  ".repeat(depth + 2);
        let l = &links[link];
        let _ = write!(out, r#"{indent}<body name="{}""#, l.name);
        match l.parent_joint {
            Some(ji) => fmt_pose(&mut out, &joints[ji].origin),
            None => fmt_pose(&mut out, &Isometry3::identity()),
        }
        out.push_str(">\n");
        let inner = format!("{indent}  ");
        match l.parent_joint {
            None => {
                let _ = writeln!(out, r#"{inner}<freejoint name="base"/>"#);
            }
            Some(ji) => {
                let j = &joints[ji];
                if let Some(d) = j.dof {
                    let a = j.axis;
                    let _ = writeln!(
                        out,
                        r#"{inner}<joint name="{}" type="hinge" axis="{:?} {:?} {:?}" range="{:?} {:?}" armature="{:?}" damping="{:?}" actuatorfrcrange="{:?} {:?}"/>"#,
                        j.name,
                        a.x,
                        a.y,
                        a.z,
                        j.lower,
                        j.upper,
                        options.armature.get(d).copied().unwrap_or(0.0),
                        j.damping,
                        -j.effort,
                        j.effort
                    );
                }
            }
        }
        if l.mass > 0.0 {
            let i = &l.inertia;
            let _ = writeln!(
                out,
                r#"{inner}<inertial pos="{:?} {:?} {:?}" mass="{:?}" fullinertia="{:?} {:?} {:?} {:?} {:?} {:?}"/>"#,
                l.com.x,
                l.com.y,
                l.com.z,
                l.mass,
                i[(0, 0)],
                i[(1, 1)],
                i[(2, 2)],
                i[(0, 1)],
                i[(0, 2)],
                i[(1, 2)]
            );
        }
        for (k, c) in l.collisions.iter().enumerate() {
            let _ = write!(out, r#"{inner}<geom name="{}_{k}""#, l.name);
            match c.shape {
                Shape::Box([x, y, z]) => {
                    let _ = write!(
                        out,
                        r#" type="box" size="{:?} {:?} {:?}""#,
                        x / 2.0,
                        y / 2.0,
                        z / 2.0
                    );
                }
                Shape::Cylinder { radius, length } => {
                    let _ = write!(
                        out,
                        r#" type="cylinder" size="{radius:?} {:?}""#,
                        length / 2.0
                    );
                }
            }
            fmt_pose(&mut out, &c.origin);
            out.push_str(" mass=\"0\"/>\n");
        }
        let _ = writeln!(out, r#"{inner}<site name="{}" size="0.005"/>"#, l.name);
        open.push(link);
        for &c in children[link].iter().rev() {
            stack.push((c, depth + 1));
        }
    }
    while open.pop().is_some() {
        let _ = writeln!(out, "{}</body>", "  ".repeat(open.len() + 2));
    }
    out.push_str("  </worldbody>\n  <actuator>\n");
    for j in model.joints() {
        let _ = writeln!(
            out,
            r#"    <motor name="{0}" joint="{0}" ctrlrange="{1:?} {2:?}"/>"#,
            j.name, -j.effort, j.effort
        );
    }
    out.push_str("  </actuator>\n  <sensor>\n");
    if model.link("imu").is_some() {
        out.push_str("    <gyro name=\"imu_gyro\" site=\"imu\"/>\n    <accelerometer name=\"imu_accel\" site=\"imu\"/>\n");
    }
    for side in ["r", "l"] {
        let foot = format!("{side}_foot");
        if model.link(&foot).is_some() {
            let _ = writeln!(
                out,
                "    <force name=\"{side}_ft_force\" site=\"{foot}\"/>\n    <torque name=\"{side}_ft_torque\" site=\"{foot}\"/>"
            );
        }
    }
    let _ = writeln!(
        out,
        "    <subtreelinvel name=\"com_velocity\" body=\"{}\"/>",
        links[0].name
    );
    out.push_str("  </sensor>\n</mujoco>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_link_and_actuated_joint_appears_once() {
        let model = RobotModel::builtin().expect("model");
        let xml = to_mjcf(
            &model,
            &MjcfOptions {
                timestep_s: 0.001,
                armature: vec![0.1; model.dof_count()],
                friction: 1.0,
                world_extra: String::new(),
            },
        );
        for l in model.links() {
            assert_eq!(
                xml.matches(&format!("<body name=\"{}\"", l.name)).count(),
                1,
                "{}",
                l.name
            );
        }
        assert_eq!(xml.matches("type=\"hinge\"").count(), model.dof_count());
        assert_eq!(xml.matches("<motor ").count(), model.dof_count());
        assert_eq!(
            xml.matches("<body ").count(),
            xml.matches("</body>").count()
        );
    }
}
