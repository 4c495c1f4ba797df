//! What a simulated run's ground truth says about it: whether and when the robot fell, the steps
//! it took, how far its capture point strayed, how well the estimator followed. One accumulator
//! serves the single-process run (fed tick by tick) and the process-group run (fed from its log).

use capstep_msg::topics;
use capstep_msg::{SimTruth, StateEstimate};
use serde::{Deserialize, Serialize};

/// The robot has fallen when its pelvis is below this height \[m\] (standing: about 0.86 m; a
/// squat within the joint limits stays above 0.6 m) or anything but the soles touches the ground.
pub const FALL_PELVIS_HEIGHT_M: f64 = 0.55;

/// How far the estimator's output is from the simulator's ground truth over a run.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct EstimatorAccuracy {
    /// Largest CoM position error, horizontal \[m\].
    pub com_max_m: f64,
    /// RMS CoM position error, horizontal \[m\].
    pub com_rms_m: f64,
    /// RMS error of the CoM's horizontal position from the soles' mid-point \[m\]: what balance
    /// depends on, without the drift of leg odometry that the world position carries (and that
    /// the pattern generator's support frame takes out of the CP error).
    pub com_from_feet_rms_m: f64,
    /// RMS CoM velocity error, horizontal [m/s].
    pub com_velocity_rms_mps: f64,
    /// Largest tilt error (roll and pitch) \[rad\].
    pub tilt_max_rad: f64,
    /// Largest error of the base's heading \[rad\]: the gyro's integral drifts, and nothing in
    /// the estimator observes the heading.
    pub yaw_max_rad: f64,
    /// The heading's error at the last estimate \[rad\]: its drift over the run.
    pub yaw_last_rad: f64,
    /// Ticks in which the estimated contact of a foot differed from the truth (sole load > 5 % of
    /// m g).
    pub contact_mismatch_ticks: u64,
}

/// A sole has left its load below this share of m g ...
const UNLOADED_SHARE: f64 = 0.02;
/// ... and taken it above this one (hysteresis against the chatter of a landing).
const LOADED_SHARE: f64 = 0.2;

/// How far a sole rises after leaving its load for that to count as a step \[m\].
const STEP_RISE_M: f64 = 0.01;

/// The accumulator.
#[derive(Debug, Clone)]
pub struct Outcome {
    weight_n: f64,
    omega: f64,
    /// Simulated time of the first fall \[s\].
    pub fell_at_s: Option<f64>,
    /// Steps of either foot: a sole's load falls below 2 % of m g after it carried 20 %
    /// (hysteresis against the chatter of a landing), and the sole then rises 1 cm above where
    /// it left its load (a foot that bounces as it lands is not a step).
    pub steps_taken: u64,
    loaded: [bool; 2],
    /// Height of each sole when it last left its load, until it has risen as a step \[m\].
    unloaded_at: [Option<f64>; 2],
    /// Highest sole height of the right and left foot \[m\].
    pub max_sole_height_m: [f64; 2],
    /// Largest horizontal distance of the true capture point from the soles' mid-point before a
    /// fall \[m\].
    pub max_cp_offset_m: f64,
    n: u64,
    com_sq: f64,
    com_feet_sq: f64,
    vel_sq: f64,
    accuracy: EstimatorAccuracy,
}

impl Outcome {
    /// For a robot of weight `weight_n` \[N\] whose CoM stands `com_height_m` \[m\] high.
    pub fn new(weight_n: f64, com_height_m: f64) -> Self {
        Self {
            weight_n,
            omega: (9.81 / com_height_m).sqrt(),
            fell_at_s: None,
            steps_taken: 0,
            loaded: [false; 2],
            unloaded_at: [None; 2],
            max_sole_height_m: [0.0; 2],
            max_cp_offset_m: 0.0,
            n: 0,
            com_sq: 0.0,
            com_feet_sq: 0.0,
            vel_sq: 0.0,
            accuracy: EstimatorAccuracy::default(),
        }
    }

