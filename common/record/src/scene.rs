//! What a viewer draws, derived from the stack's samples in the ROS 2 types that viewers read: the
//! robot's transform tree (`tf2_msgs/msg/TFMessage`) and the paper's quantities as markers
//! (`visualization_msgs/msg/MarkerArray`). Foxglove's 3-D panel builds the robot from the log's
//! URDF ([`ROBOT_DESCRIPTION_TOPIC`]) and places its links with these transforms.
//!
//! Frames: [`WORLD_FRAME`] is the estimator's (leg odometry; the simulator's world in a
//! simulated run, up to the estimate's drift); each URDF link is a frame of its own name, below
//! its parent link; [`TRUTH_FRAME`] is the simulator's true pelvis, beside the estimated one.

use capstep_msg::{
    CdrWriter, Header, JointState, MAX_PLAN_FOOTHOLDS, PatternPlan, SimTruth, StateEstimate,
};
use capstep_robot::{RobotModel, Shape, Stance};
use nalgebra::{Isometry3, Point3, Quaternion, UnitQuaternion, Vector3};

use crate::TimeBase;

/// The channel that carries the robot's URDF ([`capstep_robot::URDF`]) as ROS 2
/// `std_msgs/msg/String`: a viewer (Foxglove's 3-D panel) builds the robot from it. A log has it
/// once, with its first message.
pub const ROBOT_DESCRIPTION_TOPIC: &str = "/robot_description";
/// MCAP schema name of [`ROBOT_DESCRIPTION_TOPIC`].
pub const ROBOT_DESCRIPTION_SCHEMA_NAME: &str = "std_msgs/msg/String";
/// Its `ros2msg` schema.
pub const ROBOT_DESCRIPTION_SCHEMA: &str = "string data";

/// The robot's URDF as the CDR of a `std_msgs/msg/String`.
pub fn robot_description() -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.put_str(capstep_robot::URDF);
    w.bytes().to_vec()
}

/// Topic of the transforms.
pub const TF_TOPIC: &str = "/tf";
/// Topic of the markers.
pub const MARKERS_TOPIC: &str = "/markers";
/// The fixed frame: the estimator's.
pub const WORLD_FRAME: &str = "world";
/// The simulator's true pelvis.
pub const TRUTH_FRAME: &str = "sim/pelvis";
/// How often the recorder writes transforms and markers [ticks of 1 ms]: 100 Hz.
pub const SCENE_PERIOD_TICKS: u64 = 10;

/// MCAP schema name of [`TF_TOPIC`].
pub const TF_SCHEMA_NAME: &str = "tf2_msgs/msg/TFMessage";
/// MCAP schema name of [`MARKERS_TOPIC`].
pub const MARKERS_SCHEMA_NAME: &str = "visualization_msgs/msg/MarkerArray";

const SEPARATOR: &str =
    "================================================================================\n";

const TIME: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
const HEADER: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
const VECTOR3: &str = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION: &str =
    "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
const POINT: &str = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n";

/// The `ros2msg` schema of `tf2_msgs/msg/TFMessage`, with its nested types.
pub fn tf_schema() -> String {
    [
        "geometry_msgs/TransformStamped[] transforms\n",
        "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n\
         geometry_msgs/Transform transform\n",
        HEADER,
        TIME,
        "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n\
         geometry_msgs/Quaternion rotation\n",
        VECTOR3,
        QUATERNION,
    ]
    .join(SEPARATOR)
}

