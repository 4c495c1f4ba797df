//! Linear inverted pendulum and cart-table model (paper section 2.2-2.5).
//!
//! Per horizontal axis the state is `x = [x, xd, xdd]` (CoM position \[m\], velocity [m/s],
//! acceleration [m/s^2]), the input is the CoM jerk `u` [m/s^3] and the output the ZMP
//! `z = x - (h/g) xdd` \[m\] (eq. 2-3).

use nalgebra::{DMatrix, Matrix3, RowVector3, Vector3};

/// Discrete cart-table model with piecewise-constant jerk over `ts` (eq. 5):
/// `x_{k+1} = A x_k + B u_k`, `z_k = C x_k`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartTable {
    /// Sampling interval Ts \[s\].
    pub ts: f64,
    /// h / g [s^2].
    pub h_over_g: f64,
}

impl CartTable {
    /// Model for CoM height `h` \[m\], gravity `g` [m/s^2] and interval `ts` \[s\].
    pub fn new(ts: f64, com_height: f64, gravity: f64) -> Self {
        Self {
            ts,
            h_over_g: com_height / gravity,
        }
    }

    /// A of eq. 5.
    pub fn a(&self) -> Matrix3<f64> {
        let t = self.ts;
        Matrix3::new(1.0, t, t * t / 2.0, 0.0, 1.0, t, 0.0, 0.0, 1.0)
    }

    /// B of eq. 5.
    pub fn b(&self) -> Vector3<f64> {
        let t = self.ts;
        Vector3::new(t * t * t / 6.0, t * t / 2.0, t)
    }

    /// C of eq. 5: `[1, 0, -h/g]`.
    pub fn c(&self) -> RowVector3<f64> {
        RowVector3::new(1.0, 0.0, -self.h_over_g)
    }

    /// One step of eq. 5.
    pub fn step(&self, x: &Vector3<f64>, jerk: f64) -> Vector3<f64> {
        self.a() * x + self.b() * jerk
    }

    /// ZMP of a state, `C x` (eq. 3).
    pub fn zmp(&self, x: &Vector3<f64>) -> f64 {
        x[0] - self.h_over_g * x[2]
    }
}

/// State after time `dt` \[s\] of constant jerk `jerk` from `x`: the exact flow of eq. 3, used to
/// sample a plan between the MPC's samples.
pub fn advance(x: &Vector3<f64>, jerk: f64, dt: f64) -> Vector3<f64> {
    let (p, v, a) = (x[0], x[1], x[2]);
    Vector3::new(
        p + v * dt + a * dt * dt / 2.0 + jerk * dt * dt * dt / 6.0,
        v + a * dt + jerk * dt * dt / 2.0,
        a + jerk * dt,
    )
}

/// Prediction matrices of eq. 6-8 over `n` samples:
/// `X = Pps x + Ppu U`, `Xd = Pvs x + Pvu U`, `Z = Pzs x + Pzu U`, with `U` the `n` jerks.
///
/// The first interval may be shorter than Ts (`first` in (0, Ts]): the samples then lie on a grid
/// fixed in time, so that they coincide with the gait's support changes while the MPC runs every
/// control period (see [`crate::mpc`]). With `first = Ts` these are the matrices of eq. 6-8.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Pps, n x 3.
    pub pps: DMatrix<f64>,
    /// Ppu, n x n, lower triangular.
    pub ppu: DMatrix<f64>,
    /// Pvs, n x 3.
    pub pvs: DMatrix<f64>,
    /// Pvu, n x n, lower triangular.
    pub pvu: DMatrix<f64>,
    /// Pzs, n x 3.
    pub pzs: DMatrix<f64>,
    /// Pzu, n x n, lower triangular with a nonzero diagonal (Ts^3/6 - Ts h/g for a full interval).
    pub pzu: DMatrix<f64>,
}