    /// One truth sample.
    pub fn add_truth(&mut self, truth: &SimTruth) {
        if self.fell_at_s.is_none()
            && (truth.base_position[2] < FALL_PELVIS_HEIGHT_M || truth.other_contact)
        {
            self.fell_at_s = Some(truth.time);
        }
        for k in 0..2 {
            self.max_sole_height_m[k] =
                self.max_sole_height_m[k].max(truth.sole_position[3 * k + 2]);
            let load = truth.sole_force[3 * k + 2] / self.weight_n;
            let height = truth.sole_position[3 * k + 2];
            if self.loaded[k] && load < UNLOADED_SHARE {
                self.loaded[k] = false;
                self.unloaded_at[k] = Some(height);
            } else if !self.loaded[k] && load > LOADED_SHARE {
                self.loaded[k] = true;
                self.unloaded_at[k] = None;
            }
            if self.unloaded_at[k].is_some_and(|h| height > h + STEP_RISE_M) {
                self.steps_taken += 1;
                self.unloaded_at[k] = None;
            }
        }
        if self.fell_at_s.is_none() {
            let mid = [
                0.5 * (truth.sole_position[0] + truth.sole_position[3]),
                0.5 * (truth.sole_position[1] + truth.sole_position[4]),
            ];
            let cp = [0, 1].map(|a| truth.com[a] + truth.com_velocity[a] / self.omega - mid[a]);
            self.max_cp_offset_m = self.max_cp_offset_m.max(cp[0].hypot(cp[1]));
        }
    }

    /// An estimate against the truth of the same tick.
    pub fn add_estimate(&mut self, e: &StateEstimate, t: &SimTruth) {
        let dc = ((e.com_pos[0] - t.com[0]).powi(2) + (e.com_pos[1] - t.com[1]).powi(2)).sqrt();
        let dv =
            (e.com_vel[0] - t.com_velocity[0]).powi(2) + (e.com_vel[1] - t.com_velocity[1]).powi(2);
        self.n += 1;
        self.com_sq += dc * dc;
        self.vel_sq += dv;
        // The estimate's feet are (left, right), the truth's soles (right, left): the mid-point
        // is the same either way.
        for a in 0..2 {
            let est = e.com_pos[a] - 0.5 * (e.feet[0][a] + e.feet[1][a]);
            let tru = t.com[a] - 0.5 * (t.sole_position[a] + t.sole_position[3 + a]);
            self.com_feet_sq += (est - tru).powi(2);
        }
        let acc = &mut self.accuracy;
        acc.com_max_m = acc.com_max_m.max(dc);
        let est = capstep_estimator::orientation(e);
        let [w, x, y, z] = t.base_orientation;
        let truth =
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        let up_e = est * nalgebra::Vector3::z();
        let up_t = truth * nalgebra::Vector3::z();
        acc.tilt_max_rad = acc.tilt_max_rad.max(up_e.angle(&up_t));
        let yaw_error =
            capstep_common::plane::angle_diff(est.euler_angles().2, truth.euler_angles().2);
        acc.yaw_last_rad = yaw_error;
        acc.yaw_max_rad = acc.yaw_max_rad.max(yaw_error.abs());
        // The estimate's contact is (left, right); the truth's sole forces (right, left).
        let truth_contact = [
            t.sole_force[5] > 0.05 * self.weight_n,
            t.sole_force[2] > 0.05 * self.weight_n,
        ];
        if truth_contact != e.contact {
            acc.contact_mismatch_ticks += 1;
        }
    }

    /// The estimator's accuracy so far.
    pub fn accuracy(&self) -> EstimatorAccuracy {
        let n = self.n.max(1) as f64;
        EstimatorAccuracy {
            com_rms_m: (self.com_sq / n).sqrt(),
            com_from_feet_rms_m: (self.com_feet_sq / n).sqrt(),
            com_velocity_rms_mps: (self.vel_sq / n).sqrt(),
            ..self.accuracy
        }
    }
}

