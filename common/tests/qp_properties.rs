//! Property tests of the dual active-set QP solver: on random strictly convex QPs (degenerate
//! ones included) its answer satisfies the KKT conditions, and on random problems of the MPC's
//! own structure (eq. 11-14 with the terminal term) it matches Clarabel's objective within 1e-6
//! and satisfies the constraints within 1e-9, cold or warm-started.

use capstep_common::mpc::{AxisInput, AxisMpc, StepBound};
use capstep_common::params::{QpSolverKind, WalkingParams};
use capstep_common::qp::{ActiveSetQp, QpFactor, QpStatus, SolveBudget, Unlimited};
use nalgebra::{DMatrix, Vector3};
use proptest::prelude::*;

/// Checks the KKT conditions of `min 1/2 x'Gx + c'x s.t. A x <= b` at (x, lambda).
fn assert_kkt(
    g: &DMatrix<f64>,
    c: &[f64],
    a: &[Vec<f64>],
    b: &[f64],
    x: &[f64],
    lambda: &[f64],
    tol: f64,
) {
    let n = x.len();
    let scale = g.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for r in 0..n {
        let gx: f64 = (0..n).map(|k| g[(r, k)] * x[k]).sum();
        let at: f64 = (0..a.len()).map(|i| a[i][r] * lambda[i]).sum();
        let res = gx + c[r] + at;
        assert!(res.abs() <= tol * scale, "stationarity row {r}: {res}");
    }
    for i in 0..a.len() {
        let slack = b[i] - (0..n).map(|k| a[i][k] * x[k]).sum::<f64>();
        assert!(slack >= -1e-9, "primal row {i}: {slack}");
        assert!(lambda[i] >= 0.0, "dual row {i}: {}", lambda[i]);
        assert!(
            (lambda[i] * slack).abs() <= tol * scale,
            "complementarity row {i}: {} * {slack}",
            lambda[i]
        );
    }
}

/// A random dense QP: G = M M' + eps I, rows around a point x0 at which about a third of them
/// are active (slack 0), some rows repeated (degenerate active sets).
fn random_qp(
    n: usize,
    rows: usize,
    vals: &[f64],
) -> (DMatrix<f64>, Vec<f64>, Vec<Vec<f64>>, Vec<f64>) {
    let mut it = vals.iter().cycle().copied();
    let mut next = move || it.next().unwrap_or(0.0);
    let m = DMatrix::from_fn(n, n, |_, _| next());
    let g = &m * m.transpose() + DMatrix::identity(n, n) * 0.05;
    let c: Vec<f64> = (0..n).map(|_| 3.0 * next()).collect();
    let x0: Vec<f64> = (0..n).map(|_| next()).collect();
    let mut a: Vec<Vec<f64>> = Vec::new();
    let mut b = Vec::new();
    for i in 0..rows {
        if i % 5 == 4 && i > 0 {
            // A repeated row: the same constraint twice.
            let (r, bb) = (a[i - 1].clone(), b[i - 1]);
            a.push(r);
            b.push(bb);
            continue;
        }
        let row: Vec<f64> = (0..n).map(|_| next()).collect();
        let ax: f64 = row.iter().zip(&x0).map(|(p, q)| p * q).sum();
        let slack = if i % 3 == 0 { 0.0 } else { next().abs() };
        a.push(row);
        b.push(ax + slack);
    }
    (g, c, a, b)
}

