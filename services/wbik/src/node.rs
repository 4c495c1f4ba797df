//! Whole-body IK at 1 kHz: joint targets that put the robot's whole-body CoM (the full mass model,
//! not the pelvis) where the pattern generator's plan says for this tick, both soles where the
//! plan says, the pelvis upright.
//!
//! The legs are solved in closed form (`capstep_robot::leg_ik`), so the soles are exact; the
//! pelvis position is the unknown, found by Newton's method on `com(pelvis) = com_desired` with
//! a finite-difference 3x3 Jacobian (two or three iterations from the last tick's pelvis).
//! Plans apply from their `valid_from_tick` (logical execution time); the feet are those a plan
//! gives at its start, and its feet ahead once a newer plan is overdue.
//!
//! The stabilizer of paper section 3.5 (eq. 25, `capstep_common::stabilizer`) then moves the
//! soles: it distributes the plan's desired ZMP (eq. 20) over the feet and tracks the resulting
//! force difference and ankle torques, measured by the ankle F/T sensors, through the soles'
//! height difference, roll and pitch.

use capstep_common::Axis;
use capstep_common::params::WalkingParams;
use capstep_common::pattern::Plan;
use capstep_common::plane::angle_diff;
use capstep_common::stabilizer::{FootSense, SoleCorrection, Stabilizer, torque_at_sole};
use capstep_msg::topics::{IK_JOINTS, PLAN_PATTERN, SENSORS_FT};
use capstep_msg::{FootWrench, JointTargets, MAX_JOINTS, PLAN_FEET_AHEAD, PatternPlan};
use capstep_node::{Context, Input, Node, Output, StepError};
use capstep_robot::{LegIk, LegIkError, RobotModel, Side, Stance};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

/// Why a tick has no joint targets.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WbikError {
    /// No plan covers the tick (none yet, or the newest ended).
    #[error("no plan covers tick {0}")]
    NoPlan(u64),
    /// A foot target cannot be reached.
    #[error(transparent)]
    Leg(#[from] LegIkError),
    /// Newton's method did not bring the CoM within the tolerance.
    #[error("CoM off by {0:.2e} m after the iterations")]
    NotConverged(f64),
    /// The robot model lacks a link the node needs.
    #[error("the robot model has no link {0}")]
    MissingLink(&'static str),
}

/// Tolerance on the CoM \[m\].
pub const COM_TOLERANCE_M: f64 = 1e-5;
const MAX_ITERATIONS: usize = 10;

/// Pending plans kept until they become valid.
const PENDING: usize = 8;

/// Where a plan puts a sole: its centre (world) and heading about z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoleTarget {
    /// Sole centre \[m\].
    pub pos: Vector3<f64>,
    /// Heading \[rad\].
    pub yaw: f64,
}

impl SoleTarget {
    /// `w` of the way from `self` to `b`, the heading the shorter way round.
    fn lerp(&self, b: &SoleTarget, w: f64) -> SoleTarget {
        SoleTarget {
            pos: self.pos.lerp(&b.pos, w),
            yaw: self.yaw + w * angle_diff(b.yaw, self.yaw),
        }
    }
}

#[derive(Debug, Clone)]
struct Active {
    plan: Plan,
    msg: PatternPlan,
}

/// The whole-body IK node.
#[derive(Debug, Clone)]
pub struct WbikNode {
    model: RobotModel,
    ik: LegIk,
    pending: Vec<PatternPlan>,
    current: Option<Active>,
    pelvis: Vector3<f64>,
    q: Vec<f64>,
    stance: Stance,
    com_height: f64,
    /// g of the walking parameters [m/s^2]: a plan carries h / g.
    gravity: f64,
    /// `model.swing_leg_cmp_gain_s2`: how far a plan's ZMP, the pivot that drives its CoM, lies
    /// from the soles' per m/s^2 of a foot's horizontal acceleration [s^2].
    swing_leg_cmp_gain: f64,
    stabilizer: Stabilizer,
    /// Height of the ankle F/T sensors above the soles \[m\].
    sensor_height: f64,
    wrench: Option<FootWrench>,
    plans_received_seq: u64,
    plans_from_seq: Option<u64>,
    /// Whether the first plan gives the posture to start from.
    seed_from_first_plan: bool,
    /// `swing.early_contact_height_m` (0: off), `estimator.contact_on_n` and
    /// `cp.dead_zone_m`.
    early_contact: (f64, f64, f64),
    /// Per foot (left, right): the height its sole is held at after an early touchdown, and
    /// the plan's height of the last tick.
    held: [Option<f64>; 2],
    last_plan_z: [f64; 2],
    /// The stabilizer's corrections of the last tick (left, right).
    pub correction: [SoleCorrection; 2],
    /// Iterations of the last solve.
    pub iterations: usize,
    /// Sequence number of the plan used last (0: none), for replays.
    pub plan_seq: u64,
}