impl Prediction {
    /// Builds the matrices in closed form; row i predicts the end of interval i, at
    /// `first + i Ts` after now.
    pub fn new(model: &CartTable, n: usize, first: f64) -> Self {
        let t = model.ts;
        let hg = model.h_over_g;
        let d1 = first;
        let mut pps = DMatrix::zeros(n, 3);
        let mut pvs = DMatrix::zeros(n, 3);
        let mut pzs = DMatrix::zeros(n, 3);
        let mut ppu = DMatrix::zeros(n, n);
        let mut pvu = DMatrix::zeros(n, n);
        let mut pzu = DMatrix::zeros(n, n);
        for i in 0..n {
            // Time from now to sample i, and from the end of the first interval to it.
            let tau = d1 + i as f64 * t;
            let s = i as f64 * t;
            pps[(i, 0)] = 1.0;
            pps[(i, 1)] = tau;
            pps[(i, 2)] = tau * tau / 2.0;
            pvs[(i, 1)] = 1.0;
            pvs[(i, 2)] = tau;
            pzs[(i, 0)] = 1.0;
            pzs[(i, 1)] = tau;
            pzs[(i, 2)] = tau * tau / 2.0 - hg;
            // The first jerk acts for d1, then its effect drifts for s.
            ppu[(i, 0)] = d1 * d1 * d1 / 6.0 + s * d1 * d1 / 2.0 + s * s * d1 / 2.0;
            pvu[(i, 0)] = d1 * d1 / 2.0 + s * d1;
            pzu[(i, 0)] = ppu[(i, 0)] - hg * d1;
            for j in 1..=i {
                // Jerk j acts for (i - j) full intervals after its own one.
                let d = (i - j) as f64;
                ppu[(i, j)] = (1.0 + 3.0 * d + 3.0 * d * d) * t * t * t / 6.0;
                pvu[(i, j)] = (1.0 + 2.0 * d) * t * t / 2.0;
                pzu[(i, j)] = ppu[(i, j)] - hg * t;
            }
        }
        Self {
            pps,
            ppu,
            pvs,
            pvu,
            pzs,
            pzu,
        }
    }
}

/// Capture point xi = x + xd / omega (eq. 15).
pub fn capture_point(pos: f64, vel: f64, omega: f64) -> f64 {
    pos + vel / omega
}

/// CoM dynamics xd = -omega (x - xi) (eq. 16).
pub fn com_velocity_from_cp(pos: f64, cp: f64, omega: f64) -> f64 {
    -omega * (pos - cp)
}

/// Capture-point dynamics xid = omega (xi - z) (eq. 17).
pub fn cp_velocity(cp: f64, zmp: f64, omega: f64) -> f64 {
    omega * (cp - zmp)
}

/// The ideal LIPM plant of the offline loop: `xdd = omega^2 (x - z) + F / M` (eq. 2 with an
/// external horizontal force F on the CoM), integrated with classical Runge-Kutta.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LipmPlant {
    /// CoM position \[m\].
    pub pos: f64,
    /// CoM velocity [m/s].
    pub vel: f64,
    omega2: f64,
    mass: f64,
}

impl LipmPlant {
    /// A plant at rest at `pos`.
    pub fn new(pos: f64, omega: f64, mass: f64) -> Self {
        Self {
            pos,
            vel: 0.0,
            omega2: omega * omega,
            mass,
        }
    }

    /// CoM acceleration for ZMP `zmp` and external force `force` \[N\].
    pub fn acceleration(&self, pos: f64, zmp: f64, force: f64) -> f64 {
        self.omega2 * (pos - zmp) + force / self.mass
    }

    /// Advances by `dt` with the ZMP given as a function of the time since the start of the step
    /// (evaluated at 0, dt/2 and dt) and a constant external force.
    pub fn step(&mut self, dt: f64, zmp_at: impl Fn(f64) -> f64, force: f64) {
        let (z0, zh, z1) = (zmp_at(0.0), zmp_at(dt / 2.0), zmp_at(dt));
        let (p, v) = (self.pos, self.vel);
        let k1p = v;
        let k1v = self.acceleration(p, z0, force);
        let k2p = v + dt / 2.0 * k1v;
        let k2v = self.acceleration(p + dt / 2.0 * k1p, zh, force);
        let k3p = v + dt / 2.0 * k2v;
        let k3v = self.acceleration(p + dt / 2.0 * k2p, zh, force);
        let k4p = v + dt * k3v;
        let k4v = self.acceleration(p + dt * k3p, z1, force);
        self.pos = p + dt / 6.0 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p);
        self.vel = v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::DVector;