/// The `ros2msg` schema of `visualization_msgs/msg/MarkerArray` (the marker of ROS 2 Humble),
/// with its nested types.
pub fn markers_schema() -> String {
    [
        "visualization_msgs/Marker[] markers\n",
        "MSG: visualization_msgs/Marker\n\
         int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n\
         int32 ADD=0\nint32 DELETE=2\n\
         std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
         geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
         builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n\
         std_msgs/ColorRGBA[] colors\nstring text\nstring mesh_resource\n\
         bool mesh_use_embedded_materials\n",
        HEADER,
        TIME,
        "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\n\
         geometry_msgs/Quaternion orientation\n",
        POINT,
        QUATERNION,
        VECTOR3,
        "MSG: std_msgs/ColorRGBA\nfloat32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
        "MSG: builtin_interfaces/Duration\nint32 sec\nuint32 nanosec\n",
    ]
    .join(SEPARATOR)
}

/// Why a scene cannot be built for a robot model.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The robot model does not load.
    #[error(transparent)]
    Model(#[from] capstep_robot::ModelError),
    /// The model lacks a link the scene draws.
    #[error("the robot model has no link {0}")]
    MissingLink(&'static str),
    /// The foot's first collision shape is not the sole's box.
    #[error("link {0}: its first collision shape is not a box (the sole)")]
    NoSole(&'static str),
}

/// Marker types and actions of `visualization_msgs/Marker`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
enum Kind {
    Arrow = 0,
    Cube = 1,
    Sphere = 2,
    Cylinder = 3,
    LineStrip = 4,
}

const ADD: i32 = 0;
const DELETE: i32 = 2;

type Rgba = [f32; 4];
const COM: Rgba = [0.15, 0.35, 0.95, 1.0];
const CP: Rgba = [0.9, 0.1, 0.1, 1.0];
const CP_REF: Rgba = [1.0, 0.6, 0.1, 1.0];
const ZMP: Rgba = [0.1, 0.75, 0.2, 1.0];
const SUPPORT: Rgba = [0.95, 0.85, 0.1, 1.0];
const FOOTHOLD_REF: Rgba = [0.7, 0.7, 0.7, 0.4];
const FOOTHOLD: Rgba = [0.1, 0.8, 0.85, 0.6];
const PUSH: Rgba = [0.85, 0.1, 0.85, 1.0];
const DEBRIS: Rgba = [0.7, 0.4, 0.2, 1.0];

/// Length of the push arrow per newton [m/N]: the paper's 130 N push is 0.65 m long.
const PUSH_M_PER_N: f64 = 0.005;

/// One marker, before encoding.
struct Marker {
    ns: &'static str,
    id: i32,
    kind: Kind,
    action: i32,
    pose: Isometry3<f64>,
    scale: [f64; 3],
    color: Rgba,
    points: Vec<[f64; 3]>,
}

impl Marker {
    fn at(
        ns: &'static str,
        id: i32,
        kind: Kind,
        p: [f64; 3],
        scale: [f64; 3],
        color: Rgba,
    ) -> Self {
        Self {
            ns,
            id,
            kind,
            action: ADD,
            pose: Isometry3::translation(p[0], p[1], p[2]),
            scale,
            color,
            points: Vec::new(),
        }
    }

    /// The same marker turned by `yaw` about z.
    fn turned(mut self, yaw: f64) -> Self {
        self.pose.rotation = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        self
    }

    fn line(ns: &'static str, points: Vec<[f64; 3]>, width: f64, color: Rgba) -> Self {
        Self {
            points,
            ..Self::at(ns, 0, Kind::LineStrip, [0.0; 3], [width, 0.0, 0.0], color)
        }
    }

    fn delete(ns: &'static str, id: i32, kind: Kind) -> Self {
        Self {
            action: DELETE,
            ..Self::at(ns, id, kind, [0.0; 3], [0.0; 3], [0.0; 4])
        }
    }
}

/// Builds the transforms and markers of a robot, reusing its buffers.
pub struct Scene {
    model: RobotModel,
    stance: Stance,
    q: Vec<f64>,
    /// Sole frames, left then right (the estimate's order).
    soles: [usize; 2],
    /// Sole length and width \[m\].
    sole: [f64; 2],
    /// The newest samples offered ([`Self::offer`]).
    newest: Newest,
    /// The headers of the joint sample and the estimate `stance` was placed from.
    placed: Option<(Header, Header)>,
    cdr: CdrWriter,
}

/// The newest sample of each topic a scene is drawn from, where there is one.
#[derive(Debug, Clone, Copy, Default)]
struct Newest {
    joints: Option<JointState>,
    estimate: Option<StateEstimate>,
    plan: Option<PatternPlan>,
    truth: Option<SimTruth>,
}

impl std::fmt::Debug for Scene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scene")
            .field("robot", &self.model.name)
            .finish_non_exhaustive()
    }
}