impl WbikNode {
    /// A node for `model` whose pelvis starts at `pelvis` with joints `q` (the standing posture),
    /// with the sole and stabilizer of `params`.
    ///
    /// # Errors
    /// [`WbikError::MissingLink`]: the model lacks `l_foot` (the F/T sensor) or `l_sole`.
    pub fn new(
        model: &RobotModel,
        pelvis: &Isometry3<f64>,
        q: &[f64],
        params: &WalkingParams,
    ) -> Result<Self, WbikError> {
        let stance = model.stance(pelvis, q);
        let com_height = model.com(&stance).z;
        let link = |name| model.link(name).ok_or(WbikError::MissingLink(name));
        let (sensor, sole) = (link("l_foot")?, link("l_sole")?);
        let sensor_height = stance[sensor].translation.z - stance[sole].translation.z;
        Ok(Self {
            model: model.clone(),
            ik: LegIk::new(model)?,
            pending: Vec::new(),
            current: None,
            pelvis: pelvis.translation.vector,
            q: q.to_vec(),
            stance,
            com_height,
            gravity: params.model.gravity_mps2,
            swing_leg_cmp_gain: params.model.swing_leg_cmp_gain_s2,
            stabilizer: Stabilizer::new(&params.stabilizer, &params.foot),
            sensor_height,
            wrench: None,
            plans_received_seq: 0,
            plans_from_seq: None,
            seed_from_first_plan: false,
            early_contact: (
                params.swing.early_contact_height_m,
                params.estimator.contact_on_n,
                params.cp.dead_zone_m,
            ),
            held: [None; 2],
            last_plan_z: [0.0; 2],
            correction: [SoleCorrection::default(); 2],
            iterations: 0,
            plan_seq: 0,
        })
    }

    /// The node as every driver builds it: standing as the walking parameters say until its
    /// first plan, whose feet and CoM height then give the posture Newton's method starts from
    /// (see `WbikNode::activate_plan`), so that its outputs depend on its inputs only.
    ///
    /// # Errors
    /// The standing posture is out of reach, or the model lacks a link.
    pub fn from_params(model: &RobotModel, params: &WalkingParams) -> Result<Self, WbikError> {
        let (pelvis, q) = capstep_robot::stand(model, params.model.com_height_m, 0.11)?;
        let mut node = Self::new(model, &pelvis, &q, params)?;
        node.seed_from_first_plan = true;
        Ok(node)
    }

    /// Sequence number of the newest plan received (0: none).
    pub fn plans_received_seq(&self) -> u64 {
        self.plans_received_seq
    }

    /// The ankle F/T sensors' newest sample.
    pub fn on_wrench(&mut self, m: &FootWrench) {
        self.wrench = Some(*m);
    }

    /// A plan arrived; it is used from its `valid_from_tick` on.
    pub fn on_plan(&mut self, p: &PatternPlan) {
        self.plans_received_seq = p.header.seq;
        self.plans_from_seq.get_or_insert(p.header.seq);
        if self.pending.len() == PENDING {
            self.pending.remove(0);
        }
        self.pending.push(*p);
    }

    /// The standing posture under the first plan: soles where it puts them at its start, CoM at
    /// its height (when reachable; the last posture otherwise).
    fn seed(&mut self, msg: &PatternPlan) {
        let [l, r] = msg.feet.map(Vector3::from);
        let half_width = 0.5 * (l - r).xy().norm();
        let mid = 0.5 * (l + r);
        if let Ok((pelvis, q)) =
            capstep_robot::stand(&self.model, msg.h_over_g * self.gravity, half_width)
        {
            self.pelvis = pelvis.translation.vector + mid;
            self.q = q;
        }
    }

