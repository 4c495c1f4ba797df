//! MuJoCo stepping the robot: state in, joint torques in, sensor readings and ground truth out.

use capstep_robot::{MjcfOptions, RobotModel, to_mjcf};
use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write;

/// Why the simulated world cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// MuJoCo rejected the generated model.
    #[error("MuJoCo cannot load the robot model: {0}")]
    Load(String),
    /// The MJCF lacks something the simulator needs (a bug in the writer, not input).
    #[error("MuJoCo model has no {0}")]
    Missing(String),
    /// An option is out of range.
    #[error("{key} = {value} is out of range: {range}")]
    Option {
        /// The option's name.
        key: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        range: &'static str,
    },
}

/// A box that can be put on the ground (debris). It waits far away until placed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// Full side lengths \[m\].
    pub size: [f64; 3],
}

/// Where obstacles wait before they are placed: far outside any walk.
const PARKED_X: f64 = 1000.0;

/// How the world is built.
#[derive(Debug, Clone)]
pub struct WorldOptions {
    /// Physics step \[s\] (1 ms: one step per bus tick).
    pub timestep_s: f64,
    /// Reflected rotor inertia per dof [kg m^2].
    pub armature: Vec<f64>,
    /// Sole-ground friction coefficient.
    pub friction: f64,
    /// Boxes on the ground.
    pub obstacles: Vec<Obstacle>,
}

/// What the robot's sensors see at one instant, before noise and latency.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SensorReadout {
    /// Joint positions \[rad\], dof order.
    pub q: Vec<f64>,
    /// Joint velocities [rad/s].
    pub qd: Vec<f64>,
    /// Joint torques applied by the drives [N m].
    pub tau: Vec<f64>,
    /// Pelvis angular velocity in the IMU frame [rad/s].
    pub gyro: [f64; 3],
    /// Specific force in the IMU frame [m/s^2] (+g upward when still).
    pub accel: [f64; 3],
    /// Force the foot exerts on the sensor, right then left, in the sensor frame \[N\].
    pub ft_force: [[f64; 3]; 2],
    /// Torque about the sensor origin, right then left, sensor frame [N m].
    pub ft_torque: [[f64; 3]; 2],
}

/// Ground truth, for tests and plots (never for the controller).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Truth {
    /// Simulated time \[s\].
    pub time: f64,
    /// Pelvis position \[m\].
    pub base_position: [f64; 3],
    /// Pelvis orientation quaternion (w, x, y, z).
    pub base_orientation: [f64; 4],
    /// Pelvis linear velocity, world [m/s].
    pub base_linear_velocity: [f64; 3],
    /// Pelvis angular velocity, world [rad/s].
    pub base_angular_velocity: [f64; 3],
    /// Whole-body centre of mass \[m\].
    pub com: [f64; 3],
    /// Whole-body CoM velocity [m/s].
    pub com_velocity: [f64; 3],
    /// Contact force from the ground on each sole, right then left, world \[N\].
    pub sole_force: [[f64; 3]; 2],
    /// Whether any part other than the soles touches the ground or an obstacle.
    pub other_contact: bool,
}

/// The simulated robot in MuJoCo.
pub struct World {
    data: MjData<Box<MjModel>>,
    dofs: usize,
    qpos_adr: Vec<usize>,
    qvel_adr: Vec<usize>,
    actuator: Vec<usize>,
    gyro: usize,
    accel: usize,
    ft_force: [usize; 2],
    ft_torque: [usize; 2],
    pelvis: usize,
    com_velocity: usize,
    /// Geom ids of the soles (right, left).
    soles: [usize; 2],
    /// Geom ids of things that are not the robot (floor, obstacles).
    environment: Vec<usize>,
    /// Mocap index of each obstacle.
    mocap: Vec<usize>,
    obstacles: Vec<Obstacle>,
    /// Sole forces and other contact, from the last constraint solve (see [`World::step`]).
    contacts: ([[f64; 3]; 2], bool),
    mjcf: String,
}