impl Scene {
    /// The scene of the robot whose URDF every log carries ([`capstep_robot::URDF`]).
    ///
    /// # Errors
    /// As [`Self::new`].
    pub fn builtin() -> Result<Self, SceneError> {
        Self::new(RobotModel::builtin()?)
    }

    /// The scene of `model`: its soles are the links `l_sole` and `r_sole`, of the size of the
    /// first collision box of `r_foot`.
    ///
    /// # Errors
    /// [`SceneError`] when the model lacks those.
    pub fn new(model: RobotModel) -> Result<Self, SceneError> {
        let link = |name: &'static str| model.link(name).ok_or(SceneError::MissingLink(name));
        let soles = [link("l_sole")?, link("r_sole")?];
        let foot = link("r_foot")?;
        let Some(Shape::Box([length, width, _])) =
            model.links()[foot].collisions.first().map(|c| c.shape)
        else {
            return Err(SceneError::NoSole("r_foot"));
        };
        Ok(Self {
            q: vec![0.0; model.dof_count()],
            stance: Vec::new(),
            model,
            soles,
            sole: [length, width],
            newest: Newest::default(),
            placed: None,
            cdr: CdrWriter::new(),
        })
    }

    /// Takes the newest sample of each topic a step brought (`None`: none came, the one held
    /// stays).
    pub fn offer(
        &mut self,
        joints: Option<&JointState>,
        estimate: Option<&StateEstimate>,
        plan: Option<&PatternPlan>,
        truth: Option<&SimTruth>,
    ) {
        let n = &mut self.newest;
        n.joints = joints.copied().or(n.joints);
        n.estimate = estimate.copied().or(n.estimate);
        n.plan = plan.copied().or(n.plan);
        n.truth = truth.copied().or(n.truth);
    }

    /// Places every link at the estimated pelvis pose with the measured joints; false (and
    /// nothing placed) when the sample does not hold every joint.
    fn place(&mut self, joints: &JointState, estimate: &StateEstimate) -> bool {
        let n = self.model.dof_count();
        if joints.count as usize != n || n > joints.position.len() {
            return false;
        }
        // The transforms and the markers of a moment place the same samples: once.
        let key = (joints.header, estimate.header);
        if self.placed == Some(key) {
            return true;
        }
        self.q.copy_from_slice(&joints.position[..n]);
        let base = pose(estimate.base_pos, estimate.base_orientation);
        self.model.forward(&base, &self.q, &mut self.stance);
        self.placed = Some(key);
        true
    }