    /// Makes the newest plan already valid at `tick` the current one.
    fn activate_plan(&mut self, tick: u64) {
        // The newest plan already valid replaces the current one.
        let Some(i) = self.pending.iter().rposition(|p| p.valid_from_tick <= tick) else {
            return;
        };
        let msg = self.pending[i];
        self.pending.drain(..=i);
        let n = (msg.n as usize).min(capstep_msg::MAX_PLAN_INTERVALS);
        let state = |a: usize| Vector3::new(msg.state0[a][0], msg.state0[a][1], msg.state0[a][2]);
        let plan = Plan::from_parts(
            msg.t0,
            msg.first,
            msg.ts,
            msg.h_over_g,
            [state(0), state(1)],
            [&msg.jerk[0][..n], &msg.jerk[1][..n]],
        );
        self.com_height = msg.h_over_g * self.gravity;
        if self.seed_from_first_plan {
            self.seed_from_first_plan = false;
            self.seed(&msg);
        }
        self.current = Some(Active { plan, msg });
    }

    /// How far the soles at `t` are past the feet the current plan gives at its start, in its
    /// feet-ahead samples, once a newer plan is overdue (due one control period after this one
    /// became valid; the feet ahead are then followed as late as its start's feet were): `None`
    /// while none is overdue, or for a plan without feet ahead.
    fn overdue(&self, t: f64) -> Option<f64> {
        let m = &self.current.as_ref()?.msg;
        let valid = capstep_node::tick_s(m.valid_from_tick);
        let due = valid + (valid - m.t0);
        (t > due && m.feet_ahead_dt > 0.0).then(|| (t - due) / m.feet_ahead_dt)
    }

    /// The soles at `t`: the current plan's feet at its start, or its feet ahead once a newer
    /// plan is overdue, so that the feet carry on with the CoM through a pause of the plans (a
    /// pattern generator restarting).
    fn feet_at(&self, t: f64) -> [SoleTarget; 2] {
        let Some(c) = &self.current else {
            return [SoleTarget {
                pos: Vector3::zeros(),
                yaw: 0.0,
            }; 2];
        };
        let m = &c.msg;
        let start = [0, 1].map(|k| SoleTarget {
            pos: Vector3::from(m.feet[k]),
            yaw: m.feet_yaw[k],
        });
        let Some(s) = self.overdue(t) else {
            return start;
        };
        let sample = |k: usize| match k.checked_sub(1) {
            None => start,
            Some(i) => {
                let f = m.feet_ahead[i.min(PLAN_FEET_AHEAD - 1)];
                [0, 4].map(|o| SoleTarget {
                    pos: Vector3::new(f[o], f[o + 1], f[o + 2]),
                    yaw: f[o + 3],
                })
            }
        };
        let k = s.floor();
        if k >= PLAN_FEET_AHEAD as f64 {
            return sample(PLAN_FEET_AHEAD);
        }
        let (a, b, w) = (sample(k as usize), sample(k as usize + 1), s - k);
        [a[0].lerp(&b[0], w), a[1].lerp(&b[1], w)]
    }

    /// The soles' ZMP at `t` under a plan's ZMP `pivot` (x, y): the pivot drives the CoM, and a
    /// foot accelerating at `a` puts the soles' ZMP `k a` from it (`model.swing_leg_cmp_gain_s2`).
    /// The feet's acceleration is the second difference of [`WbikNode::feet_at`] over the plan's
    /// feet-ahead spacing.
    fn sole_zmp(&self, t: f64, pivot: [f64; 2]) -> [f64; 2] {
        let dt = self.current.as_ref().map_or(0.0, |c| c.msg.feet_ahead_dt);
        if self.swing_leg_cmp_gain == 0.0 || dt <= 0.0 {
            return pivot;
        }
        let (before, now, after) = (self.feet_at(t - dt), self.feet_at(t), self.feet_at(t + dt));
        [0, 1].map(|a| {
            let acc: f64 = (0..2)
                .map(|k| (after[k].pos[a] - 2.0 * now[k].pos[a] + before[k].pos[a]) / (dt * dt))
                .sum();
            pivot[a] + self.swing_leg_cmp_gain * acc
        })
    }

