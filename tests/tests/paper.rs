//! The paper's cases in closed loop on the ideal LIPM plant: Figure 7 and the push experiment,
//! with the MPC started from the measured state (the LIPM scenarios' setting) and from its own
//! plan (the robot's, `mpc.initial_state = "plan"`).

use capstep_common::Side;
use capstep_common::params::InitialState;
use capstep_launch::runs::offline::{self, FootholdReport, Run};
use capstep_launch::runs::scenario::Disturbance;
use capstep_tests::load_scenario;

fn run(name: &str) -> Run {
    let s = load_scenario(name);
    match offline::run(&s, None) {
        Ok(r) => r,
        Err(e) => panic!("{name}: {e}"),
    }
}

fn lateral_variation(f: &FootholdReport) -> f64 {
    f.adjusted[1] - f.reference[1]
}

#[test]
fn figure_7_lateral_footsteps_adjust_within_the_step_limits() {
    let scenario = load_scenario("paper-fig7.toml");
    let p = scenario.params;
    let width = scenario.walk.step_width_m;
    let run = run("paper-fig7.toml");
    let s = &run.summary;
    assert!(!s.fell, "the pattern stays capturable: {s:?}");

    // Footholds landed after the perturbation starts at 4.4 s.
    let after: Vec<&FootholdReport> = s
        .footholds
        .iter()
        .filter(|f| {
            f.touchdown_s
                .is_some_and(|t| t > 4.4 && t <= scenario.duration_s)
        })
        .collect();
    assert!(after.len() >= 4, "{after:?}");

    // The first one is the left foot, lifted at 4.4 s beside the right support foot: it moves
    // right until Lmin stops it, at most w - Lmin = 0.08 m.
    let left = after[0];
    assert_eq!(left.side, Side::Left);
    let d_left = lateral_variation(left);
    let limit = width - p.step_limits.lateral_min_m;
    assert!(
        d_left < -0.05,
        "left foot adjusted towards the push: {d_left}"
    );
    assert!(
        d_left >= -limit - 1e-9,
        "left foot moved {d_left}, limit {limit}"
    );
    let support = &s.footholds[left.index - 1];
    let gap = left.adjusted[1] - support.adjusted[1];
    assert!(
        (gap - p.step_limits.lateral_min_m).abs() < 1e-6,
        "Lmin is what limits the left foot: gap {gap}"
    );

    // The right foot, stepping next, moves further than the left one did.
    let right = after[1];
    assert_eq!(right.side, Side::Right);
    let d_right = lateral_variation(right);
    assert!(d_right < d_left - 0.02, "right {d_right} vs left {d_left}");

    // Every step taken stays within Lmin..Lmax of its support foot.
    let landed = |f: &&FootholdReport| f.touchdown_s.is_some_and(|t| t <= s.simulated_s);
    for f in s.footholds.iter().filter(landed) {
        let prev = &s.footholds[f.index - 1];
        let gap = (f.adjusted[1] - prev.adjusted[1]) * f.side.lateral_sign();
        assert!(
            gap >= p.step_limits.lateral_min_m - 1e-9,
            "{f:?}: gap {gap}"
        );
        assert!(
            gap <= p.step_limits.lateral_max_m + 1e-9,
            "{f:?}: gap {gap}"
        );
    }

    // The output ZMP stays in the support polygon, and in the MPC's region up to what the cubic
    // between two samples adds.
    assert_eq!(s.max_support_violation_m, 0.0);
    assert!(s.max_zmp_violation_m < 0.002, "{}", s.max_zmp_violation_m);
    // Before the perturbation, nothing moves.
    for f in s
        .footholds
        .iter()
        .filter(|f| f.touchdown_s.is_some_and(|t| t < 4.4))
    {
        assert!(lateral_variation(f).abs() < 0.005, "{f:?}");
    }
}

