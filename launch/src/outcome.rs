//! What a simulated run's ground truth says about it: whether and when the robot fell, the steps
//! it took, how far its capture point strayed, how well the estimator followed. One accumulator
//! serves the single-process run (fed tick by tick) and the process-group run (fed from its log).

use capstep_msg::{SimTruth, StateEstimate};
use serde::{Deserialize, Serialize};

/// The robot has fallen when its pelvis is below this height [m] (standing: about 0.86 m; a
/// squat within the joint limits stays above 0.6 m) or anything but the soles touches the ground.
pub const FALL_PELVIS_HEIGHT_M: f64 = 0.55;

/// How far the estimator's output is from the simulator's ground truth over a run.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct EstimatorAccuracy {
    /// Largest CoM position error, horizontal [m].
    pub com_max_m: f64,
    /// RMS CoM position error, horizontal [m].
    pub com_rms_m: f64,
    /// RMS error of the CoM's horizontal position from the soles' mid-point [m]: what balance
    /// depends on, without the drift of leg odometry that the world position carries (and that
    /// the pattern generator's support frame takes out of the CP error).
    pub com_from_feet_rms_m: f64,
    /// RMS CoM velocity error, horizontal [m/s].
    pub com_velocity_rms_mps: f64,
    /// Largest tilt error (roll and pitch) [rad].
    pub tilt_max_rad: f64,
    /// Ticks in which the estimated contact of a foot differed from the truth (sole load > 5 % of
    /// m g).
    pub contact_mismatch_ticks: u64,
}

/// How far a sole rises after leaving its load for that to count as a step [m].
const STEP_RISE_M: f64 = 0.01;

/// The accumulator.
#[derive(Debug, Clone)]
pub struct Outcome {
    weight_n: f64,
    omega: f64,
    /// Simulated time of the first fall [s].
    pub fell_at_s: Option<f64>,
    /// Steps of either foot: a sole's load falls below 2 % of m g after it carried 20 %
    /// (hysteresis against the chatter of a landing), and the sole then rises 1 cm above where
    /// it left its load (a foot that bounces as it lands is not a step).
    pub steps_taken: u64,
    loaded: [bool; 2],
    /// Height of each sole when it last left its load, until it has risen as a step [m].
    unloaded_at: [Option<f64>; 2],
    /// Highest sole height of the right and left foot [m].
    pub max_sole_height_m: [f64; 2],
    /// Largest horizontal distance of the true capture point from the soles' mid-point before a
    /// fall [m].
    pub max_cp_offset_m: f64,
    n: u64,
    com_sq: f64,
    com_feet_sq: f64,
    vel_sq: f64,
    accuracy: EstimatorAccuracy,
}

impl Outcome {
    /// For a robot of weight `weight_n` [N] whose CoM stands `com_height_m` [m] high.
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
            if self.loaded[k] && load < 0.02 {
                self.loaded[k] = false;
                self.unloaded_at[k] = Some(height);
            } else if !self.loaded[k] && load > 0.2 {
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