    /// Blind debris: a swing foot that takes a load (`estimator.contact_on_n`) on its way down
    /// while its planned sole is still above `swing.early_contact_height_m` has landed early, on
    /// something the plan does not know. Its descent stops at the height where it met it, kept
    /// until the plan lifts the foot above it again (the next swing), so that the leg does not
    /// press on through the box and tip the robot away from it; the stabilizer's force
    /// difference (eq. 25) takes up the rest.
    ///
    /// Only while the robot is balanced (the plan's capture-point error within `cp.dead_zone_m`):
    /// recovering from a push, the body's own tilt brings a foot down early onto the floor, and
    /// held there it stood short of the ground (docs/design/blind-debris.md).
    fn hold_early_contacts(
        &mut self,
        t: f64,
        feet: &mut [SoleTarget; 2],
        force_z: [f64; 2],
        cp_error: [f64; 2],
    ) {
        let (height, contact_n, dead_zone) = self.early_contact;
        if height <= 0.0 {
            return;
        }
        let balanced = cp_error.iter().all(|e| e.abs() <= dead_zone);
        for k in 0..2 {
            let z = feet[k].pos.z;
            let descending = z < self.last_plan_z[k];
            self.last_plan_z[k] = z;
            match self.held[k] {
                Some(h) if z > h => self.held[k] = None,
                Some(h) => feet[k].pos.z = h,
                None if balanced && descending && z > height && force_z[k] > contact_n => {
                    tracing::info!(
                        t_s = t,
                        foot = if k == 0 { "left" } else { "right" },
                        height_m = z,
                        force_n = force_z[k],
                        "early touchdown: the descent stops"
                    );
                    self.held[k] = Some(z);
                }
                None => {}
            }
        }
    }

    fn solve_legs(
        &mut self,
        pelvis: &Vector3<f64>,
        yaw: f64,
        feet: &[Isometry3<f64>; 2],
    ) -> Result<Vector3<f64>, LegIkError> {
        let base = Isometry3::from_parts(
            Translation3::from(*pelvis),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        );
        // Feet of the message: left then right.
        self.ik.solve(Side::Left, &base, &feet[0], &mut self.q)?;
        self.ik.solve(Side::Right, &base, &feet[1], &mut self.q)?;
        self.model.forward(&base, &self.q, &mut self.stance);
        Ok(self.model.com(&self.stance))
    }

    /// The CoM and both soles for `tick`: (CoM, [left sole, right sole]) from the active plan.
    pub fn targets_at(&mut self, tick: u64) -> Result<(Vector3<f64>, [SoleTarget; 2]), WbikError> {
        self.activate_plan(tick);
        let t = capstep_node::tick_s(tick);
        let Some(c) = &self.current else {
            return Err(WbikError::NoPlan(tick));
        };
        if !c.plan.covers(t) {
            return Err(WbikError::NoPlan(tick));
        }
        let com = Vector3::new(
            c.plan.sample(Axis::X, t).pos,
            c.plan.sample(Axis::Y, t).pos,
            self.com_height,
        );
        Ok((com, self.feet_at(t)))
    }

    /// Joint targets that put the CoM at `com` and the soles at the poses `feet` (left, right),
    /// pelvis upright and heading midway between the soles. Starts from the last solution.
    pub fn solve(
        &mut self,
        com: &Vector3<f64>,
        feet: &[Isometry3<f64>; 2],
    ) -> Result<JointTargets, WbikError> {
        let [l, r] = feet.map(|f| f.rotation.euler_angles().2);
        let yaw = l + 0.5 * angle_diff(r, l);
        let mut p = self.pelvis;
        let mut c = self.solve_legs(&p, yaw, feet)?;
        let mut err = com - c;
        self.iterations = 0;
        while err.norm() > COM_TOLERANCE_M {
            if self.iterations == MAX_ITERATIONS {
                return Err(WbikError::NotConverged(err.norm()));
            }
            self.iterations += 1;
            let h = 1e-5;
            let mut jac = Matrix3::zeros();
            for k in 0..3 {
                let mut pk = p;
                pk[k] += h;
                let ck = self.solve_legs(&pk, yaw, feet)?;
                jac.set_column(k, &((ck - c) / h));
            }
            let step = jac.try_inverse().map_or(err, |inv| inv * err);
            p += step;
            c = self.solve_legs(&p, yaw, feet)?;
            err = com - c;
        }
        self.pelvis = p;
        let mut out = JointTargets {
            count: self.q.len().min(MAX_JOINTS) as u32,
            ..JointTargets::default()
        };
        out.position[..self.q.len()].copy_from_slice(&self.q);
        Ok(out)
    }