    fn model() -> CartTable {
        CartTable::new(0.1, 0.77, 9.81)
    }

    #[test]
    fn prediction_matches_stepping_the_discrete_model() {
        let m = model();
        let n = 15;
        for first in [0.1, 0.005, 0.037] {
            let pred = Prediction::new(&m, n, first);
            let x0 = Vector3::new(0.03, -0.2, 0.7);
            let u = DVector::from_fn(n, |i, _| ((i as f64) * 0.7).sin() * 3.0 - 1.0);
            let pos = &pred.pps * x0 + &pred.ppu * &u;
            let vel = &pred.pvs * x0 + &pred.pvu * &u;
            let zmp = &pred.pzs * x0 + &pred.pzu * &u;
            // Step eq. 5 with A, B of the first interval, then of Ts.
            let m1 = CartTable { ts: first, ..m };
            let mut x = x0;
            for i in 0..n {
                x = if i == 0 {
                    m1.step(&x, u[i])
                } else {
                    m.step(&x, u[i])
                };
                assert_relative_eq!(pos[i], x[0], epsilon = 1e-12);
                assert_relative_eq!(vel[i], x[1], epsilon = 1e-12);
                assert_relative_eq!(zmp[i], (m.c() * x)[0], epsilon = 1e-12);
            }
        }
    }

    #[test]
    fn discrete_step_is_the_exact_flow() {
        let m = model();
        let x = Vector3::new(0.1, 0.3, -0.4);
        let a = m.step(&x, 2.5);
        // Two half steps of the continuous flow give the same state.
        let b = advance(&advance(&x, 2.5, 0.05), 2.5, 0.05);
        assert_relative_eq!(a, b, epsilon = 1e-14);
    }

    #[test]
    fn pzu_is_invertible_lower_triangular() {
        let p = Prediction::new(&model(), 10, 0.1);
        for i in 0..10 {
            assert!(p.pzu[(i, i)].abs() > 1e-4);
            for j in i + 1..10 {
                assert_eq!(p.pzu[(i, j)], 0.0);
            }
        }
    }

    #[test]
    fn cp_dynamics_are_consistent_with_the_lipm() {
        // eq. 16-17 follow from eq. 2 and 15: check by finite differences on the plant.
        let omega = (9.81f64 / 0.77).sqrt();
        let mut plant = LipmPlant::new(0.02, omega, 83.0);
        plant.vel = 0.15;
        let z = -0.01;
        let xi0 = capture_point(plant.pos, plant.vel, omega);
        assert_relative_eq!(
            com_velocity_from_cp(plant.pos, xi0, omega),
            plant.vel,
            epsilon = 1e-15
        );
        let dt = 1e-4;
        plant.step(dt, |_| z, 0.0);
        let xi1 = capture_point(plant.pos, plant.vel, omega);
        assert_relative_eq!((xi1 - xi0) / dt, cp_velocity(xi0, z, omega), epsilon = 1e-4);
    }

    #[test]
    fn plant_matches_the_analytic_pendulum() {
        // With a constant ZMP the CoM offset grows as cosh/sinh.
        let omega = (9.81f64 / 0.77).sqrt();
        let mut plant = LipmPlant::new(0.05, omega, 83.0);
        for _ in 0..1000 {
            plant.step(0.001, |_| 0.0, 0.0);
        }
        assert_relative_eq!(plant.pos, 0.05 * omega.cosh(), epsilon = 1e-9);
        assert_relative_eq!(plant.vel, 0.05 * omega * omega.sinh(), epsilon = 1e-9);
    }
}