#[test]
fn figure_7_without_the_terminal_term_drifts() {
    // The terminal capture-point term is what holds the 1.5 s horizon under the persistent
    // perturbation: with eq. 9 exactly as written the same scenario is lost.
    let mut scenario = load_scenario("paper-fig7.toml");
    scenario.params.mpc.terminal_cp_weight = 0.0;
    let run = offline::run(&scenario, None).expect("runs");
    assert!(run.summary.fell, "{:?}", run.summary.fell_at_s);
}

#[test]
fn paper_pushes_are_recovered_by_stepping_and_not_without() {
    let scenario = load_scenario("paper-push-lipm.toml");
    let with = offline::run(&scenario, None).expect("runs");
    let s = &with.summary;
    // The three pushes of the paper, on an 83 kg robot.
    let impulses: Vec<f64> = s.pushes.iter().map(|p| -p.impulse_ns[0]).collect();
    for (got, want) in impulses.iter().zip([26.5, 25.4, 29.7]) {
        assert!((got - want).abs() < 1e-9, "{impulses:?}");
    }
    assert_eq!(scenario.params.model.mass_kg, 83.0);
    assert!(!s.fell, "recovered: {:?}", s.fell_at_s);
    assert_eq!(s.qp_failures, 0);
    // After each push a foothold within the next two steps moves backwards.
    for p in &s.pushes {
        let stepped_back = s.footholds.iter().any(|f| {
            f.touchdown_s
                .is_some_and(|t| t > p.start_s && t < p.start_s + 1.8)
                && f.adjusted[0] - f.reference[0] < -0.05
        });
        assert!(
            stepped_back,
            "no recovery step after the push at {} s",
            p.start_s
        );
    }
    assert!(s.footstep_adjustment_max_m[0] > 0.05);
    // The pattern's ZMP stays on the soles and within its region (checked every 1 ms).
    assert_eq!(s.max_support_violation_m, 0.0);
    assert!(s.max_zmp_violation_m < 0.002, "{}", s.max_zmp_violation_m);
    // The ZMP the plant realised (the pattern's plus the stabilizer's share of the desired
    // ZMP, eq. 20) stays on the soles too, while the stabilizer really used the sole beyond the
    // pattern's region: the desired ZMP asked for more than the feet could give.
    assert!(
        s.max_zmp_des_outside_soles_m > 0.05,
        "{}",
        s.max_zmp_des_outside_soles_m
    );
    let mut beyond_region = 0.0f64;
    for r in &with.rows {
        for a in 0..2 {
            let z = r.plant_zmp[a];
            assert!(
                z >= r.support_lo[a] - 1e-12 && z <= r.support_hi[a] + 1e-12,
                "plant ZMP {z} off the soles [{}, {}] at {} s",
                r.support_lo[a],
                r.support_hi[a],
                r.t
            );
            beyond_region = beyond_region
                .max(r.region_lo[a] - z)
                .max(z - r.region_hi[a]);
        }
    }
    assert!(
        beyond_region > 0.03,
        "stabilizer ZMP beyond the region: {beyond_region}"
    );

    let mut fixed = scenario.clone();
    fixed.params.mpc.footstep_adjustment = false;
    let without = offline::run(&fixed, None).expect("runs");
    let w = &without.summary;
    assert_eq!(w.footstep_adjustment_max_m, [0.0, 0.0]);
    assert!(
        w.fell && w.fell_at_s.is_some_and(|t| t > 5.0),
        "without footstep adjustment a push is not recovered: {:?}",
        w.fell_at_s
    );
    assert!(
        w.max_cp_error_m[0] > 2.0 * s.max_cp_error_m[0],
        "CP excursion {} without vs {} with adjustment",
        w.max_cp_error_m[0],
        s.max_cp_error_m[0]
    );
}