    /// This tick's joint targets from the plans received.
    ///
    /// # Errors
    /// [`WbikError`] when no plan covers the tick or the targets are unreachable; the servo
    /// then holds.
    pub fn targets(&mut self, tick: u64) -> Result<JointTargets, WbikError> {
        let (com, feet) = self.targets_at(tick)?;
        let Some(c) = &self.current else {
            return Err(WbikError::NoPlan(tick));
        };
        self.plan_seq = c.msg.header.seq;
        let t = capstep_node::tick_s(tick);
        let (zmp, support) = match self.overdue(t) {
            None => (c.msg.zmp_des, c.msg.contact),
            // No newer plan: the plan's own ZMP now (eq. 1), on the feet it has on the ground
            // (a standing foot's height is exactly 0 in a plan).
            Some(_) => (
                self.sole_zmp(t, [Axis::X, Axis::Y].map(|a| c.plan.sample(a, t).zmp)),
                [feet[0].pos.z <= 0.0, feet[1].pos.z <= 0.0],
            ),
        };
        let wrench = self.wrench.map_or([[0.0; 6]; 2], |w| [w.left, w.right]);
        let sense = [0, 1].map(|k| {
            let (f, tau) = wrench[k].split_at(3);
            let (f, tau) = ([f[0], f[1], f[2]], [tau[0], tau[1], tau[2]]);
            FootSense {
                sole: [feet[k].pos.x, feet[k].pos.y],
                yaw: feet[k].yaw,
                support: support[k],
                force_z: f[2],
                torque: torque_at_sole(&f, &tau, self.sensor_height),
            }
        });
        self.correction = self.stabilizer.update(1e-3, zmp, &sense);
        let mut feet = feet;
        let cp_error = c.msg.cp_error;
        self.hold_early_contacts(t, &mut feet, [sense[0].force_z, sense[1].force_z], cp_error);
        let poses = [0, 1].map(|k| {
            let c = self.correction[k];
            // Roll and pitch about the sole's own axes (z-y-x: yaw first).
            Isometry3::from_parts(
                Translation3::from(feet[k].pos + Vector3::new(0.0, 0.0, c.dz)),
                UnitQuaternion::from_euler_angles(c.roll, c.pitch, feet[k].yaw),
            )
        });
        let mut out = self.solve(&com, &poses)?;
        out.plan_seq = self.plan_seq;
        out.plans_received_seq = self.plans_received_seq;
        out.plans_from_seq = self.plans_from_seq.take().unwrap_or(0);
        out.ft_seq = self.wrench.map_or(0, |w| w.header.seq);
        Ok(out)
    }

    /// The whole-body CoM of the last solution (for tests).
    pub fn com(&self) -> Vector3<f64> {
        self.model.com(&self.stance)
    }

    /// The link poses of the last solution.
    pub fn stance(&self) -> &Stance {
        &self.stance
    }
}

capstep_node::ports! {
    /// wbik's inputs.
    pub struct WbikInputs {
        /// The pattern generator's plans (each used from its `valid_from_tick`).
        plans: Input<PatternPlan>,
        /// The ankle F/T sensors (the newest of the tick).
        ft: Input<FootWrench>,
    }
}

capstep_node::ports! {
    /// wbik's output.
    pub struct WbikOutputs {
        /// Joint targets, at every tick a plan covers.
        targets: Output<JointTargets>,
    }
}

impl Node for WbikNode {
    type Inputs = WbikInputs;
    type Outputs = WbikOutputs;