fn flat(a: &[Vec<f64>]) -> Vec<f64> {
    a.iter().flatten().copied().collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_feasible_qps_are_solved_to_their_kkt_conditions(
        n in 1usize..14,
        rows in 1usize..32,
        vals in prop::collection::vec(-1.0f64..1.0, 64),
    ) {
        let (g, c, a, b) = random_qp(n, rows, &vals);
        let factor = QpFactor::new(&g).expect("positive definite");
        let mut qp = ActiveSetQp::new(n, rows, 500);
        let st = qp.solve(&factor, None, &c, &flat(&a), &b, &mut Unlimited);
        prop_assert_eq!(st, QpStatus::Solved);
        assert_kkt(&g, &c, &a, &b, qp.solution(), qp.multipliers(), 1e-8);
        // Warm-started on its own active set, the same problem is solved at once, to the same point.
        let x = qp.solution().to_vec();
        let st = qp.solve(&factor, None, &c, &flat(&a), &b, &mut Unlimited);
        prop_assert_eq!(st, QpStatus::Solved);
        prop_assert_eq!(qp.iterations(), 0);
        for (p, q) in x.iter().zip(qp.solution()) {
            prop_assert!((p - q).abs() < 1e-9);
        }
    }

    #[test]
    fn a_rank_one_term_is_the_same_as_factorising_the_sum(
        n in 1usize..10,
        rows in 1usize..20,
        sigma in 0.0f64..50.0,
        vals in prop::collection::vec(-1.0f64..1.0, 48),
    ) {
        let (g, c, a, b) = random_qp(n, rows, &vals);
        let v: Vec<f64> = (0..n).map(|i| vals[(7 * i + 3) % vals.len()]).collect();
        let gv = nalgebra::DVector::from_column_slice(&v);
        let sum = &g + &gv * gv.transpose() * sigma;
        let mut qp = ActiveSetQp::new(n, rows, 500);
        let st = qp.solve(&QpFactor::new(&g).expect("pd"), Some((sigma, &v)), &c, &flat(&a), &b, &mut Unlimited);
        prop_assert_eq!(st, QpStatus::Solved);
        assert_kkt(&sum, &c, &a, &b, qp.solution(), qp.multipliers(), 1e-8);
    }

    #[test]
    fn the_mpc_qp_matches_clarabel(
        variant in 0usize..20,
        state in (-0.1f64..0.1, -0.6f64..0.6, -4.0f64..4.0),
        split in (1usize..7, 1usize..9),
        dz in -0.4f64..0.4,
        blend in 0.0f64..1.0,
        steps in (0.0f64..0.5, 0.0f64..0.5, prop::bool::ANY),
        terminal in (prop::sample::select(vec![0.0, 1.0e4, 3.0e4]), 0.0f64..1.0, 0.0f64..1.0, -0.2f64..0.2),
    ) {
        let input_for = |mpc: &AxisMpc| -> AxisInput {
            let mut inp = mpc.blank_input();
            inp.variant = variant;
            inp.state = Vector3::new(state.0, state.1, state.2);
            let (k1, k2) = (split.0, split.0 + split.1);
            let n = mpc.horizon();
            for i in 0..n {
                // Support foot, then adjustable foothold 0, then 1; a blend at each change.
                let (c, w0, w1) = if i < k1 {
                    (-0.11, 0.0, 0.0)
                } else if i == k1 {
                    (-0.11 * (1.0 - blend) + 0.11 * blend, blend, 0.0)
                } else if i < k2 {
                    (0.11, 1.0, 0.0)
                } else if i == k2 {
                    (0.11 * (1.0 - blend) - 0.11 * blend, 1.0 - blend, blend)
                } else {
                    (-0.11, 0.0, 1.0)
                };
                inp.zmp_ref[i] = c;
                inp.zmp_des[i] = c + dz;
                inp.selection[(i, 0)] = w0;
                inp.selection[(i, 1)] = w1;
            }
            // Reference steps anywhere in and around the limits: step limits active too.
            inp.steps[0] = StepBound { active: true, sigma: 1.0, d: 0.1 + steps.0, chained: false, lo: 0.18, hi: 0.30 };
            inp.steps[1] = StepBound { active: true, sigma: -1.0, d: -(0.1 + steps.1), chained: steps.2, lo: 0.18, hi: 0.30 };
            inp.terminal_cp = terminal.3;
            inp.terminal_cp_df[0] = terminal.1;
            inp.terminal_cp_df[1] = terminal.2;
            inp
        };
        let mut p = WalkingParams::paper();
        p.mpc.terminal_cp_weight = terminal.0;
        let mut fast = AxisMpc::new(&p).expect("setup");
        p.mpc.solver = QpSolverKind::Clarabel;
        let mut reference = AxisMpc::new(&p).expect("setup");
        let inp = input_for(&fast);
        fast.solve(&inp, &mut Unlimited).expect("active-set solves");
        reference.solve(&inp, &mut Unlimited).expect("clarabel solves");
        let qp = fast.dense_problem();
        prop_assert_eq!(&qp, &reference.dense_problem());
        let (xa, _) = fast.raw_solution();
        let (xc, _) = reference.raw_solution();
        let (ja, jc) = (qp.objective(xa), qp.objective(xc));
        prop_assert!((ja - jc).abs() <= 1e-6 * jc.abs().max(1.0), "objective {} vs Clarabel {}", ja, jc);
        prop_assert!(qp.max_violation(xa) <= 1e-9);
        // The projected plan is feasible too.
        let sol = fast.last_solution();
        let mut v: Vec<f64> = sol.zmp.iter().copied().collect();
        v.extend_from_slice(&sol.df[..fast.adjustable()]);
        prop_assert!(qp.max_violation(&v) <= 1e-9);
    }
}