    /// The `tf2_msgs/msg/TFMessage` of the newest samples, CDR: [`WORLD_FRAME`] to the pelvis
    /// from the estimate, each link from its parent through its joint (fixed joints included)
    /// from the joint sample, [`WORLD_FRAME`] to [`TRUTH_FRAME`] from the simulator's truth if
    /// there is one. Each transform is stamped with its source sample's stamp on the epoch of
    /// `base`. `None` before a joint sample and an estimate, or when the joint sample does not
    /// hold every joint of the model.
    pub fn transforms(&mut self, base: TimeBase) -> Option<&[u8]> {
        let Newest {
            joints: Some(joints),
            estimate: Some(estimate),
            truth,
            ..
        } = self.newest
        else {
            return None;
        };
        let truth = truth.as_ref();
        if !self.place(&joints, &estimate) {
            return None;
        }
        let links = self.model.links();
        let joints_stamp = base.unix(joints.header.stamp_ns);
        let w = &mut self.cdr;
        w.reset();
        w.put_len(1 + self.model.all_joints().len() + usize::from(truth.is_some()));
        put_transform(
            w,
            base.unix(estimate.header.stamp_ns),
            WORLD_FRAME,
            &links[0].name,
            &self.stance[0],
        );
        for j in self.model.all_joints() {
            let local = self.stance[j.parent].inverse() * self.stance[j.child];
            put_transform(
                w,
                joints_stamp,
                &links[j.parent].name,
                &links[j.child].name,
                &local,
            );
        }
        if let Some(t) = truth {
            let p = pose(t.base_position, t.base_orientation);
            put_transform(
                w,
                base.unix(t.header.stamp_ns),
                WORLD_FRAME,
                TRUTH_FRAME,
                &p,
            );
        }
        Some(self.cdr.bytes())
    }

    /// The `visualization_msgs/msg/MarkerArray` of the newest samples, CDR, every marker in
    /// [`WORLD_FRAME`] and stamped `stamp_ns` (the stack's clock, on the epoch of `base`):
    ///
    /// | namespace | what | from |
    /// | --- | --- | --- |
    /// | `com` | centre of mass | estimate |
    /// | `cp` | capture point (eq. 15) | estimate |
    /// | `support` | support polygon: hull of the soles on the ground | estimate, joints |
    /// | `cp_ref` | reference capture point (eq. 15-17) | plan |
    /// | `zmp_des` | desired ZMP (eq. 20) | plan |
    /// | `zmp_plan` | the ZMP the plan commands over its horizon (eq. 1) | plan |
    /// | `foothold_ref` | the footstep planner's next footholds | plan |
    /// | `foothold` | the same footholds as adjusted (eq. 11) | plan |
    /// | `push` | the push on the pelvis, an arrow ending at it | truth |
    /// | `debris` | the obstacles on the ground | truth |
    ///
    /// The plan's quantities are moved into the estimator's frame by the plan's
    /// `support_offset`; a foothold or a push that is gone is deleted. Footholds are drawn along
    /// their soles.
    pub fn markers(&mut self, stamp_ns: u64, base: TimeBase) -> &[u8] {
        let view = self.newest;
        let mut markers = Vec::new();
        let mut ground = 0.0;
        if let (Some(e), Some(j)) = (&view.estimate, &view.joints) {
            markers.push(Marker::at(
                "com",
                0,
                Kind::Sphere,
                e.com_pos,
                [0.06; 3],
                COM,
            ));
            if self.place(j, e) {
                let (hull, z) = self.support(e.contact);
                ground = z;
                markers.push(Marker::line("support", hull, 0.006, SUPPORT));
            }
            markers.push(flat("cp", [e.cp[0], e.cp[1], ground], 0.04, CP));
        }
        if let Some(p) = &view.plan {
            let o = p.support_offset;
            let moved = |v: [f64; 2]| [v[0] + o[0], v[1] + o[1], ground];
            markers.push(flat("cp_ref", moved(p.cp_ref), 0.035, CP_REF));
            markers.push(flat("zmp_des", moved(p.zmp_des), 0.03, ZMP));
            let zmp: Vec<[f64; 3]> = planned_zmp(p).into_iter().map(moved).collect();
            markers.push(Marker::line("zmp_plan", zmp, 0.008, ZMP));
            let sole = [self.sole[0], self.sole[1], 0.004];
            for k in 0..MAX_PLAN_FOOTHOLDS {
                let id = k as i32;
                if k < p.foothold_count as usize {
                    let r = moved(p.foothold_ref[k]);
                    let t = moved(p.foothold_target[k]);
                    let yaw = p.foothold_yaw[k];
                    markers.push(
                        Marker::at("foothold_ref", id, Kind::Cube, r, sole, FOOTHOLD_REF)
                            .turned(yaw),
                    );
                    markers.push(
                        Marker::at("foothold", id, Kind::Cube, t, sole, FOOTHOLD).turned(yaw),
                    );
                } else {
                    markers.push(Marker::delete("foothold_ref", id, Kind::Cube));
                    markers.push(Marker::delete("foothold", id, Kind::Cube));
                }
            }
        }
        if let Some(t) = &view.truth {
            let f = Vector3::from(t.push_force);
            if f.norm() > 0.0 {
                let end = Point3::from(t.base_position);
                let start = end - f * PUSH_M_PER_N;
                let mut arrow =
                    Marker::at("push", 0, Kind::Arrow, [0.0; 3], [0.03, 0.06, 0.1], PUSH);
                arrow.points = vec![start.into(), end.into()];
                markers.push(arrow);
            } else {
                markers.push(Marker::delete("push", 0, Kind::Arrow));
            }
            for (k, o) in t
                .obstacles
                .iter()
                .take(t.obstacle_count as usize)
                .enumerate()
            {
                let (size, centre) = ([o[0], o[1], o[2]], [o[3], o[4], o[5]]);
                markers.push(Marker::at(
                    "debris",
                    k as i32,
                    Kind::Cube,
                    centre,
                    size,
                    DEBRIS,
                ));
            }
        }
        let w = &mut self.cdr;
        w.reset();
        w.put_len(markers.len());
        let stamp = base.unix(stamp_ns);
        for m in &markers {
            put_marker(w, stamp, m);
        }
        self.cdr.bytes()
    }