    fn name(&self) -> &'static str {
        "wbik"
    }

    fn ports(&self) -> (WbikInputs, WbikOutputs) {
        (
            WbikInputs {
                plans: Input::new(&PLAN_PATTERN),
                ft: Input::new(&SENSORS_FT).latest_only().trigger(),
            },
            WbikOutputs {
                targets: Output::new(&IK_JOINTS),
            },
        )
    }

    fn step(
        &mut self,
        ctx: &Context<'_>,
        inputs: &WbikInputs,
        out: &mut WbikOutputs,
    ) -> Result<(), StepError> {
        for p in inputs.plans.samples() {
            self.on_plan(p);
        }
        if let Some(w) = inputs.ft.latest() {
            self.on_wrench(w);
        }
        match self.targets(ctx.tick) {
            Ok(t) => out.targets.push(t),
            // Before the first plan and past the last one's horizon the servo holds.
            Err(WbikError::NoPlan(_)) => {}
            Err(e) => return Err(e.into()),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plan of 15 intervals of 0.1 s from t = 1 s, with no jerk, valid from `valid_from`, the
    /// soles at `feet`, for a CoM `h` high under gravity `g`, numbered 1.
    fn plan(valid_from: u64, feet: [[f64; 3]; 2], h: f64, g: f64) -> PatternPlan {
        let mut p = PatternPlan {
            n: 15,
            first: 0.1,
            ts: 0.1,
            t0: 1.0,
            h_over_g: h / g,
            valid_from_tick: valid_from,
            feet,
            ..PatternPlan::default()
        };
        p.header.seq = 1;
        p
    }

    #[test]
    fn a_foot_loaded_high_on_its_way_down_keeps_that_height_until_it_lifts_above_it() {
        let model = RobotModel::builtin().expect("model");
        let params = WalkingParams::paper();
        let (height, contact_n) = (
            params.swing.early_contact_height_m,
            params.estimator.contact_on_n,
        );
        assert!(height > 0.0 && height < 0.03, "{height}");
        let calm = [0.0, 0.5 * params.cp.dead_zone_m];
        // The left foot's planned heights tick by tick and the load it measures; the right foot
        // is held by the plan 3 cm up and loaded throughout, but not on its way down. What the
        // node commands for the left foot.
        let run = |node: &mut WbikNode, plan: &[(f64, f64)], cp_error: [f64; 2]| -> Vec<f64> {
            plan.iter()
                .enumerate()
                .map(|(i, &(z, f))| {
                    let mut feet = [z, 0.03].map(|z| SoleTarget {
                        pos: Vector3::new(0.0, 0.0, z),
                        yaw: 0.0,
                    });
                    node.hold_early_contacts(i as f64 * 1e-3, &mut feet, [f, 500.0], cp_error);
                    assert_eq!(feet[1].pos.z, 0.03, "a foot not coming down is never held");
                    feet[0].pos.z
                })
                .collect()
        };
        let load = contact_n + 1.0;
        let down_onto_a_box = [
            (0.05, 0.0),
            (0.045, 0.0),
            (0.04, load),
            (0.03, load),
            (0.0, load),
            (0.0, load),
            // The next swing: held until the plan lifts the foot above the box, then the plan's.
            (0.02, load),
            (0.04, 0.0),
            (0.05, 0.0),
            (0.03, 0.0),
        ];
        let mut node = WbikNode::from_params(&model, &params).expect("node");
        let z = run(&mut node, &down_onto_a_box, calm);
        assert_eq!(
            z,
            [0.05, 0.045, 0.04, 0.04, 0.04, 0.04, 0.04, 0.04, 0.05, 0.03]
        );
        let planned: Vec<f64> = down_onto_a_box.iter().map(|p| p.0).collect();
        // Recovering from a push (the CP error beyond the dead zone): the plan's heights.
        let mut node = WbikNode::from_params(&model, &params).expect("node");
        let pushed = [calm[0], 2.0 * params.cp.dead_zone_m];
        assert_eq!(run(&mut node, &down_onto_a_box, pushed), planned);
        // A normal landing takes its load in the last millimetres: not early.
        let mut node = WbikNode::from_params(&model, &params).expect("node");
        let landing = [(0.03, 0.0), (0.5 * height, load), (0.0, load)];
        assert_eq!(run(&mut node, &landing, calm), [0.03, 0.5 * height, 0.0]);
        // Off (`swing.early_contact_height_m = 0`): the plan's heights.
        let mut off = params;
        off.swing.early_contact_height_m = 0.0;
        let mut node = WbikNode::from_params(&model, &off).expect("node");
        assert_eq!(run(&mut node, &down_onto_a_box, calm), planned);
    }

    #[test]
    fn com_and_feet_land_where_asked_within_the_tolerances() {
        let model = RobotModel::builtin().expect("model");
        let (pelvis, q) = capstep_robot::stand(&model, 0.77, 0.11).expect("stand");
        let mut node = WbikNode::new(&model, &pelvis, &q, &WalkingParams::paper()).expect("node");
        let l_sole = model.link("l_sole").expect("sole");
        let r_sole = model.link("r_sole").expect("sole");
        let mut seed = 7u64;
        let mut rand = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut worst_iterations = 0;
        for _ in 0..200 {
            let left = Vector3::new(0.3 * rand(), 0.11 + 0.05 * rand(), 0.05 * (rand() + 0.5));
            let right = Vector3::new(0.3 * rand(), -0.11 + 0.05 * rand(), 0.0);
            let mid = 0.5 * (left + right);
            let com = Vector3::new(
                mid.x + 0.05 * rand(),
                mid.y + 0.1 * rand(),
                0.77 + 0.02 * rand(),
            );
            let poses = [left, right].map(|p| Isometry3::translation(p.x, p.y, p.z));
            node.solve(&com, &poses).expect("solvable");
            worst_iterations = worst_iterations.max(node.iterations);
            assert!(
                (node.com() - com).norm() < 1e-4,
                "CoM {} vs {com}",
                node.com()
            );
            let s = node.stance();
            assert!((s[l_sole].translation.vector - left).norm() < 1e-4);
            assert!((s[r_sole].translation.vector - right).norm() < 1e-4);
            assert!(s[l_sole].rotation.angle() < 1e-3 && s[r_sole].rotation.angle() < 1e-3);
            assert!(s[0].rotation.angle() < 1e-12, "pelvis upright");
            for (v, j) in node.q.iter().zip(model.joints()) {
                assert!(
                    *v >= j.lower - 1e-9 && *v <= j.upper + 1e-9,
                    "{} = {v}",
                    j.name
                );
            }
        }
        assert!(
            worst_iterations <= 4,
            "{worst_iterations} Newton iterations"
        );
        // A sole out of reach is an error, not a wrong posture.
        let far = [
            Isometry3::translation(0.0, 0.11, 0.0),
            Isometry3::translation(0.9, -0.11, 0.0),
        ];
        assert!(node.solve(&Vector3::new(0.0, 0.0, 0.77), &far).is_err());
    }

    #[test]
    fn plans_apply_from_their_valid_tick_and_end_with_their_horizon() {
        let model = RobotModel::builtin().expect("model");
        let (pelvis, q) = capstep_robot::stand(&model, 0.77, 0.11).expect("stand");
        let mut node = WbikNode::new(&model, &pelvis, &q, &WalkingParams::paper()).expect("node");
        let mut plan = plan(1005, [[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]], 0.77, 9.81);
        plan.header.tick = 1000;
        plan.header.seq = 3;
        plan.state0 = [[0.01, 0.1, 0.0], [0.0, 0.0, 0.0]];
        node.on_plan(&plan);
        assert_eq!(node.targets(1004), Err(WbikError::NoPlan(1004)));
        node.targets(1005).expect("valid from 1005");
        assert_eq!(node.plan_seq, 3);
        // x(t) = 0.01 + 0.1 (t - 1.0) with no jerk.
        assert!((node.com().x - (0.01 + 0.1 * 0.005)).abs() < 1e-4);
        assert!(node.targets(2500).is_ok(), "within 1.5 s");
        assert_eq!(node.targets(2600), Err(WbikError::NoPlan(2600)));
    }

    #[test]
    fn the_feet_carry_on_ahead_once_a_newer_plan_is_overdue() {
        let model = RobotModel::builtin().expect("model");
        let (pelvis, q) = capstep_robot::stand(&model, 0.77, 0.11).expect("stand");
        let mut node = WbikNode::new(&model, &pelvis, &q, &WalkingParams::paper()).expect("node");
        let start = [[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]];
        let mut p = plan(1005, start, 0.77, 9.81);
        p.header.tick = 1000;
        // The left foot lifting and moving forward: 1 cm ahead, 5 mm up per 50 ms sample.
        p.feet_ahead_dt = 0.05;
        for (k, f) in p.feet_ahead.iter_mut().enumerate() {
            let k = (k + 1) as f64;
            *f = [0.01 * k, 0.11, 0.005 * k, 0.0, 0.0, -0.11, 0.0, 0.0];
        }
        node.on_plan(&p);
        let left = |node: &mut WbikNode, tick| node.targets_at(tick).expect("covered").1[0].pos;
        // Until the next plan is due (tick 1010), the feet the plan gives at its start.
        assert_eq!(left(&mut node, 1005), Vector3::from(start[0]));
        assert_eq!(left(&mut node, 1010), Vector3::from(start[0]));
        // Then its feet ahead, 10 ms late: half way to the first sample, on it, past the last.
        assert!((left(&mut node, 1035) - Vector3::new(0.005, 0.11, 0.0025)).norm() < 1e-9);
        assert!((left(&mut node, 1060) - Vector3::new(0.01, 0.11, 0.005)).norm() < 1e-9);
        assert!((left(&mut node, 1900) - Vector3::new(0.16, 0.11, 0.08)).norm() < 1e-9);
        // A plan without feet ahead keeps its feet.
        let mut q = plan(1905, start, 0.77, 9.81);
        q.header.tick = 1900;
        q.t0 = 1.9;
        node.on_plan(&q);
        assert_eq!(left(&mut node, 2100), Vector3::from(start[0]));
    }

    #[test]
    fn overdue_the_soles_zmp_lies_off_the_plans_pivot_by_the_swing_legs_share() {
        let model = RobotModel::builtin().expect("model");
        let (pelvis, q) = capstep_robot::stand(&model, 0.77, 0.11).expect("stand");
        let params = WalkingParams::paper();
        let k = params.model.swing_leg_cmp_gain_s2;
        assert!(k > 0.0);
        let mut node = WbikNode::new(&model, &pelvis, &q, &params).expect("node");
        let start = [[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]];
        let mut p = plan(1005, start, 0.77, 9.81);
        p.header.tick = 1000;
        // The left foot in the air, accelerating forward at 4 m/s^2.
        p.feet_ahead_dt = 0.05;
        for (i, f) in p.feet_ahead.iter_mut().enumerate() {
            let tau = (i + 1) as f64 * 0.05;
            *f = [2.0 * tau * tau, 0.11, 0.02, 0.0, 0.0, -0.11, 0.0, 0.0];
        }
        node.on_plan(&p);
        assert!(node.targets_at(1200).is_ok());
        let t = capstep_node::tick_s(1200);
        let z = node.sole_zmp(t, [0.1, -0.02]);
        assert!((z[0] - (0.1 + 4.0 * k)).abs() < 1e-9, "{z:?}");
        assert!((z[1] + 0.02).abs() < 1e-12, "{z:?}");
        // With legs without mass of their own the pivot is the soles' ZMP.
        let mut massless = params;
        massless.model.swing_leg_cmp_gain_s2 = 0.0;
        let mut node = WbikNode::new(&model, &pelvis, &q, &massless).expect("node");
        node.on_plan(&p);
        assert!(node.targets_at(1200).is_ok());
        assert_eq!(node.sole_zmp(t, [0.1, -0.02]), [0.1, -0.02]);
    }

    #[test]
    fn the_com_height_of_a_plan_is_taken_with_the_parameters_gravity() {
        let model = RobotModel::builtin().expect("model");
        let (pelvis, q) = capstep_robot::stand(&model, 0.77, 0.11).expect("stand");
        let mut params = WalkingParams::paper();
        params.model.gravity_mps2 = 9.7;
        let mut node = WbikNode::new(&model, &pelvis, &q, &params).expect("node");
        node.on_plan(&plan(
            1000,
            [[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]],
            0.75,
            9.7,
        ));
        node.targets(1000).expect("step");
        assert!(
            (node.com_height - 0.75).abs() < 1e-12,
            "{}",
            node.com_height
        );
    }

    #[test]
    fn from_params_its_outputs_depend_on_its_inputs_only_not_on_a_standing_posture_of_its_own() {
        // As a process and in lockstep alike, the posture Newton's method starts from comes from
        // the first plan, whatever the parameters' standing height.
        let model = RobotModel::builtin().expect("model");
        let mut low = WalkingParams::paper();
        low.model.com_height_m = 0.70;
        let mut plan = plan(1000, [[0.02, 0.1, 0.0], [0.02, -0.1, 0.0]], 0.77, 9.81);
        plan.state0 = [[0.02, 0.05, 0.0], [0.0, 0.0, 0.0]];
        let targets = |params: &WalkingParams| {
            let mut node = WbikNode::from_params(&model, params).expect("node");
            node.on_plan(&plan);
            (1000..1010)
                .map(|k| node.targets(k).expect("targets").position)
                .collect::<Vec<_>>()
        };
        let a = targets(&WalkingParams::paper());
        let b = targets(&low);
        assert!(
            a == b,
            "the targets differ with the parameters' standing height"
        );
    }
}