#[test]
fn an_infeasible_qp_is_a_status_not_a_panic() {
    // x <= -1 and x >= 1, with a free second variable.
    let g = DMatrix::identity(2, 2);
    let factor = QpFactor::new(&g).expect("pd");
    let mut qp = ActiveSetQp::new(2, 3, 100);
    let a = [1.0, 0.0, -1.0, 0.0, 0.0, 1.0];
    let b = [-1.0, -1.0, 5.0];
    assert_eq!(
        qp.solve(&factor, None, &[0.0, 0.0], &a, &b, &mut Unlimited),
        QpStatus::Infeasible
    );
    // The workspace is usable afterwards, and a failed solve leaves no warm start behind.
    let b = [1.0, 1.0, 5.0];
    assert_eq!(
        qp.solve(&factor, None, &[-3.0, 0.0], &a, &b, &mut Unlimited),
        QpStatus::Solved
    );
    assert!((qp.solution()[0] - 1.0).abs() < 1e-12);
}

#[test]
fn bounds_on_iterations_and_time_are_statuses() {
    let (g, c, a, b) = random_qp(8, 24, &[0.3, -0.7, 0.9, 0.1, -0.4, 0.55, -0.25, 0.8, -0.9]);
    let factor = QpFactor::new(&g).expect("pd");
    let mut full = ActiveSetQp::new(8, 24, 500);
    assert_eq!(
        full.solve(&factor, None, &c, &flat(&a), &b, &mut Unlimited),
        QpStatus::Solved
    );
    assert!(full.iterations() >= 2, "{}", full.iterations());
    let mut short = ActiveSetQp::new(8, 24, 1);
    assert_eq!(
        short.solve(&factor, None, &c, &flat(&a), &b, &mut Unlimited),
        QpStatus::MaxIterations
    );
    struct Spent;
    impl SolveBudget for Spent {
        fn exhausted(&mut self) -> bool {
            true
        }
    }
    assert_eq!(
        full.solve(&factor, None, &c, &flat(&a), &b, &mut Spent),
        QpStatus::TimeLimit
    );
    // Bad data: a status, nothing solved.
    let mut bad = c.clone();
    bad[0] = f64::NAN;
    assert_eq!(
        full.solve(&factor, None, &bad, &flat(&a), &b, &mut Unlimited),
        QpStatus::Unsolved
    );
    assert!(QpFactor::new(&(-DMatrix::<f64>::identity(3, 3))).is_err());
}

#[test]
fn a_warm_start_on_a_changed_problem_reaches_the_cold_optimum() {
    // A sequence of problems like consecutive ticks: the bounds move a little each time.
    let (g, c, a, b0) = random_qp(
        10,
        28,
        &[
            0.2, -0.6, 0.8, 0.15, -0.45, 0.5, -0.3, 0.7, -0.85, 0.35, 0.05,
        ],
    );
    let factor = QpFactor::new(&g).expect("pd");
    let mut warm = ActiveSetQp::new(10, 28, 500);
    let mut cold = ActiveSetQp::new(10, 28, 500);
    let (mut warm_iters, mut cold_iters) = (0, 0);
    for k in 0..40 {
        let b: Vec<f64> = b0
            .iter()
            .enumerate()
            .map(|(i, v)| v + 0.05 * ((k as f64) * 0.3 + i as f64).sin())
            .collect();
        assert_eq!(
            warm.solve(&factor, None, &c, &flat(&a), &b, &mut Unlimited),
            QpStatus::Solved
        );
        cold.reset_warm_start();
        assert_eq!(
            cold.solve(&factor, None, &c, &flat(&a), &b, &mut Unlimited),
            QpStatus::Solved
        );
        for (p, q) in warm.solution().iter().zip(cold.solution()) {
            assert!((p - q).abs() < 1e-8, "tick {k}: {p} vs {q}");
        }
        assert_kkt(&g, &c, &a, &b, warm.solution(), warm.multipliers(), 1e-8);
        warm_iters += warm.iterations();
        cold_iters += cold.iterations();
    }
    assert!(
        warm_iters < cold_iters,
        "warm {warm_iters} vs cold {cold_iters}"
    );
}