#[test]
fn undisturbed_walking_tracks_the_reference() {
    for start in [InitialState::Measured, InitialState::Plan] {
        // Walking in place without disturbance: no fall, footholds on the plan, CP on its reference.
        let mut scenario = load_scenario("paper-push-lipm.toml");
        scenario.params.mpc.initial_state = start;
        scenario.disturbances.clear();
        scenario.duration_s = 12.0;
        let run = offline::run(&scenario, None).expect("runs");
        let s = &run.summary;
        assert!(!s.fell, "{start:?}");
        // Walking straight no region is turned from the frame (no yaw creeps in), so each is
        // whole.
        assert_eq!((s.region_share_min, s.region_share_mean), (1.0, 1.0));
        // From the plan, the drift below moves the footholds by up to about 2 cm sideways.
        let moved = match start {
            InitialState::Measured => 0.005,
            InitialState::Plan => 0.03,
        };
        assert!(
            s.footstep_adjustment_max_m.iter().all(|&d| d < moved),
            "{start:?}: {:?}",
            s.footstep_adjustment_max_m
        );
        // From the measured state the CP error stays inside the dead zone; from the plan the
        // plant drifts from it by up to about 4 cm in place (the stabilizer's share of the ZMP is
        // not in the plan), which the CP control and the footholds hold.
        let bound = match start {
            InitialState::Measured => scenario.params.cp.dead_zone_m,
            InitialState::Plan => 0.05,
        };
        assert!(
            s.max_cp_error_m.iter().all(|&e| e < bound),
            "{start:?}: {:?}",
            s.max_cp_error_m
        );
    }
}

#[test]
fn walking_forward_reaches_the_last_footholds() {
    // From the measured state only: from its own plan on this ideal plant, whose ZMP is the
    // pattern's plus the stabilizer's share, the CoM drifts from the plan walking forward, which
    // nothing brings back (the robot tracks its plan; see docs/design/initial-state.md).
    {
        let start = InitialState::Measured;
        let mut scenario = load_scenario("paper-push-lipm.toml");
        scenario.params.mpc.initial_state = start;
        scenario.disturbances.clear();
        scenario.walk.steps = 10;
        scenario.walk.step_length_m = 0.25;
        scenario.duration_s = 14.0;
        let run = offline::run(&scenario, None).expect("runs");
        let s = &run.summary;
        assert!(!s.fell);
        let n = s.footholds.len();
        let goal = 0.5 * (s.footholds[n - 1].adjusted[0] + s.footholds[n - 2].adjusted[0]);
        // Nine steps forward, the tenth closing: the footholds end within 5 mm of the plan.
        assert!((goal - 9.0 * 0.25).abs() < 0.005, "{goal}");
        let last = run.rows.last().expect("rows");
        assert!(
            (last.com[0] - goal).abs() < 0.01,
            "CoM {} vs goal {goal}",
            last.com[0]
        );
        assert!(last.com_vel[0].abs() < 0.02);
    }
}

/// From its own plan the MPC sees a disturbance of the state only through the CP error: on the
/// LIPM, where Figure 7's offset acts on the state and CP feedback is off, the plan-started loop
/// falls after the offset starts, while the measured one recovers (the test above).
#[test]
fn figure_7_needs_the_measured_state() {
    let mut scenario = load_scenario("paper-fig7.toml");
    scenario.params.mpc.initial_state = InitialState::Plan;
    let run = offline::run(&scenario, None).expect("runs");
    assert!(
        run.summary.fell_at_s.is_some_and(|t| t > 4.4),
        "{:?}",
        run.summary.fell_at_s
    );
}

/// Started from its own plan (as on the robot), the MPC recovers all three paper pushes when the
/// plan takes the measured capture point's excess and may use a fixed support's sole
/// (`mpc.plan_follows_cp`, the default); without that, it sees a push only through the desired ZMP
/// (eq. 19-20) and loses the third, the strongest (29.7 N s).
#[test]
fn paper_pushes_from_the_plan_are_recovered_when_the_plan_follows_the_capture_point() {
    let mut scenario = load_scenario("paper-push-lipm.toml");
    scenario.params.mpc.initial_state = InitialState::Plan;
    assert_eq!(scenario.params.mpc.plan_follows_cp, [true, false]);
    let run = offline::run(&scenario, None).expect("runs");
    let s = &run.summary;
    assert!(!s.fell, "{:?}", s.fell_at_s);
    assert!(
        s.footstep_adjustment_max_m[0] > 0.05,
        "{:?}",
        s.footstep_adjustment_max_m
    );
    scenario.params.mpc.plan_follows_cp = [false, false];
    let old = offline::run(&scenario, None).expect("runs");
    assert!(
        old.summary.fell_at_s.is_some_and(|t| t > 16.1),
        "{:?}",
        old.summary.fell_at_s
    );
}

