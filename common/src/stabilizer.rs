//! The stabilizer (paper section 3.5): the desired ZMP of eq. 20 is distributed over the feet as
//! a vertical force and a CoP per foot, and damping controllers of eq. 25,
//! `deltad = k_damping (sigma_d - sigma_m) - delta / T_r`, track them by moving the soles of the
//! position-controlled legs: the difference of the feet's heights for the difference of their
//! forces, each sole's roll and pitch for its ankle torques.
//!
//! `T_r` pulls `delta` back to the neutral point: small in swing (retrieve it quickly before
//! landing), larger in support. Signs: a positive `delta` lowers a sole (force) or turns it against
//! the ground's torque (torque), so that a larger desired than measured load presses harder.

use crate::params::{FootParams, StabilizerParams};
use crate::plane::{rotate, unrotate};

/// One damping controller (one force or torque channel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DampingController {
    gain: f64,
    tr_support: f64,
    tr_swing: f64,
    delta: f64,
}

impl DampingController {
    /// A controller with damping gain `gain` and the recovery times of `params`, at the
    /// neutral point.
    pub fn new(gain: f64, params: &StabilizerParams) -> Self {
        Self {
            gain,
            tr_support: params.recovery_time_support_s,
            tr_swing: params.recovery_time_swing_s,
            delta: 0.0,
        }
    }

    /// Advances eq. 25 by `dt` \[s\] with `desired` and `measured` held over the step; the update
    /// is the exact solution of the linear ODE, stable for any `dt`. Non-finite inputs leave the
    /// state unchanged.
    pub fn update(&mut self, dt: f64, desired: f64, measured: f64, swing: bool) -> f64 {
        let tr = if swing {
            self.tr_swing
        } else {
            self.tr_support
        };
        let err = desired - measured;
        if !(dt.is_finite() && dt >= 0.0 && err.is_finite()) {
            return self.delta;
        }
        let decay = (-dt / tr).exp();
        self.delta = decay * self.delta + tr * (1.0 - decay) * self.gain * err;
        self.delta
    }

    /// Current correction.
    pub fn delta(&self) -> f64 {
        self.delta
    }
}

/// What the stabilizer reads of one foot this tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FootSense {
    /// Planned sole centre, x and y \[m\] (world).
    pub sole: [f64; 2],
    /// Planned heading of the sole \[rad\]: its F/T sensor measures along and across it.
    pub yaw: f64,
    /// Whether the plan has the foot on the ground.
    pub support: bool,
    /// Measured vertical force \[N\] (positive: load).
    pub force_z: f64,
    /// Measured torque about the sole centre, x and y [N m] (see [`torque_at_sole`]).
    pub torque: [f64; 2],
}

/// The correction of one sole: added to its planned pose by the whole-body IK.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SoleCorrection {
    /// Height offset \[m\] (negative: lower).
    pub dz: f64,
    /// Roll, about x \[rad\].
    pub roll: f64,
    /// Pitch, about y \[rad\].
    pub pitch: f64,
}

/// The torque about the sole centre, `height` \[m\] below an ankle F/T sensor that measures
/// `force` and `torque` (the ground's load, sensor frame): `tau_sole = tau - (0, 0, -h) x f`.
pub fn torque_at_sole(force: &[f64; 3], torque: &[f64; 3], height: f64) -> [f64; 2] {
    [torque[0] - height * force[1], torque[1] + height * force[0]]
}

/// The desired ZMP distributed over the feet (paper section 3.5: "from the commanded z_des, the
/// desired foot force and foot torque are calculated"): the share `alpha` of the load on the
/// right foot, and each foot's CoP, with `(1 - alpha) cop_left + alpha cop_right = zmp` whenever
/// `zmp` lies in the support region.
///
/// In double support `alpha` is where the ZMP projects onto the segment between the soles; the
/// rest of the ZMP (across that segment) moves both CoPs alike. In single support the stance
/// foot takes everything. Every CoP is kept on its sole (along and across it, wherever it points).
pub fn distribute(zmp: [f64; 2], feet: &[FootSense; 2], foot: &FootParams) -> (f64, [[f64; 2]; 2]) {
    let [l, r] = [feet[0].sole, feet[1].sole];
    let alpha = match (feet[0].support, feet[1].support) {
        (true, false) => 0.0,
        (false, true) => 1.0,
        _ => {
            let d = [r[0] - l[0], r[1] - l[1]];
            let dd = d[0] * d[0] + d[1] * d[1];
            if dd > 1e-12 {
                (((zmp[0] - l[0]) * d[0] + (zmp[1] - l[1]) * d[1]) / dd).clamp(0.0, 1.0)
            } else {
                0.5
            }
        }
    };
    let on_line = [0, 1].map(|a| l[a] + alpha * (r[a] - l[a]));
    let half = [foot.length_m * 0.5, foot.width_m * 0.5];
    let cop = [0, 1].map(|k| {
        let (s, yaw) = (feet[k].sole, feet[k].yaw);
        let along = unrotate(yaw, [zmp[0] - on_line[0], zmp[1] - on_line[1]]);
        let d = rotate(yaw, [0, 1].map(|a| along[a].clamp(-half[a], half[a])));
        [s[0] + d[0], s[1] + d[1]]
    });
    (alpha, cop)
}