fn id(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize, WorldError> {
    model
        .name_to_id(kind, name)
        .ok_or_else(|| WorldError::Missing(name.to_owned()))
}

impl World {
    /// Builds the world from the robot model.
    ///
    /// # Errors
    /// [`WorldError`] for options out of range or a model MuJoCo refuses.
    pub fn new(robot: &RobotModel, options: &WorldOptions) -> Result<Self, WorldError> {
        if !(options.timestep_s > 0.0 && options.timestep_s <= 0.002) {
            return Err(WorldError::Option {
                key: "timestep_s",
                value: options.timestep_s,
                range: "(0, 0.002] s",
            });
        }
        if !(options.friction > 0.0 && options.friction <= 2.0) {
            return Err(WorldError::Option {
                key: "friction",
                value: options.friction,
                range: "(0, 2]",
            });
        }
        let mut extra = String::new();
        for (k, o) in options.obstacles.iter().enumerate() {
            if !o
                .size
                .iter()
                .all(|v| v.is_finite() && (0.001..=1.0).contains(v))
            {
                return Err(WorldError::Option {
                    key: "obstacle.size",
                    value: o.size.iter().copied().fold(f64::NAN, f64::min),
                    range: "[0.001, 1] m",
                });
            }
            // A mocap body: fixed in the world, yet movable between steps (placed at run time).
            let _ = writeln!(
                extra,
                r#"    <body name="obstacle_{k}" mocap="true" pos="{:?} 0 {:?}"><geom name="obstacle_{k}" type="box" size="{:?} {:?} {:?}" contype="0" conaffinity="1" rgba="0.7 0.4 0.2 1"/></body>"#,
                PARKED_X + 10.0 * k as f64,
                o.size[2] / 2.0,
                o.size[0] / 2.0,
                o.size[1] / 2.0,
                o.size[2] / 2.0
            );
        }
        let mjcf = to_mjcf(
            robot,
            &MjcfOptions {
                timestep_s: options.timestep_s,
                armature: options.armature.clone(),
                friction: options.friction,
                world_extra: extra,
            },
        );
        let model =
            MjModel::from_xml_string(&mjcf).map_err(|e| WorldError::Load(format!("{e:?}")))?;
        let mut qpos_adr = Vec::new();
        let mut qvel_adr = Vec::new();
        let mut actuator = Vec::new();
        for j in robot.joints() {
            let jid = id(&model, MjtObjBase::mjOBJ_JOINT, &j.name)?;
            qpos_adr.push(model.jnt_qposadr()[jid] as usize);
            qvel_adr.push(model.jnt_dofadr()[jid] as usize);
            actuator.push(id(&model, MjtObjBase::mjOBJ_ACTUATOR, &j.name)?);
        }
        let sensor = |name: &str| -> Result<usize, WorldError> {
            let sid = id(&model, MjtObjBase::mjOBJ_SENSOR, name)?;
            Ok(model.sensor_adr()[sid] as usize)
        };
        let gyro = sensor("imu_gyro")?;
        let accel = sensor("imu_accel")?;
        let ft_force = [sensor("r_ft_force")?, sensor("l_ft_force")?];
        let ft_torque = [sensor("r_ft_torque")?, sensor("l_ft_torque")?];
        let com_velocity = sensor("com_velocity")?;
        let pelvis = id(&model, MjtObjBase::mjOBJ_BODY, &robot.links()[0].name)?;
        let soles = [
            id(&model, MjtObjBase::mjOBJ_GEOM, "r_foot_0")?,
            id(&model, MjtObjBase::mjOBJ_GEOM, "l_foot_0")?,
        ];
        let mut environment = vec![id(&model, MjtObjBase::mjOBJ_GEOM, "floor")?];
        for k in 0..options.obstacles.len() {
            environment.push(id(
                &model,
                MjtObjBase::mjOBJ_GEOM,
                &format!("obstacle_{k}"),
            )?);
        }
        let mut mocap = Vec::new();
        for k in 0..options.obstacles.len() {
            let b = id(&model, MjtObjBase::mjOBJ_BODY, &format!("obstacle_{k}"))?;
            let m = model.body_mocapid()[b];
            mocap.push(
                usize::try_from(m)
                    .map_err(|_| WorldError::Missing(format!("mocap obstacle_{k}")))?,
            );
        }
        let data = MjData::new(Box::new(model));
        Ok(Self {
            mocap,
            obstacles: options.obstacles.clone(),
            data,
            dofs: robot.dof_count(),
            qpos_adr,
            qvel_adr,
            actuator,
            gyro,
            accel,
            ft_force,
            ft_torque,
            pelvis,
            com_velocity,
            soles,
            environment,
            contacts: ([[0.0; 3]; 2], false),
            mjcf,
        })
    }

    /// The MJCF text MuJoCo loaded.
    pub fn mjcf(&self) -> &str {
        &self.mjcf
    }

    /// Total mass of the MuJoCo model \[kg\].
    pub fn mass(&self) -> f64 {
        self.data.model().body_mass().iter().sum()
    }

    /// Simulated time \[s\].
    pub fn time(&self) -> f64 {
        self.data.time()
    }

    /// Number of actuated joints.
    pub fn dof_count(&self) -> usize {
        self.dofs
    }

    /// Back to MuJoCo's defaults: time 0, the model's reference configuration at rest, no
    /// torques or push, the obstacles parked.
    pub fn reset(&mut self) {
        self.data.reset();
        self.data.forward();
        self.contacts = self.contact_forces();
    }

    /// Puts the robot at rest in this configuration and recomputes everything derived from it.
    pub fn set_configuration(&mut self, pelvis: &Isometry3<f64>, q: &[f64]) {
        let t = pelvis.translation.vector;
        let r = pelvis.rotation;
        let qpos = self.data.qpos_mut();
        qpos[..7].copy_from_slice(&[t.x, t.y, t.z, r.w, r.i, r.j, r.k]);
        for (d, &v) in q.iter().enumerate().take(self.dofs) {
            qpos[self.qpos_adr[d]] = v;
        }
        self.data.qvel_mut().fill(0.0);
        self.data.forward();
        self.contacts = self.contact_forces();
    }

    /// Pelvis pose and joint positions as MuJoCo has them.
    pub fn configuration(&self) -> (Isometry3<f64>, Vec<f64>) {
        let qpos = self.data.qpos();
        let pelvis = Isometry3::from_parts(
            Translation3::new(qpos[0], qpos[1], qpos[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(qpos[3], qpos[4], qpos[5], qpos[6])),
        );
        (pelvis, self.qpos_adr.iter().map(|&a| qpos[a]).collect())
    }

    /// World pose of a body by name, as MuJoCo computed it.
    pub fn body_pose(&self, name: &str) -> Option<Isometry3<f64>> {
        let b = self.data.model().name_to_id(MjtObjBase::mjOBJ_BODY, name)?;
        let p = self.data.xpos()[b];
        let q = self.data.xquat()[b];
        Some(Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
        ))
    }

    /// Sets the drive torques for the next step [N m], dof order (clipped by MuJoCo to the
    /// joint's torque limit).
    pub fn set_torques(&mut self, tau: &[f64]) {
        let ctrl = self.data.ctrl_mut();
        for (d, &t) in tau.iter().enumerate().take(self.dofs) {
            ctrl[self.actuator[d]] = t;
        }
    }

    /// An external force on the pelvis at its origin, world frame \[N\], held until changed.
    pub fn set_pelvis_force(&mut self, force: [f64; 3]) {
        let pelvis = self.pelvis;
        let xfrc = self.data.xfrc_applied_mut();
        xfrc[pelvis] = [force[0], force[1], force[2], 0.0, 0.0, 0.0];
    }

    /// Puts obstacle `k` on the ground, its footprint centred at (x, y); takes effect from the
    /// next step. False if there is no such obstacle.
    pub fn place_obstacle(&mut self, k: usize, x: f64, y: f64) -> bool {
        let (Some(&m), Some(o)) = (self.mocap.get(k), self.obstacles.get(k)) else {
            return false;
        };
        self.data.mocap_pos_mut()[m] = [x, y, o.size[2] / 2.0];
        true
    }

    /// Obstacles on the ground: size then centre.
    pub fn placed_obstacles(&self) -> impl Iterator<Item = ([f64; 3], [f64; 3])> + '_ {
        let pos = self.data.mocap_pos();
        self.mocap
            .iter()
            .zip(&self.obstacles)
            .map(|(&m, o)| (o.size, pos[m]))
            .filter(|(_, p)| p[0] < PARKED_X / 2.0)
    }

    /// One physics step with the torques and force set. Afterwards everything that depends on
    /// positions and velocities (kinematics, gyro, ground truth) is of the new state; the
    /// accelerometer and the F/T sensors, which need the accelerations, are of the step's start
    /// (1 ms old, like a sensor's own latency).
    pub fn step(&mut self) {
        self.data.step2();
        // The contacts and the constraint forces now belong to the same solve; after step1 the
        // contacts are those of the new state while the forces are not yet solved.
        self.contacts = self.contact_forces();
        self.data.step1();
    }

    fn contact_forces(&self) -> ([[f64; 3]; 2], bool) {
        let d = &self.data;
        let mut sole = [[0.0; 3]; 2];
        let mut other = false;
        for (i, c) in d.contact().iter().enumerate() {
            let (g1, g2) = (c.geom[0] as usize, c.geom[1] as usize);
            let env1 = self.environment.contains(&g1);
            let env2 = self.environment.contains(&g2);
            if env1 == env2 {
                continue;
            }
            let robot_geom = if env1 { g2 } else { g1 };
            let Some(side) = self.soles.iter().position(|&s| s == robot_geom) else {
                other = true;
                continue;
            };
            // Contact-frame force acts on geom2 along +normal; flip when the robot is geom1.
            let f = d.contact_force(i);
            let fr = &c.frame;
            let sign = if env1 { 1.0 } else { -1.0 };
            for k in 0..3 {
                sole[side][k] += sign * (f[0] * fr[k] + f[1] * fr[3 + k] + f[2] * fr[6 + k]);
            }
        }
        (sole, other)
    }

    /// The sensors at this instant.
    pub fn read_sensors(&self, out: &mut SensorReadout) {
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        let force = self.data.actuator_force();
        let s = self.data.sensordata();
        out.q.clear();
        out.q.extend(self.qpos_adr.iter().map(|&a| qpos[a]));
        out.qd.clear();
        out.qd.extend(self.qvel_adr.iter().map(|&a| qvel[a]));
        out.tau.clear();
        out.tau.extend(self.actuator.iter().map(|&a| force[a]));
        let v3 = |a: usize| [s[a], s[a + 1], s[a + 2]];
        out.gyro = v3(self.gyro);
        out.accel = v3(self.accel);
        for k in 0..2 {
            // MuJoCo reports the force of the child (foot) on the parent with flipped sign
            // convention; negate so standing gives +z: the ground's load through the foot.
            let f = v3(self.ft_force[k]);
            let t = v3(self.ft_torque[k]);
            out.ft_force[k] = [-f[0], -f[1], -f[2]];
            out.ft_torque[k] = [-t[0], -t[1], -t[2]];
        }
    }

    /// Ground truth at this instant (contact forces: of the last step's solve).
    pub fn truth(&self) -> Truth {
        let d = &self.data;
        let qpos = d.qpos();
        let qvel = d.qvel();
        let mut truth = Truth {
            time: d.time(),
            base_position: [qpos[0], qpos[1], qpos[2]],
            base_orientation: [qpos[3], qpos[4], qpos[5], qpos[6]],
            base_linear_velocity: [qvel[0], qvel[1], qvel[2]],
            ..Truth::default()
        };
        // The free joint's angular velocity is in the body frame: rotate it into the world.
        let rot =
            UnitQuaternion::from_quaternion(Quaternion::new(qpos[3], qpos[4], qpos[5], qpos[6]));
        let w = rot * Vector3::new(qvel[3], qvel[4], qvel[5]);
        truth.base_angular_velocity = [w.x, w.y, w.z];
        truth.com = d.subtree_com()[self.pelvis];
        let s = d.sensordata();
        let a = self.com_velocity;
        truth.com_velocity = [s[a], s[a + 1], s[a + 2]];
        (truth.sole_force, truth.other_contact) = self.contacts;
        truth
    }
}