/// A backward push late in single support (4.6 to 4.8 s, the swing foot landing at 4.9 s) of
/// 42.5 N s, 1.5 times the 28.1 N s that the plan-started MPC recovered at any phase before the
/// plan followed the capture point (`capstep envelope`, docs/results/envelope.md): recovered now, stepping back with
/// the foot that was swinging; lost with `mpc.plan_follows_cp` off.
#[test]
fn a_late_single_support_push_of_one_and_a_half_times_the_old_limit_is_recovered_from_the_plan() {
    let mut scenario = load_scenario("push-envelope-lipm.toml");
    scenario.params.mpc.initial_state = InitialState::Plan;
    scenario.duration_s = 8.0;
    scenario.disturbances = vec![Disturbance::Push {
        force_n: [-42.5 / 0.2, 0.0, 0.0],
        start_s: 4.6,
        duration_s: 0.2,
    }];
    let run = offline::run(&scenario, None).expect("runs");
    let s = &run.summary;
    assert!(!s.fell, "{:?}", s.fell_at_s);
    let stepped_back = s.footholds.iter().any(|f| {
        f.touchdown_s.is_some_and(|t| (4.8..5.0).contains(&t))
            && f.adjusted[0] - f.reference[0] < -0.05
    });
    assert!(stepped_back, "{:?}", s.footholds);
    scenario.params.mpc.plan_follows_cp = [false, false];
    let old = offline::run(&scenario, None).expect("runs");
    assert!(old.summary.fell, "the old formulation recovered it");
}

/// turn-lipm.toml: one command of 0.2 m/s and 0.15 rad/s from standing on the LIPM: the CoM
/// follows the circle of radius v / w (within 10 cm once under way) for more than half a turn, no
/// fall, and the ZMP stays on the soles and in its region, checked in each support's frame (the
/// axis-aligned checks of the world would call a turned sole's corner outside).
#[test]
fn a_walk_that_turns_all_along_follows_its_circle_with_the_zmp_on_the_turned_soles() {
    let scenario = load_scenario("turn-lipm.toml");
    let v = scenario.velocity.expect("a velocity command");
    let run = offline::run(&scenario, None).expect("runs");
    let s = &run.summary;
    assert!(!s.fell, "{s:?}");
    assert!(s.max_support_violation_m < 1e-9, "{s:?}");
    assert!(s.max_zmp_violation_m < 1e-9, "{s:?}");
    assert!(
        s.max_cp_error_m
            .iter()
            .all(|&e| e < scenario.params.cp.dead_zone_m),
        "{s:?}"
    );
    let radius = v.vx_mps / v.yaw_rate_rps;
    // The circle about the point `radius` to the left of the start, heading +x.
    let angle = |r: &offline::Row| r.com[0].atan2(radius - r.com[1]);
    for r in run.rows.iter().filter(|r| r.t > 4.0) {
        let d = r.com[0].hypot(r.com[1] - radius);
        assert!(
            (d - radius).abs() < 0.1,
            "t {}: {d:.3} m from the centre",
            r.t
        );
    }
    // The angle about the centre, unwrapped tick by tick.
    let swept: f64 = run
        .rows
        .windows(2)
        .map(|w| capstep_common::plane::angle_diff(angle(&w[1]), angle(&w[0])))
        .sum();
    assert!(swept > std::f64::consts::PI, "swept {swept:.2} rad");
    // What solving in the support's frame costs: the inner boxes of the turned regions keep
    // less than all of them, and more than half (the feet turn at most 0.4 rad apart).
    assert!(
        s.region_share_mean < 0.95 && s.region_share_min > 0.5,
        "{} {}",
        s.region_share_mean,
        s.region_share_min
    );
}