/// How far a true touchdown may lie in time from the planned one it is compared with \[s\]: a
/// swing that lands early or late by more than this is not the step the plan meant.
const TOUCHDOWN_PAIRING_S: f64 = 0.2;

/// Where the feet landed against where the plans put them.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct TouchdownErrors {
    /// Touchdowns compared: a sole taking its load (above 20 % of m g after it fell below 2 %)
    /// within 0.2 s of a planned touchdown of the same foot, before any fall.
    pub count: u64,
    /// Largest horizontal distance between the step taken (the landing sole from the other one,
    /// true) and the step planned (the landing foot from the other one, in the plan at its
    /// planned touchdown) \[m\]: the swing's tracking, frame-free.
    pub max_m: f64,
    /// When the largest one landed \[s\].
    pub max_at_s: f64,
    /// The true touchdown's time less the planned one's, the largest in magnitude \[s\] (negative:
    /// the sole took its load early, as a swing foot that meets the ground on its way down).
    pub max_time_error_s: f64,
}

/// The step of foot `k` (0 left, 1 right) from the other one, horizontal.
fn step_vector(landing: [f64; 3], other: [f64; 3]) -> [f64; 2] {
    [landing[0] - other[0], landing[1] - other[1]]
}

/// Compares each true touchdown before `until_s` with the planned touchdown of the same foot
/// nearest in time, both on the bus clock (a process group's walk starts at an origin tick of its
/// own); plans and truth each in time order, `weight_n` = m g \[N\].
pub fn touchdown_errors(
    plans: &[capstep_msg::PatternPlan],
    truth: &[SimTruth],
    weight_n: f64,
    until_s: f64,
) -> TouchdownErrors {
    // Planned touchdowns: a foot's planned contact turning on. Plans' feet are (left, right).
    let mut planned: [Vec<(f64, [f64; 2])>; 2] = [Vec::new(), Vec::new()];
    let mut contact: Option<[bool; 2]> = None;
    for p in plans {
        if let Some(prev) = contact {
            for k in 0..2 {
                if !prev[k] && p.contact[k] {
                    let at = capstep_node::tick_s(p.header.tick);
                    planned[k].push((at, step_vector(p.feet[k], p.feet[1 - k])));
                }
            }
        }
        contact = Some(p.contact);
    }
    let mut out = TouchdownErrors::default();
    // The truth's soles are (right, left).
    let sole = |t: &SimTruth, k: usize| {
        let i = 3 * (1 - k);
        [
            t.sole_position[i],
            t.sole_position[i + 1],
            t.sole_position[i + 2],
        ]
    };
    let mut loaded = [true; 2];
    for t in truth.iter().take_while(|t| t.time < until_s) {
        let now = capstep_node::tick_s(t.header.tick);
        for (k, loaded) in loaded.iter_mut().enumerate() {
            let load = t.sole_force[3 * (1 - k) + 2] / weight_n;
            if *loaded && load < UNLOADED_SHARE {
                *loaded = false;
            } else if !*loaded && load > LOADED_SHARE {
                *loaded = true;
                let nearest = planned[k]
                    .iter()
                    .filter(|(tp, _)| (tp - now).abs() <= TOUCHDOWN_PAIRING_S)
                    .min_by(|a, b| (a.0 - now).abs().total_cmp(&(b.0 - now).abs()));
                if let Some((tp, plan)) = nearest {
                    let step = step_vector(sole(t, k), sole(t, 1 - k));
                    let e = (step[0] - plan[0]).hypot(step[1] - plan[1]);
                    out.count += 1;
                    if (now - tp).abs() > out.max_time_error_s.abs() {
                        out.max_time_error_s = now - tp;
                    }
                    if e > out.max_m {
                        out.max_m = e;
                        out.max_at_s = t.time;
                    }
                }
            }
        }
    }
    out
}

/// What a walking run's summary and plots are made of: every plan, ground-truth sample and
/// estimate, in order. A lockstep run collects them as it goes; a process group's are read from
/// its log.
#[derive(Debug, Clone, Default)]
pub struct RunSamples {
    /// `plan/pattern`.
    pub plans: Vec<capstep_msg::PatternPlan>,
    /// `sim/truth`.
    pub truth: Vec<capstep_msg::SimTruth>,
    /// `state/estimate`.
    pub estimates: Vec<capstep_msg::StateEstimate>,
}