    /// The support polygon of the soles in `contact` (left, right), as placed: the convex hull
    /// of their corners, closed, a millimetre above the lowest of them; and that sole height.
    /// With no sole on the ground, the hull of both (the robot is in the air: it shows where
    /// it would land).
    fn support(&self, contact: [bool; 2]) -> (Vec<[f64; 3]>, f64) {
        let on: Vec<usize> = (0..2).filter(|&k| contact[k]).collect();
        let feet = if on.is_empty() { vec![0, 1] } else { on };
        let [hl, hw] = [self.sole[0] / 2.0, self.sole[1] / 2.0];
        let mut corners = Vec::new();
        let mut z = f64::INFINITY;
        for k in feet {
            let s = &self.stance[self.soles[k]];
            for (dx, dy) in [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)] {
                let c = s * Point3::new(dx, dy, 0.0);
                z = z.min(c.z);
                corners.push([c.x, c.y]);
            }
        }
        let mut hull = convex_hull(corners);
        if let Some(&first) = hull.first() {
            hull.push(first);
        }
        (
            hull.into_iter().map(|[x, y]| [x, y, z + 0.001]).collect(),
            z,
        )
    }
}

/// A disc on the ground at `p`.
fn flat(ns: &'static str, p: [f64; 3], diameter: f64, color: Rgba) -> Marker {
    Marker::at(
        ns,
        0,
        Kind::Cylinder,
        [p[0], p[1], p[2] + 0.002],
        [diameter, diameter, 0.004],
        color,
    )
}

/// The ZMP the plan commands at t0 and at the end of each interval: its CoM state integrated
/// under the piecewise-constant jerk (eq. 2), ZMP = x - (h/g) x'' (eq. 1).
fn planned_zmp(p: &PatternPlan) -> Vec<[f64; 2]> {
    let n = (p.n as usize).min(p.jerk[0].len());
    let mut out = Vec::with_capacity(n + 1);
    let mut s = p.state0;
    out.push([0, 1].map(|a| s[a][0] - p.h_over_g * s[a][2]));
    for i in 0..n {
        let t = if i == 0 { p.first } else { p.ts };
        for a in 0..2 {
            let [x, v, acc] = s[a];
            let u = p.jerk[a][i];
            s[a] = [
                x + v * t + acc * t * t / 2.0 + u * t * t * t / 6.0,
                v + acc * t + u * t * t / 2.0,
                acc + u * t,
            ];
        }
        out.push([0, 1].map(|a| s[a][0] - p.h_over_g * s[a][2]));
    }
    out
}