/// Share of the measured total load above which a foot counts as on the ground.
const LOADED_SHARE: f64 = 0.25;

/// The stabilizer: one force-difference controller and a roll and a pitch controller per foot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stabilizer {
    foot: FootParams,
    force_difference: DampingController,
    ankle: [[DampingController; 2]; 2],
}

impl Stabilizer {
    /// At the neutral point, from validated parameters.
    pub fn new(params: &StabilizerParams, foot: &FootParams) -> Self {
        let torque = DampingController::new(params.torque_damping_gain, params);
        Self {
            foot: *foot,
            force_difference: DampingController::new(params.force_damping_gain, params),
            ankle: [[torque; 2]; 2],
        }
    }

    /// Advances the controllers by `dt` \[s\] towards the desired ZMP `zmp` (eq. 20, world x and
    /// y) and returns the corrections of the left and right sole.
    ///
    /// The load is split as measured in total (the MPC's CoM acceleration is not re-derived
    /// here): `f_left - f_right` tracks `(1 - 2 alpha) (f_left + f_right)` through the feet's
    /// height difference, with the support leg's `T_r` throughout so that a height difference
    /// found on uneven ground survives the next single support. Each foot's torque tracks its
    /// CoP under its measured load; a foot in swing returns to flat with the swing `T_r`.
    pub fn update(&mut self, dt: f64, zmp: [f64; 2], feet: &[FootSense; 2]) -> [SoleCorrection; 2] {
        let (alpha, cop) = distribute(zmp, feet, &self.foot);
        let total = feet[0].force_z.max(0.0) + feet[1].force_z.max(0.0);
        let measured = feet[0].force_z - feet[1].force_z;
        let dz = self
            .force_difference
            .update(dt, (1.0 - 2.0 * alpha) * total, measured, false);
        let mut out = [SoleCorrection::default(); 2];
        for (k, f) in feet.iter().enumerate() {
            let load = f.force_z.max(0.0);
            // Ground torque of a load at the CoP: tau_x = dy f, tau_y = -dx f (eq. 25's sigma_d).
            // In swing the sensor reads the foot's own inertia, not the ground: no error, only
            // the return to the neutral point.
            // A foot that carries a good part of the load is on the ground whatever the plan
            // says (it landed early, on debris): its torque is controlled.
            let on_ground = f.support || f.force_z > LOADED_SHARE * total;
            let (desired, measured) = if on_ground {
                // In the sole's frame, where its sensor measures.
                let o = unrotate(f.yaw, [cop[k][0] - f.sole[0], cop[k][1] - f.sole[1]]);
                let d = [o[1] * load, -o[0] * load];
                (d, f.torque)
            } else {
                ([0.0; 2], [0.0; 2])
            };
            let swing = !on_ground;
            // A positive delta turns the sole against the ground's torque, i.e. by -delta.
            let roll = self.ankle[k][0].update(dt, desired[0], measured[0], swing);
            let pitch = self.ankle[k][1].update(dt, desired[1], measured[1], swing);
            let half = 0.5 * dz;
            out[k] = SoleCorrection {
                dz: if k == 0 { -half } else { half },
                roll: -roll,
                pitch: -pitch,
            };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> StabilizerParams {
        StabilizerParams {
            force_damping_gain: 0.001,
            torque_damping_gain: 0.01,
            recovery_time_support_s: 0.5,
            recovery_time_swing_s: 0.05,
        }
    }

    #[test]
    fn matches_eq_25_integrated_finely() {
        let mut exact = DampingController::new(0.001, &params());
        let mut euler = 0.0;
        let p = params();
        for k in 0..2000 {
            let meas = 100.0 * (k as f64 * 0.001).sin();
            exact.update(0.001, 150.0, meas, false);
            for _ in 0..100 {
                euler += 1e-5
                    * (p.force_damping_gain * (150.0 - meas) - euler / p.recovery_time_support_s);
            }
        }
        assert!(
            (exact.delta() - euler).abs() < 1e-6,
            "{} vs {euler}",
            exact.delta()
        );
    }

    #[test]
    fn steady_state_and_return_to_neutral() {
        let mut c = DampingController::new(0.001, &params());
        for _ in 0..10_000 {
            c.update(0.001, 10.0, 0.0, false);
        }
        // Steady state of eq. 25: delta = k T_r (sigma_d - sigma_m).
        assert!((c.delta() - 0.001 * 0.5 * 10.0).abs() < 1e-9);
        // In swing with no error it returns to neutral with T_r = 0.05 s.
        for _ in 0..50 {
            c.update(0.001, 0.0, 0.0, true);
        }
        assert!((c.delta() - 0.005 * (-1.0f64).exp()).abs() < 1e-9);
        assert_eq!(c.update(0.001, f64::NAN, 0.0, true), c.delta());
    }

    fn foot() -> FootParams {
        FootParams {
            length_m: 0.22,
            width_m: 0.14,
        }
    }

    fn sense(sole: [f64; 2], support: bool) -> FootSense {
        FootSense {
            sole,
            support,
            ..FootSense::default()
        }
    }

    #[test]
    fn distribution_reproduces_the_zmp_and_keeps_cops_on_the_soles() {
        let feet = [sense([0.1, 0.11], true), sense([0.0, -0.11], true)];
        for zmp in [[0.05, 0.0], [0.08, 0.05], [0.0, -0.1], [0.04, 0.03]] {
            let (alpha, cop) = distribute(zmp, &feet, &foot());
            assert!((0.0..=1.0).contains(&alpha));
            for a in 0..2 {
                let z = (1.0 - alpha) * cop[0][a] + alpha * cop[1][a];
                assert!((z - zmp[a]).abs() < 1e-12, "{zmp:?}: {z}");
            }
        }
        // Single support: the stance foot takes the load, its CoP clamped to the sole.
        let single = [sense([0.1, 0.11], false), sense([0.0, -0.11], true)];
        let (alpha, cop) = distribute([0.3, -0.1], &single, &foot());
        assert_eq!(alpha, 1.0);
        assert!((cop[1][0] - 0.11).abs() < 1e-12 && (cop[1][1] + 0.1).abs() < 1e-12);
    }

    /// Two soles pressed into a stiff floor: a sole lowered by `d` gains `k d` of load, one
    /// rolled by `theta` about x moves its CoP towards -y (its +y edge lifts), one pitched
    /// by `theta` about y moves it towards +x. The stabilizer must bring the measured loads and
    /// CoPs to the distribution of the desired ZMP, which checks its signs against the physics.
    #[test]
    fn closed_loop_on_a_stiff_floor_reaches_the_distributed_load_and_cops() {
        let mut p = params();
        p.force_damping_gain = 0.0005;
        p.recovery_time_support_s = 100.0;
        let mut s = Stabilizer::new(&p, &foot());
        let (k_floor, k_rot, weight) = (2e5, 3e3, 800.0);
        let mut feet = [sense([0.0, 0.11], true), sense([0.0, -0.11], true)];
        let zmp = [0.04, 0.05];
        let mut corr = [SoleCorrection::default(); 2];
        for _ in 0..5000 {
            // Equal sinkage, plus what the height difference shifts from one foot to the other.
            let shift = 0.5 * k_floor * (corr[1].dz - corr[0].dz);
            let load = [0.5 * weight + shift, 0.5 * weight - shift];
            for k in 0..2 {
                feet[k].force_z = load[k];
                feet[k].torque = [-k_rot * corr[k].roll, -k_rot * corr[k].pitch];
            }
            corr = s.update(0.001, zmp, &feet);
        }
        let (alpha, cop) = distribute(zmp, &feet, &foot());
        let total = feet[0].force_z + feet[1].force_z;
        assert!((feet[1].force_z - alpha * total).abs() < 1.0, "{feet:?}");
        for k in 0..2 {
            let measured_cop = [
                feet[k].sole[0] - feet[k].torque[1] / feet[k].force_z,
                feet[k].sole[1] + feet[k].torque[0] / feet[k].force_z,
            ];
            for a in 0..2 {
                assert!(
                    (measured_cop[a] - cop[k][a]).abs() < 1e-3,
                    "foot {k}: {measured_cop:?} vs {:?}",
                    cop[k]
                );
            }
        }
    }

    #[test]
    fn torque_is_moved_from_the_sensor_to_the_sole() {
        // A load of 100 N at (0.02, -0.01) under a sensor 0.06 m up, with a 10 N push along +x:
        // tau_sensor = r x f with r = (0.02, -0.01, -0.06).
        let f = [10.0, 0.0, 100.0];
        let r = [0.02, -0.01, -0.06];
        let tau = [
            r[1] * f[2] - r[2] * f[1],
            r[2] * f[0] - r[0] * f[2],
            r[0] * f[1] - r[1] * f[0],
        ];
        let t = torque_at_sole(&f, &tau, 0.06);
        assert!((t[0] - (-0.01 * 100.0)).abs() < 1e-12);
        assert!((t[1] - (-0.02 * 100.0)).abs() < 1e-12);
    }
}