impl RunSamples {
    /// Empty, with room for a run of `ticks` ticks.
    pub fn with_capacity(ticks: usize) -> Self {
        Self {
            plans: Vec::with_capacity(
                (capstep_node::tick_s(ticks as u64) * topics::PLAN_PATTERN.spec.rate_hz) as usize
                    + 1,
            ),
            truth: Vec::with_capacity(ticks),
            estimates: Vec::with_capacity(ticks),
        }
    }

    /// From an MCAP log.
    ///
    /// # Errors
    /// The log cannot be read.
    pub fn of_log(log: &[u8]) -> Result<Self, capstep_record::RecordError> {
        Ok(Self {
            plans: capstep_record::read_messages(log, &topics::PLAN_PATTERN)?,
            truth: capstep_record::read_messages(log, &topics::SIM_TRUTH)?,
            estimates: capstep_record::read_messages(log, &topics::STATE_ESTIMATE)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstep_msg::{Header, PatternPlan};

    const WEIGHT: f64 = 1000.0;

    /// A plan at `t0` with the left foot at the origin, the right one at `right`, right in
    /// contact or not.
    fn plan(t0: f64, right: [f64; 3], right_down: bool) -> PatternPlan {
        PatternPlan {
            header: Header {
                tick: (t0 * 1e3).round() as u64,
                ..Header::default()
            },
            // The walk's own time counts from an origin: the comparison is on the bus clock.
            t0: t0 - 0.2,
            feet: [[0.0, 0.11, 0.0], right],
            contact: [true, right_down],
            ..PatternPlan::default()
        }
    }

    /// Truth at `t` with the left sole at (0.01, 0.11), the right one at `right` carrying `load`
    /// of m g.
    fn truth(t: f64, right: [f64; 3], load: f64) -> SimTruth {
        SimTruth {
            header: Header {
                tick: (t * 1e3).round() as u64,
                ..Header::default()
            },
            time: t,
            sole_position: [right[0], right[1], right[2], 0.01, 0.11, 0.0],
            sole_force: [0.0, 0.0, load * WEIGHT, 0.0, 0.0, (1.0 - load) * WEIGHT],
            ..SimTruth::default()
        }
    }

    #[test]
    fn a_step_is_compared_with_the_plan_nearest_in_time_and_frame_free() {
        let plans = [
            plan(1.0, [0.0, -0.11, 0.0], true),
            plan(1.1, [-0.1, -0.11, 0.05], false),
            plan(1.8, [-0.2, -0.11, 0.0], true),
        ];
        // The right foot lifts, then lands 0.05 s early, 3 cm short (relative to the left sole,
        // which stands 1 cm ahead of where the plan has it: that offset is not an error).
        let truth = [
            truth(1.0, [0.01, -0.11, 0.0], 0.5),
            truth(1.2, [-0.05, -0.11, 0.05], 0.0),
            truth(1.75, [-0.16, -0.11, 0.0], 0.5),
        ];
        let e = touchdown_errors(&plans, &truth, WEIGHT, f64::INFINITY);
        assert_eq!(e.count, 1);
        assert!((e.max_m - 0.03).abs() < 1e-12, "{e:?}");
        assert!((e.max_at_s - 1.75).abs() < 1e-12);
        assert!((e.max_time_error_s + 0.05).abs() < 1e-12, "early");
        // A landing after the fall, or none within 0.2 s of a planned one, is not compared.
        assert_eq!(touchdown_errors(&plans, &truth, WEIGHT, 1.7).count, 0);
        let late = [
            truth[0],
            truth[1],
            self::truth(2.1, [-0.16, -0.11, 0.0], 0.5),
        ];
        assert_eq!(
            touchdown_errors(&plans, &late, WEIGHT, f64::INFINITY).count,
            0
        );
    }
}