/// Convex hull, counter-clockwise, by the monotone chain.
fn convex_hull(mut p: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let points: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for &q in points {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

fn pose(p: [f64; 3], q: [f64; 4]) -> Isometry3<f64> {
    let r = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    Isometry3::from_parts(Vector3::from(p).into(), r)
}

fn put_f64s(w: &mut CdrWriter, v: &[f64]) {
    for x in v {
        w.put(x.to_le_bytes());
    }
}

/// `std_msgs/Header`: the stamp as `builtin_interfaces/Time`, then the frame.
fn put_header(w: &mut CdrWriter, unix_ns: u64, frame: &str) {
    let sec = i32::try_from(unix_ns / 1_000_000_000).unwrap_or(i32::MAX);
    w.put(sec.to_le_bytes());
    w.put(((unix_ns % 1_000_000_000) as u32).to_le_bytes());
    w.put_str(frame);
}

/// `geometry_msgs/Point` then `geometry_msgs/Quaternion` (x, y, z, w): a pose, or a transform.
fn put_pose(w: &mut CdrWriter, p: &Isometry3<f64>) {
    let t = p.translation.vector;
    let r = p.rotation;
    put_f64s(w, &[t.x, t.y, t.z, r.i, r.j, r.k, r.w]);
}

fn put_transform(w: &mut CdrWriter, unix_ns: u64, parent: &str, child: &str, p: &Isometry3<f64>) {
    put_header(w, unix_ns, parent);
    w.put_str(child);
    put_pose(w, p);
}

fn put_marker(w: &mut CdrWriter, unix_ns: u64, m: &Marker) {
    put_header(w, unix_ns, WORLD_FRAME);
    w.put_str(m.ns);
    w.put(m.id.to_le_bytes());
    w.put((m.kind as i32).to_le_bytes());
    w.put(m.action.to_le_bytes());
    put_pose(w, &m.pose);
    put_f64s(w, &m.scale);
    for c in m.color {
        w.put(c.to_le_bytes());
    }
    // Lifetime 0: until replaced or deleted; not locked to a frame.
    w.put(0i32.to_le_bytes());
    w.put(0u32.to_le_bytes());
    w.put([0u8]);
    w.put_len(m.points.len());
    for p in &m.points {
        put_f64s(w, p);
    }
    w.put_len(0);
    w.put_str("");
    w.put_str("");
    w.put([0u8]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hull_of_two_soles_is_their_outline() {
        let h = convex_hull(vec![
            [0.1, 0.1],
            [-0.1, 0.1],
            [-0.1, 0.05],
            [0.1, 0.05],
            [0.1, -0.05],
            [-0.1, -0.05],
            [-0.1, -0.1],
            [0.1, -0.1],
            [0.0, 0.0],
        ]);
        assert_eq!(h, vec![[-0.1, -0.1], [0.1, -0.1], [0.1, 0.1], [-0.1, 0.1]]);
    }

    #[test]
    fn the_planned_zmp_follows_the_lipm() {
        // At rest over the origin, a constant jerk for one interval: x = u t^3 / 6, x'' = u t.
        let mut p = PatternPlan {
            n: 1,
            first: 0.1,
            ts: 0.1,
            h_over_g: 0.08,
            ..PatternPlan::default()
        };
        p.jerk[0][0] = 6.0;
        let z = planned_zmp(&p);
        assert_eq!(z.len(), 2);
        let (x, a) = (6.0 * 0.001 / 6.0, 6.0 * 0.1);
        assert!((z[1][0] - (x - 0.08 * a)).abs() < 1e-12, "{z:?}");
        assert_eq!(z[1][1], 0.0);
    }
}
