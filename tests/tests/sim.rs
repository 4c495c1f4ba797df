//! The simulated robot on its CAN bus with can-io, in lockstep: standing, an open-loop step in
//! place, determinism, and faults on the wire and in the drives.

use std::path::{Path, PathBuf};

use capstep_launch::runs::simrun::{SimOptions, SimRun, SimScenario, run_sim};
use capstep_msg::topics::{
    CAN_FRAMES, CAN_STATUS, PLAN_PATTERN, SENSORS_FT, SENSORS_IMU, SENSORS_JOINTS, SIM_TRUTH,
    STATE_ESTIMATE,
};
use capstep_record::{read_time_base, read_topic};

fn scenario_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../launch/scenarios")
        .join(name)
}

fn out_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("sim")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run(scenario: &SimScenario, name: &str) -> (SimRun, Vec<u8>) {
    let run = run_sim(
        scenario,
        &SimOptions {
            log: true,
            plots: true,
            lockstep: true,
            out: out_dir(name),
            dump_qp: None,
        },
    )
    .expect("run");
    let bytes = std::fs::read(run.mcap.as_ref().expect("a recorded run")).expect("log");
    (run, bytes)
}

/// The output directory of a run (where its log is).
fn out_dir_of(run: &SimRun) -> PathBuf {
    run.mcap
        .as_ref()
        .expect("a recorded run")
        .parent()
        .expect("the log's directory")
        .to_path_buf()
}

/// The lockstep run of the scenario `text` with the TOML `extra` appended (a parameter changed).
fn run_changed(text: &str, extra: &str, name: &str) -> SimRun {
    let changed = SimScenario::parse(&format!("{text}\n{extra}\n"), name).expect("scenario");
    run(&changed, name).0
}

/// The stand scenario, shortened, with extra TOML appended.
fn stand_with(seconds: f64, extra: &str) -> SimScenario {
    let text = std::fs::read_to_string(scenario_file("stand.toml"))
        .expect("stand.toml")
        .replace("duration_s = 10.0", &format!("duration_s = {seconds}"));
    SimScenario::parse(&format!("{text}\n{extra}"), "stand.toml").expect("scenario")
}

#[test]
fn stands_ten_seconds_with_weight_on_the_soles_and_every_sample_every_tick() {
    let scenario = SimScenario::load(&scenario_file("stand.toml")).expect("stand.toml");
    let (run, log) = run(&scenario, "stand");
    let s = &run.summary;
    assert!(!s.fell);
    assert_eq!(s.ticks, 10_000);
    let err = (s.contact_force_sum_n - s.weight_n).abs() / s.weight_n;
    assert!(
        err < 0.01,
        "contact {} N vs m g {} N",
        s.contact_force_sum_n,
        s.weight_n
    );
    assert_eq!(s.sample_gaps, [0, 0, 0]);
    assert_eq!(
        (
            s.can_frames_rejected,
            s.can_frames_missing,
            s.can_counter_gaps
        ),
        (0, 0, 0)
    );
    // can-io published joints, IMU and F/T for every tick, in order, fresh.
    let joints = read_topic(&log, &SENSORS_JOINTS).expect("joints");
    let imu = read_topic(&log, &SENSORS_IMU).expect("imu");
    let ft = read_topic(&log, &SENSORS_FT).expect("ft");
    assert_eq!(
        (joints.len(), imu.len(), ft.len()),
        (10_000, 10_000, 10_000)
    );
    for (k, j) in joints.iter().enumerate() {
        assert_eq!(j.msg.header.tick, k as u64);
        assert_eq!(j.msg.header.seq, k as u64 + 1);
        assert!(j.msg.fresh[..13].iter().all(|&f| f));
        // The script's first command (tick 0) reaches the drives with the next sync, as the
        // servo's do.
        assert!(
            k == 0 || j.msg.drive_state[..13].iter().all(|&d| d == 1),
            "position mode from tick 1: {k}"
        );
    }
    // The F/T sensors carry the weight less the feet below them; the IMU sees gravity.
    let last = ft.last().expect("ft").msg;
    let load = last.right[2] + last.left[2];
    assert!(load > 0.9 * s.weight_n && load < s.weight_n, "F/T {load} N");
    let a = imu.last().expect("imu").msg.accel;
    assert!((a[2] - 9.81).abs() < 0.3, "accel {a:?}");
    // Every frame of the bus is in the log.
    let frames = read_topic(&log, &CAN_FRAMES).expect("frames");
    let n: u64 = frames.iter().map(|f| u64::from(f.msg.count)).sum();
    let status = read_topic(&log, &CAN_STATUS).expect("status");
    let st = status.last().expect("status").msg;
    assert_eq!(n, st.frames_sent + st.frames_received);
}

#[test]
fn step_in_place_moves_the_load_and_lifts_each_foot() {
    let scenario =
        SimScenario::load(&scenario_file("step-in-place-open-loop.toml")).expect("scenario");
    let (run, log) = run(&scenario, "step");
    assert!(!run.summary.fell, "{:?}", run.summary);
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    let weight = run.summary.weight_n;
    // Script (start 1.0, shift 1.5, lift 0.6, hold 0.6): the right foot is at its top from
    // 3.1 s to 3.7 s, the left from 7.9 s to 8.5 s.
    for (from, to, up) in [(3.15, 3.65, 0), (7.95, 8.45, 1)] {
        let support = 1 - up;
        let window: Vec<_> = truth
            .iter()
            .map(|t| t.msg)
            .filter(|t| t.time >= from && t.time <= to)
            .collect();
        assert!(!window.is_empty());
        for t in &window {
            let lifted = t.sole_force[3 * up + 2];
            let carrying = t.sole_force[3 * support + 2];
            assert!(lifted < 1.0, "t {} lifted foot carries {lifted} N", t.time);
            assert!(
                (carrying - weight).abs() < 0.15 * weight,
                "t {} support {carrying} N",
                t.time
            );
            let clearance = t.sole_position[3 * up + 2];
            assert!(clearance > 0.03, "t {} clearance {clearance} m", t.time);
        }
    }
    // The estimator, fed only by can-io's samples, against the ground truth.
    let acc = run.summary.estimator;
    assert!(acc.com_max_m < 0.01, "{acc:?}");
    assert!(acc.com_velocity_rms_mps < 0.03, "{acc:?}");
    assert!(acc.tilt_max_rad < 0.02, "{acc:?}");
    // Contact switches agree with the truth except around the moments of lift-off and landing.
    assert!(acc.contact_mismatch_ticks < 200, "{acc:?}");
    let estimates = read_topic(&log, &capstep_msg::topics::STATE_ESTIMATE).expect("estimates");
    assert_eq!(estimates.len(), truth.len());
    // The soles where the estimate puts them (truth: right then left; estimate: left, right).
    for (e, t) in estimates.iter().zip(&truth).step_by(50) {
        for (side, truth_side) in [(0, 1), (1, 0)] {
            for a in 0..3 {
                let err = e.msg.feet[side][a] - t.msg.sole_position[3 * truth_side + a];
                assert!(
                    err.abs() < 0.01,
                    "t {}: foot {side} axis {a}: {err}",
                    t.msg.time
                );
            }
        }
    }
    // Standing on both feet again at the end, weight shared.
    let end = truth.last().expect("truth").msg;
    assert!(
        end.sole_force[2] > 0.3 * weight && end.sole_force[5] > 0.3 * weight,
        "{end:?}"
    );
}

#[test]
fn lockstep_runs_give_the_same_log_bit_for_bit() {
    let scenario = stand_with(1.0, "");
    let (_, a) = run(&scenario, "same-a");
    let (_, b) = run(&scenario, "same-b");
    assert!(a == b, "logs differ");
    // A different noise seed gives a different log: the comparison can fail.
    let other = stand_with(1.0, "[sim]\nsensors = { seed = 2 }");
    let (_, c) = run(&other, "same-c");
    assert!(a != c);
}

#[test]
fn faults_on_the_wire_are_counted_and_never_become_samples() {
    let scenario = stand_with(
        2.0,
        "[faults]\ndrop_every_nth_frame = 97\ncorrupt_every_nth_frame = 89\nwrong_id_every_nth_frame = 103\ntruncate_every_nth_frame = 107",
    );
    let (run, log) = run(&scenario, "wire");
    let s = &run.summary;
    assert!(!s.fell, "the robot still stands");
    let status = read_topic(&log, &CAN_STATUS).expect("status");
    let st = status.last().expect("status").msg;
    // About 20 device frames per tick for 2000 ticks.
    let device = st.frames_received as f64;
    let near = |count: u64, every: f64| {
        (count as f64 - device / every).abs() < 0.05 * device / every + 5.0
    };
    assert!(near(st.unknown_id, 103.0), "unknown ids {}", st.unknown_id);
    assert!(
        near(st.wrong_length, 107.0),
        "wrong lengths {}",
        st.wrong_length
    );
    // A corrupted last byte is detectable in a drive's feedback (an undefined state) only.
    assert!(st.out_of_range > 0);
    assert!(st.missing > 0 && st.counter_gaps > 0);
    assert_eq!(
        s.can_frames_rejected,
        st.unknown_id + st.wrong_length + st.out_of_range
    );
    // Every tick that lost a joint frame published that joint as not fresh.
    let joints = read_topic(&log, &SENSORS_JOINTS).expect("joints");
    let stale: u64 = joints
        .iter()
        .map(|j| j.msg.fresh[..13].iter().filter(|f| !**f).count() as u64)
        .sum();
    assert!(stale > 0 && stale <= st.missing);
    // Incomplete IMU or F/T ticks are not published at all.
    let imu = read_topic(&log, &SENSORS_IMU).expect("imu");
    assert_eq!(imu.len() as u64 + s.sample_gaps[1], 2000);
    assert!(s.sample_gaps[1] > 0);
}

#[test]
fn a_silent_drive_is_reported_missing_and_its_joint_never_fresh() {
    let scenario = stand_with(
        1.5,
        "[faults]\nsilent_drive = \"r_knee\"\nsilent_from_s = 1.0",
    );
    let (run, log) = run(&scenario, "silent");
    let joints = read_topic(&log, &SENSORS_JOINTS).expect("joints");
    let knee = capstep_robot::RobotModel::builtin()
        .expect("model")
        .dof("r_knee")
        .expect("knee");
    for j in &joints {
        let t = j.msg.header.tick;
        assert_eq!(j.msg.fresh[knee], t < 1000, "tick {t}");
        assert!(
            j.msg.fresh[..13]
                .iter()
                .enumerate()
                .all(|(k, &f)| f || k == knee)
        );
    }
    assert_eq!(run.summary.can_frames_missing, 500);
    assert_eq!(run.summary.sample_gaps[0], 500);
}

#[test]
fn the_drives_watchdog_fires_when_commands_stop() {
    let scenario = stand_with(2.0, "[faults]\ncommands_stop_s = 1.0");
    let (run, log) = run(&scenario, "watchdog");
    let joints = read_topic(&log, &SENSORS_JOINTS).expect("joints");
    // 50 ms watchdog: position mode until 1.05 s, then the safe mode (reported as a fault).
    let at = |tick: u64| {
        joints
            .iter()
            .find(|j| j.msg.header.tick == tick)
            .expect("tick")
            .msg
    };
    assert!(at(1040).drive_state[..13].iter().all(|&d| d == 1));
    assert!(
        at(1060).drive_state[..13].iter().all(|&d| d == 4),
        "{:?}",
        at(1060).drive_state
    );
    let status = read_topic(&log, &CAN_STATUS).expect("status");
    let st = status.last().expect("status").msg;
    assert!(
        st.drive_faults[..13]
            .iter()
            .all(|&f| f & capstep_can::protocol::FAULT_WATCHDOG != 0)
    );
    // Damped joints do not hold the robot up: it sinks.
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    let z0 = truth[900].msg.base_position[2];
    let z1 = truth.last().expect("truth").msg.base_position[2];
    assert!(z1 < z0 - 0.05, "pelvis {z0} -> {z1}");
    assert!(run.summary.ticks == 2000);
}

#[test]
fn pushes_and_debris_appear_in_the_recorded_truth() {
    let scenario = stand_with(
        1.0,
        "[[push]]\nforce_n = [0.0, 150.0, 0.0]\nstart_s = 0.3\nduration_s = 0.1\n\n\
         [[debris]]\nsize_m = [0.2, 0.2, 0.03]\nat_s = 0.5\nposition_m = [0.5, 0.0]\n\n\
         [[debris]]\nsize_m = [0.1, 0.1, 0.02]\nat_s = 0.6\nunder = \"left\"\noffset_m = [0.3, 0.0]",
    );
    let (run, log) = run(&scenario, "events");
    assert_eq!(run.summary.push_impulses_ns.len(), 1);
    assert!((run.summary.push_impulses_ns[0] - 15.0).abs() < 1e-9);
    let truth: Vec<_> = read_topic(&log, &SIM_TRUTH)
        .expect("truth")
        .into_iter()
        .map(|t| t.msg)
        .collect();
    let during = |t: f64| {
        truth
            .iter()
            .find(|m| (m.time - t).abs() < 5e-4)
            .expect("time")
    };
    assert_eq!(during(0.25).push_force, [0.0; 3]);
    assert_eq!(during(0.35).push_force, [0.0, 150.0, 0.0]);
    assert_eq!(during(0.45).push_force, [0.0; 3]);
    // The push moved the robot sideways (+y) and it kept standing.
    assert!(
        during(0.45).com_velocity[1] > 0.01,
        "{:?}",
        during(0.45).com_velocity
    );
    assert!(!run.summary.fell);
    assert_eq!(during(0.45).obstacle_count, 0);
    assert_eq!(during(0.55).obstacle_count, 1);
    let end = truth.last().expect("truth");
    assert_eq!(end.obstacle_count, 2);
    assert_eq!(end.obstacles[0][..3], [0.2, 0.2, 0.03]);
    assert!(
        (end.obstacles[0][3] - 0.5).abs() < 1e-12 && (end.obstacles[0][5] - 0.015).abs() < 1e-12
    );
    // The second box went where the left foot was at 0.6 s, 0.3 m ahead of it.
    let left = during(0.6).sole_position;
    assert!(
        (end.obstacles[1][3] - (left[3] + 0.3)).abs() < 0.01,
        "{:?} vs {left:?}",
        end.obstacles[1]
    );
    assert!((end.obstacles[1][4] - left[4]).abs() < 0.01);
}

#[test]
fn realtime_mode_runs_at_the_wall_clock() {
    let scenario = stand_with(0.5, "");
    let run = run_sim(
        &scenario,
        &SimOptions {
            log: true,
            plots: true,
            lockstep: false,
            out: out_dir("realtime"),
            dump_qp: None,
        },
    )
    .expect("run");
    let s = &run.summary;
    assert_eq!(s.mode, "realtime");
    assert_eq!(s.ticks, 500);
    // Paced by 1 ms deadlines: never faster than the clock, and the wall time is the ticks run
    // and the periods skipped when the machine held the loop up, counted in the summary (within
    // a few periods: the first deadline's wait and the last tick's work).
    let paced = s.ticks as f64 / (s.ticks + s.servo_missed_ticks) as f64;
    assert!(
        s.sim_realtime_factor <= 1.0 + 1e-3 && (s.sim_realtime_factor - paced).abs() < 0.01,
        "{} x real time, {} periods skipped",
        s.sim_realtime_factor,
        s.servo_missed_ticks
    );
    assert!(!s.fell);
}

#[test]
fn the_whole_stack_walks_in_place_on_the_simulated_robot() {
    let scenario = SimScenario::load(&scenario_file("walk-in-place.toml")).expect("scenario");
    let (run, log) = run(&scenario, "walk-in-place");
    let s = &run.summary;
    assert!(!s.fell, "{s:?}");
    // The summary's plan figures come from the samples the run collected as it went: the same
    // as from its log, sample for sample.
    let logged = capstep_launch::runs::outcome::RunSamples::of_log(&log).expect("log");
    assert_eq!(logged.truth.len() as u64, s.ticks);
    assert!(logged.plans.len() > 1000 && logged.estimates.len() > 7000);
    let m = capstep_launch::runs::simrun::PlanMetrics::of(&logged, s.weight_n, f64::INFINITY);
    assert_eq!(
        (
            m.max_cp_error_m,
            m.footstep_adjustment_max_m,
            m.touchdowns,
            m.fallback_plans
        ),
        (
            s.max_cp_error_m,
            s.footstep_adjustment_max_m,
            s.touchdown_error,
            s.mpc_fallback_plans
        )
    );
    // Six steps planned: each foot leaves the ground at least three times.
    assert!(s.steps_taken >= 6, "{} lift-offs", s.steps_taken);
    assert!(
        s.max_sole_height_m.iter().all(|&h| h > 0.02),
        "{:?}",
        s.max_sole_height_m
    );
    // The estimator places the CoM over the feet to within millimetres.
    assert!(s.estimator.com_from_feet_rms_m < 0.005, "{:?}", s.estimator);
    // Undisturbed, the CP error stays within a few centimetres: it is taken against the support,
    // so the millimetres each landing adds to leg odometry do not pile up into one.
    assert!(s.max_cp_error_m < 0.03, "{s:?}");
    // Undisturbed walking moves no foothold (the dead zone is above that error; section 4.1).
    assert!(s.footstep_adjustment_max_m <= 0.005, "{s:?}");
    // Each foot lands where and when the plan has it: within 1 cm of the step planned and 30 ms
    // of the planned touchdown (a rest-to-rest landing took the load 94 ms early).
    let td = s.touchdown_error;
    assert!(td.count >= 5, "{td:?}");
    assert!(td.max_m < 0.01, "{td:?}");
    assert!(td.max_time_error_s.abs() < 0.03, "{td:?}");
    // The controller's topics are in the log: plans every 5 ms, targets, commands.
    let plans = read_topic(&log, &capstep_msg::topics::PLAN_PATTERN).expect("plans");
    assert!(plans.len() >= 1500, "{} plans", plans.len());
    assert!(
        plans
            .iter()
            .all(|p| p.msg.valid_from_tick == p.msg.header.tick + 5)
    );
    let commands = read_topic(&log, &capstep_msg::topics::SERVO_COMMAND).expect("commands");
    assert!(
        commands.iter().filter(|c| c.msg.mode == 1).count() > 7000,
        "servo following"
    );
    // The plots of the run.
    for name in ["zmp_x", "zmp_y", "feet_com_x", "feet_com_y", "cp_x", "cp_y"] {
        let png = std::fs::read(
            run.mcap
                .as_ref()
                .expect("a recorded run")
                .with_file_name(format!("{name}.png")),
        )
        .expect("png");
        assert!(
            png.starts_with(b"\x89PNG") && png.len() > 20_000,
            "{name}.png"
        );
    }
    // Standing on both feet at the end.
    let end = read_topic(&log, &SIM_TRUTH)
        .expect("truth")
        .last()
        .expect("truth")
        .msg;
    assert!(
        end.sole_force[2] > 0.3 * s.weight_n && end.sole_force[5] > 0.3 * s.weight_n,
        "{end:?}"
    );
}

#[test]
fn the_whole_stack_walks_ten_steps_forward() {
    let scenario = SimScenario::load(&scenario_file("walk.toml")).expect("scenario");
    let (run, log) = run(&scenario, "walk");
    let s = &run.summary;
    assert!(!s.fell, "{s:?}");
    assert!(s.steps_taken >= 10, "{} lift-offs", s.steps_taken);
    // Ten steps of 0.15 m: the robot ends standing about 1.35-1.5 m ahead, the CoM between the
    // feet.
    let end = read_topic(&log, &SIM_TRUTH)
        .expect("truth")
        .last()
        .expect("truth")
        .msg;
    let mid = 0.5 * (end.sole_position[0] + end.sole_position[3]);
    assert!((1.3..1.55).contains(&mid), "feet end at x = {mid}");
    assert!(
        (end.com[0] - mid).abs() < 0.05,
        "CoM {:?} feet {mid}",
        end.com
    );
    assert!(
        end.sole_force[2] > 0.3 * s.weight_n && end.sole_force[5] > 0.3 * s.weight_n,
        "{end:?}"
    );
    assert!(s.max_cp_error_m < 0.06, "{s:?}");
    // Walking forward undisturbed moves no foothold either.
    assert!(s.footstep_adjustment_max_m <= 0.005, "{s:?}");
}

#[test]
fn a_walk_stopped_by_a_request_stands_where_the_step_under_way_landed() {
    let scenario = SimScenario::load(&scenario_file("walk-stop.toml")).expect("scenario");
    assert_eq!(scenario.walk_requests.len(), 1);
    let (run, log) = run(&scenario, "walk-stop");
    let s = &run.summary;
    assert!(!s.fell, "{s:?}");
    // Two steps ahead (0.15 m, then 0.30 m, swinging when the request came) and the closing
    // step: not the ten asked for at first.
    assert!(
        (3..=4).contains(&s.steps_taken),
        "{} lift-offs",
        s.steps_taken
    );
    let end = read_topic(&log, &SIM_TRUTH)
        .expect("truth")
        .last()
        .expect("truth")
        .msg;
    for x in [end.sole_position[0], end.sole_position[3]] {
        assert!(
            (0.25..0.35).contains(&x),
            "feet end at {:?}",
            end.sole_position
        );
    }
    let mid = 0.5 * (end.sole_position[0] + end.sole_position[3]);
    assert!(
        (end.com[0] - mid).abs() < 0.05,
        "CoM {:?} feet {mid}",
        end.com
    );
    // The request is in the log, the plans name it from the tick it was taken, and
    // pattern-gen re-run on the log takes it there again: every plan bit for bit.
    let plans = read_topic(&log, &PLAN_PATTERN).expect("plans");
    let taken = plans
        .iter()
        .find(|p| p.msg.walk_id == 1)
        .expect("walk 1 planned");
    assert_eq!(taken.msg.header.tick, 3000);
    assert!(plans.iter().all(|p| p.msg.walk_tick == 0), "one time axis");
    let r = capstep_launch::registry::replay_node("pattern-gen", &log).expect("replay");
    assert!(r.bit_exact() && r.compared >= 2 * plans.len(), "{r:?}");
    // So does every node the registry can replay, on this lockstep log, and on the log cut
    // short as a recorder killed while writing leaves it: up to the damage, which it reports.
    let cut = &log[..log.len() * 2 / 3];
    for node in capstep_launch::registry::replayable() {
        let r = capstep_launch::registry::replay_node(node, &log).expect("replay");
        assert!(
            r.bit_exact() && r.skipped == 0 && r.damaged.is_none(),
            "{node}: {r:?}"
        );
        let whole = r.compared;
        let r = capstep_launch::registry::replay_node(node, cut).expect("replay of the cut log");
        assert!(r.bit_exact(), "{node}: {r:?}");
        assert!(
            r.compared > whole / 3 && r.compared < whole,
            "{node}: {r:?}"
        );
        let why = r.damaged.expect("the damage is reported");
        assert!(why.starts_with("the log is damaged after tick "), "{why}");
    }
}

#[test]
fn the_paper_pushes_are_recovered_stepping_back_and_also_by_the_ankle_alone() {
    let push = SimScenario::load(&scenario_file("paper-push.toml")).expect("scenario");
    let (with, log) = run(&push, "paper-push");
    let s = &with.summary;
    assert!(!s.fell, "{s:?}");
    assert_eq!(s.push_impulses_ns.len(), 3);
    for (got, want) in s.push_impulses_ns.iter().zip([26.5, 25.4, 29.7]) {
        assert!((got - want).abs() < 1e-9);
    }
    // All three pushes reached the robot (the truth carries the force), each as a foot lifted.
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    capstep_tests::assert_pushes_as_scheduled(
        truth.iter().map(|m| &m.msg),
        &push.events.pushes,
        s.weight_n,
    );
    // The pushes are felt as a CP error beyond the 5 cm dead zone, and the next footholds move
    // backward (undisturbed walking moves none: see the walking tests), visible in the plans.
    assert!(s.max_cp_error_m > 0.06, "{s:?}");
    assert!(s.footstep_adjustment_max_m > 0.015, "{s:?}");
    let moved_back = read_topic(&log, &PLAN_PATTERN)
        .expect("plans")
        .iter()
        .any(|m| m.msg.foothold_shift[0] < -0.015);
    assert!(moved_back, "no foothold moved backward");
    // Without footstep adjustment the footholds stay put, and with the dead zone sized for this
    // robot the ankle alone absorbs all three pushes (with a 1 cm dead zone it fell after the
    // third): on this robot, these pushes do not need a step.
    let off = SimScenario::load(&scenario_file("paper-push-no-adjust.toml")).expect("scenario");
    let (without, _) = run(&off, "paper-push-no-adjust");
    let w = &without.summary;
    assert_eq!(w.footstep_adjustment_max_m, 0.0);
    assert!(!w.fell, "{w:?}");
    assert!(w.max_cp_error_m > 0.06, "{w:?}");
}

/// `push-envelope.toml` for 8 s with one backward push of `impulse` [N s] from 4.6 to 4.8 s.
fn late_push(impulse: f64) -> String {
    push_along_x(4.6, -impulse, 8.0)
}

/// `push-envelope.toml` for `duration` \[s\] with one push of `impulse` [N s] along x (negative:
/// backward) for 0.2 s from `start` \[s\].
fn push_along_x(start: f64, impulse: f64, duration: f64) -> String {
    let base = std::fs::read_to_string(scenario_file("push-envelope.toml")).expect("scenario");
    let base = base.replace("duration_s = 16.0", &format!("duration_s = {duration:?}"));
    let force = impulse / 0.2;
    format!(
        "{base}\n[[push]]\nforce_n = [{force:?}, 0.0, 0.0]\nstart_s = {start:?}\nduration_s = 0.2\n"
    )
}

/// A backward push late in single support (4.6 to 4.8 s, the swinging foot landing at 4.9 s) of
/// 45 N s on the robot walking in place: recovered, with the plan taking the measured capture
/// point's excess and using the support's sole (`mpc.plan_follows_cp`); lost without, where the
/// plan saw the push through the desired ZMP only (`capstep envelope`, docs/results/envelope.md). The envelope's
/// rising scan gives 63.8 N s at this phase: the test pins the mechanism, not the margin.
#[test]
fn a_late_single_support_push_is_recovered_when_the_plan_follows_the_capture_point() {
    let late = late_push(45.0);
    let with = SimScenario::parse(&late, "late-push").expect("scenario");
    assert_eq!(with.walking.mpc.plan_follows_cp, [true, false]);
    let (run_with, _) = run(&with, "late-push");
    let s = &run_with.summary;
    assert!(!s.fell, "{s:?}");
    assert_eq!(s.push_impulses_ns.len(), 1);
    assert!((s.push_impulses_ns[0] - 45.0).abs() < 1e-9, "{s:?}");
    assert!(s.footstep_adjustment_max_m > 0.03, "{s:?}");
    let old = run_changed(
        &late,
        "[params.mpc]\nplan_follows_cp = [false, false]",
        "late-push-old",
    );
    assert!(old.summary.fell, "{:?}", old.summary);
}

/// A backward push of 60 N s at the same phase, 1.2 times the 48.8 N s that the robot recovered
/// there with steps at their planned times (`capstep envelope`, docs/results/envelope.md): the MPC asks for a
/// foothold behind what the swing can still reach before its touchdown at 4.9 s, and the step
/// waits for the foot (`swing.max_delay_s`), which lands the swinging foot more than 0.25 m back
/// after 4.9 s; with every step at its time (`max_delay_s = 0`) the robot falls.
#[test]
fn a_late_push_beyond_the_swings_reach_is_caught_by_a_step_that_waits() {
    let late = late_push(60.0);
    let with = SimScenario::parse(&late, "late-push-60").expect("scenario");
    assert!(with.walking.swing.max_delay_s > 0.0);
    let (run_with, log) = run(&with, "late-push-60");
    let s = &run_with.summary;
    assert!(!s.fell, "{s:?}");
    assert!((s.push_impulses_ns[0] - 60.0).abs() < 1e-9, "{s:?}");
    // The right foot (plans' feet are left, right) swings from 4.2 s to its planned 4.9 s.
    let plans = read_topic(&log, &PLAN_PATTERN).expect("plans");
    let landing = plans
        .iter()
        .find(|p| p.msg.header.tick > 4600 && p.msg.contact[1])
        .expect("the right foot lands");
    assert!(
        landing.msg.header.tick > 4900,
        "{}",
        landing.msg.header.tick
    );
    assert!(
        landing.msg.header.tick <= 5000,
        "{}",
        landing.msg.header.tick
    );
    assert!(landing.msg.feet[1][0] < -0.25, "{:?}", landing.msg.feet);
    let on_time = run_changed(
        &late,
        "[params.swing]\nmax_delay_s = 0.0",
        "late-push-60-on-time",
    );
    assert!(on_time.summary.fell, "{:?}", on_time.summary);
}

/// A backward push of 60 N s from 4.4 s, early in the right foot's swing (4.2 s to its planned
/// touchdown at 4.9 s), beyond what the robot recovers there with the gait's timing (the rising
/// scan of `capstep envelope` stops at 46.9 N s at this phase, docs/results/envelope.md): with
/// steps brought forward (`timing.adaptation`) the swinging foot lands before its time and the
/// robot recovers; with fixed timing it falls.
#[test]
fn a_push_beyond_the_fixed_timing_envelope_is_caught_by_a_step_brought_forward() {
    let scenario = push_along_x(4.4, -60.0, 9.0);
    let fixed = SimScenario::parse(&scenario, "timing-fixed").expect("scenario");
    assert!(!fixed.walking.timing.adaptation, "off as shipped");
    let (run_fixed, _) = run(&fixed, "timing-fixed");
    assert!(run_fixed.summary.fell, "{:?}", run_fixed.summary);
    let adapted = SimScenario::parse(
        &format!(
            "{scenario}
[params.timing]
adaptation = true
"
        ),
        "timing-adapted",
    )
    .expect("scenario");
    let (run_adapted, log) = run(&adapted, "timing-adapted");
    assert!(!run_adapted.summary.fell, "{:?}", run_adapted.summary);
    // The right foot (plans' feet are left, right) lands sooner than its planned 4.9 s, after no
    // less than the shortest single support.
    let plans = read_topic(&log, &PLAN_PATTERN).expect("plans");
    let landing = plans
        .iter()
        .find(|p| p.msg.header.tick > 4400 && p.msg.contact[1])
        .expect("the right foot lands")
        .msg
        .header
        .tick;
    let min_ticks = (adapted.walking.timing.single_support_min_s * 1000.0).round() as u64;
    assert!(
        landing < 4900 && landing >= 4200 + min_ticks,
        "the right foot landed at tick {landing}"
    );
}

/// Pushes across a touchdown, the weakest phases of the fixed-timing envelope (37.5 N s forward
/// and 31.9 backward as shipped, docs/results/envelope.md): 48 N s forward from 4.8 s (the right
/// foot lands at 4.9 s) and 40 N s backward from 4.0 s (the left foot lands at 4.1 s, the right
/// one lifts at 4.2 s). With fixed timing the step after the push lands a whole single support later and
/// the robot falls. With `timing.adaptation` that step lands sooner; the timing weighs the step
/// after it too, whose reach a step landing before the capture point has come over to its side
/// would leave short sideways (the rule without that look-ahead let the robot fall sideways after
/// the 40 N s push: the second step hit its lateral limit), and the robot recovers.
#[test]
fn pushes_across_a_touchdown_beyond_the_fixed_timing_envelope_are_caught_by_steps_brought_forward()
{
    for (start, impulse) in [(4.8, 48.0), (4.0, -40.0)] {
        let scenario = push_along_x(start, impulse, 12.0);
        let name = format!("touchdown-push-{start}-{impulse}");
        let fixed = SimScenario::parse(&scenario, &name).expect("scenario");
        assert!(!fixed.walking.timing.adaptation, "off as shipped");
        let (run_fixed, _) = run(&fixed, &format!("{name}-fixed"));
        assert!(
            run_fixed.summary.fell,
            "{start} s, {impulse} N s: {:?}",
            run_fixed.summary
        );
        let adapted = SimScenario::parse(
            &format!("{scenario}\n[params.timing]\nadaptation = true\n"),
            &name,
        )
        .expect("scenario");
        let (run_adapted, log) = run(&adapted, &format!("{name}-adapted"));
        assert!(
            !run_adapted.summary.fell,
            "{start} s, {impulse} N s: {:?}",
            run_adapted.summary
        );
        // A single support after the push ended sooner than T_SSP, and none was shorter than the
        // shortest allowed (a plan's `contact` is left, right).
        let plans = read_topic(&log, &PLAN_PATTERN).expect("plans");
        let timing = adapted.walking.timing;
        let period = timing.control_period_s;
        let mut lift_off: [Option<u64>; 2] = [None; 2];
        let mut supports = Vec::new();
        for w in plans.windows(2) {
            let (a, b) = (&w[0].msg, &w[1].msg);
            for k in 0..2 {
                if a.contact[k] && !b.contact[k] {
                    lift_off[k] = Some(b.header.tick);
                }
                if !a.contact[k]
                    && b.contact[k]
                    && let Some(t0) = lift_off[k].take()
                    && t0 as f64 / 1000.0 >= start - timing.single_support_s
                {
                    supports.push((b.header.tick - t0) as f64 / 1000.0);
                }
            }
        }
        assert!(
            supports.iter().any(|&d| d < timing.single_support_s - 0.05),
            "{start} s, {impulse} N s: single supports {supports:?}"
        );
        assert!(
            supports
                .iter()
                .all(|&d| d >= timing.single_support_min_s - period - 1e-9),
            "{start} s, {impulse} N s: single supports {supports:?}"
        );
    }
}

/// A forward push of 49.4 N s from 5.2 s, late in the left foot's swing: the swing brakes hard
/// before its touchdown at 5.7 s, and its leg's share of the dynamics stalls the capture point
/// there. With that share in the prediction (`model.swing_leg_cmp_gain_s2`) the MPC asks for a
/// step that lands within reach of the capture point, and the robot recovers. With massless legs
/// it expected the capture point 6-8 cm further, put the foot at its 0.40 m limit and the capture
/// point at its heel, and fell backward over it 2.7 s later (`capstep envelope`: the forward
/// row's failing island of 48.2-49.4 N s at this phase, docs/results/envelope.md).
#[test]
fn a_forward_push_is_caught_by_a_step_that_expects_the_braking_swing_to_stall_the_capture_point() {
    let scenario = push_along_x(5.2, 49.4, 9.0);
    let with = SimScenario::parse(&scenario, "forward-push").expect("scenario");
    assert!(with.walking.model.swing_leg_cmp_gain_s2 > 0.0);
    let (run_with, _) = run(&with, "forward-push");
    assert!(!run_with.summary.fell, "{:?}", run_with.summary);
    let massless = run_changed(
        &scenario,
        "[params.model]\nswing_leg_cmp_gain_s2 = 0.0",
        "forward-push-massless",
    );
    assert!(massless.summary.fell, "{:?}", massless.summary);
}

/// The ticks of the truth, with as many boxes placed as `boxes` accepts, at which the left sole
/// stood higher than `z` \[m\] carrying more than half of `weight_n`.
fn left_loaded_above(
    truth: &[capstep_record::Logged<capstep_msg::SimTruth>],
    boxes: impl Fn(usize) -> bool,
    z: f64,
    weight_n: f64,
) -> usize {
    truth
        .iter()
        .filter(|m| {
            boxes(m.msg.obstacle_count as usize)
                && m.msg.sole_position[5] > z
                && m.msg.sole_force[5] > 0.5 * weight_n
        })
        .count()
}

#[test]
fn the_debris_is_recovered_with_the_stabilizer_and_not_without() {
    let path = scenario_file("paper-debris.toml");
    let debris = SimScenario::load(&path).expect("scenario");
    let (with, log) = run(&debris, "paper-debris");
    let s = &with.summary;
    assert!(!s.fell, "{s:?}");
    // The three boxes appeared, and the left foot carried load on top of each of them.
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    let last = truth.last().expect("truth").msg;
    assert_eq!(last.obstacle_count, 3);
    let heights: Vec<f64> = last.obstacles[..3].iter().map(|o| o[2]).collect();
    for (k, h) in [0.025, 0.035, 0.035].into_iter().enumerate() {
        assert!((heights[k] - h).abs() < 1e-9, "{heights:?}");
        let on_top = left_loaded_above(&truth, |n| n > k, 0.5 * h, s.weight_n) > 0;
        assert!(on_top, "left foot loaded on box {k}");
    }
    // The same run with the stabilizer's gains at zero falls.
    let text = std::fs::read_to_string(&path).expect("scenario")
        + "\n[params]\nstabilizer = { force_damping_gain = 0.0, torque_damping_gain = 0.0 }\n";
    let off = SimScenario::parse(&text, "paper-debris.toml").expect("scenario");
    let (without, _) = run(&off, "paper-debris-no-stabilizer");
    assert!(without.summary.fell, "{:?}", without.summary);
}

/// Blind debris higher than the paper's: a box of 6 cm under the whole left sole appears in the
/// middle of a swing of the debris sweep's gait (apex 9 cm) and the foot lands on it unannounced.
/// The robot recovers, and the left foot carried its load on top of the box.
#[test]
fn a_six_centimetre_box_under_the_whole_sole_is_stepped_onto_blind_and_recovered() {
    let text = std::fs::read_to_string(scenario_file("debris-envelope.toml"))
        .expect("scenario")
        .replace("duration_s = 16.0", "duration_s = 9.0")
        + "\n[[debris]]\nsize_m = [0.25, 0.2, 0.06]\nat_s = 5.4\nunder = \"left\"\n";
    let scenario = SimScenario::parse(&text, "debris-envelope.toml").expect("scenario");
    let (with, log) = run(&scenario, "debris-6cm");
    let s = &with.summary;
    assert!(!s.fell, "{s:?}");
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    let last = truth.last().expect("truth").msg;
    assert_eq!(last.obstacle_count, 1);
    assert!(
        (last.obstacles[0][2] - 0.06).abs() < 1e-9,
        "{:?}",
        last.obstacles[0]
    );
    let on_top = left_loaded_above(&truth, |n| n == 1, 0.055, s.weight_n);
    // Loaded on top for more than a second of the 3.6 s after the box appeared.
    assert!(on_top > 1000, "the left foot stood on the box");
}

/// The paper's debris scenario with its two 3.5 cm boxes raised to 5 cm, the shipped swing's apex
/// (under the outer part of the sole, the foot landing rolled): recovered, because the descent
/// stops where the foot meets the box (`swing.early_contact_height_m`); pressed on down to the
/// plan's height instead, the leg tips the robot off the box and it falls.
#[test]
fn the_paper_debris_raised_to_the_swing_apex_is_recovered_by_stopping_the_descent() {
    let text = std::fs::read_to_string(scenario_file("paper-debris.toml"))
        .expect("scenario")
        .replace(
            "size_m = [0.12, 0.12, 0.035]",
            "size_m = [0.12, 0.12, 0.05]",
        );
    assert_eq!(text.matches("0.05]").count(), 2, "two boxes raised");
    let raised = SimScenario::parse(&text, "paper-debris.toml").expect("scenario");
    assert_eq!(raised.walking.swing.height_m, 0.05);
    let (with, log) = run(&raised, "paper-debris-5cm");
    assert!(!with.summary.fell, "{:?}", with.summary);
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    let on_top = left_loaded_above(&truth, |n| n == 3, 0.04, with.summary.weight_n) > 0;
    assert!(on_top, "the left foot stood loaded on a 5 cm box");
    let off = SimScenario::parse(
        &(text + "\n[params.swing]\nearly_contact_height_m = 0.0\n"),
        "paper-debris.toml",
    )
    .expect("scenario");
    let (without, _) = run(&off, "paper-debris-5cm-pressed");
    assert!(without.summary.fell, "{:?}", without.summary);
}

#[test]
fn an_ideal_state_hands_the_pattern_generator_the_truth_and_still_replays() {
    let text = std::fs::read_to_string(scenario_file("walk-in-place.toml"))
        .expect("scenario")
        .replace("duration_s = 8.0", "duration_s = 3.0")
        + "\n[ideal]\nstate = true\n";
    let scenario = SimScenario::parse(&text, "walk-in-place.toml").expect("scenario");
    assert!(scenario.ideal.state);
    let (run, log) = run(&scenario, "ideal-state");
    assert!(!run.summary.fell, "{:?}", run.summary);
    // The logged estimate, which the pattern generator consumed, is the truth of its tick.
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    let estimates = read_topic(&log, &STATE_ESTIMATE).expect("estimates");
    assert_eq!(truth.len(), estimates.len());
    for (t, e) in truth.iter().zip(&estimates) {
        assert_eq!(t.msg.header.tick, e.msg.header.tick);
        assert_eq!(e.msg.com_pos, t.msg.com);
        assert_eq!(e.msg.com_vel, t.msg.com_velocity);
        assert_eq!(e.msg.feet[0][..2], t.msg.sole_position[3..5]);
    }
    let r = capstep_launch::registry::replay_node("pattern-gen", &log).expect("replay");
    assert!(r.bit_exact() && r.compared > 500, "{r:?}");
}

#[test]
fn an_ideal_servo_moves_joints_faster_than_their_speed_limit() {
    let text = std::fs::read_to_string(scenario_file("walk-in-place.toml"))
        .expect("scenario")
        .replace("duration_s = 8.0", "duration_s = 3.0");
    let model = capstep_robot::RobotModel::builtin().expect("model");
    let limits: Vec<f64> = model.joints().map(|j| j.velocity).collect();
    // The fastest a joint's command moves per tick, as a share of its speed limit.
    let fastest = |text: &str, name: &str| {
        let scenario = SimScenario::parse(text, "walk-in-place.toml").expect("scenario");
        let (run, log) = run(&scenario, name);
        assert!(!run.summary.fell, "{name}: {:?}", run.summary);
        let commands = read_topic(&log, &capstep_msg::topics::SERVO_COMMAND).expect("commands");
        commands
            .windows(2)
            .filter(|w| w[0].msg.mode == w[1].msg.mode)
            .flat_map(|w| {
                let l = &limits;
                (0..l.len()).map(move |j| {
                    (w[1].msg.position[j] - w[0].msg.position[j]).abs() / (l[j] * 1e-3)
                })
            })
            .fold(0.0f64, f64::max)
    };
    let limited = fastest(&text, "servo-limited");
    let ideal = fastest(
        &format!("{text}\n[ideal]\nservo_speed = true\n"),
        "servo-ideal",
    );
    assert!(limited <= 1.0 + 1e-9, "{limited}");
    assert!(ideal > 1.0, "{ideal}");
}

/// can-io replays on the frames it received: a lockstep log rewritten as it is replays bit for
/// bit, and with one bit of one received joint-feedback frame flipped the replay decodes another
/// joint sample than the log holds (the frames it logs are the ones it received, altered alike).
#[test]
fn can_io_replays_on_its_received_frames_and_an_altered_frame_is_caught() {
    use capstep_msg::topics::{NODE_STEPS, SERVO_COMMAND};
    use capstep_record::McapLog;
    use std::collections::BTreeMap;

    let (_, log) = run(&stand_with(0.5, ""), "can-io-replay");
    let rewrite = |flip: bool| -> Vec<u8> {
        let mut frames = read_topic(&log, &CAN_FRAMES).expect("frames");
        if flip {
            // A received frame of a tick in the middle: a drive's feedback.
            let mid = frames.len() / 2;
            let m = &mut frames[mid].msg;
            let k = (0..m.count as usize)
                .find(|&k| m.direction[k] == capstep_can_io::node::RECEIVED && m.len[k] == 8)
                .expect("a received frame");
            m.data[k][1] ^= 1;
        }
        let mut out = McapLog::create(
            std::io::Cursor::new(Vec::new()),
            &BTreeMap::new(),
            read_time_base(&log).expect("base"),
        )
        .expect("log");
        macro_rules! copy {
            ($topic:expr, $msgs:expr) => {{
                let c = out.add_topic(&$topic).expect("topic");
                for m in $msgs {
                    out.write(c, &m.msg, m.log_time_ns).expect("write");
                }
            }};
        }
        copy!(NODE_STEPS, read_topic(&log, &NODE_STEPS).expect("steps"));
        copy!(
            SERVO_COMMAND,
            read_topic(&log, &SERVO_COMMAND).expect("commands")
        );
        copy!(
            SENSORS_JOINTS,
            read_topic(&log, &SENSORS_JOINTS).expect("joints")
        );
        copy!(SENSORS_IMU, read_topic(&log, &SENSORS_IMU).expect("imu"));
        copy!(SENSORS_FT, read_topic(&log, &SENSORS_FT).expect("ft"));
        copy!(CAN_STATUS, read_topic(&log, &CAN_STATUS).expect("status"));
        copy!(CAN_FRAMES, frames);
        out.finish().expect("finish").into_inner()
    };
    let r = capstep_launch::registry::replay_node("can-io", &rewrite(false)).expect("replay");
    assert!(r.bit_exact() && r.compared > 500 * 5, "{r:?}");
    let r = capstep_launch::registry::replay_node("can-io", &rewrite(true)).expect("replay");
    assert_eq!(r.mismatches, 1, "{r:?}");
    let first = r.first_mismatch.expect("the mismatch");
    assert!(first.contains("JointState"), "{first}");
}

/// Drives that tripped their watchdog (the commands cut for 150 ms, as while can-io or the servo
/// is restarted) are re-enabled by the servo through its one sequence: their power stage off for
/// a tick, then held at the posture measured then, until the servo follows again; the standing
/// robot does not fall and walks afterwards.
#[test]
fn the_servo_re_enables_drives_that_tripped_their_watchdog_and_the_robot_walks_on() {
    use capstep_msg::topics::SERVO_COMMAND;
    let text = std::fs::read_to_string(scenario_file("walk-in-place.toml"))
        .expect("scenario")
        .replace("duration_s = 8.0", "duration_s = 8.5")
        .replace("start_delay_s = 1.0", "start_delay_s = 2.5")
        .replace("watchdog_ms = 300", "watchdog_ms = 50");
    let text = format!("{text}\n[faults]\ncommands_stop_s = 1.0\ncommands_resume_s = 1.15\n");
    let scenario = SimScenario::parse(&text, "walk-in-place.toml").expect("scenario");
    let (run, log) = run(&scenario, "re-enable");
    assert!(!run.summary.fell, "{:?}", run.summary);
    // The drives reported their fault while the commands were cut, and position control after.
    let joints = read_topic(&log, &SENSORS_JOINTS).expect("joints");
    let state_at = |tick: u64| {
        joints
            .iter()
            .find(|j| j.msg.header.tick == tick)
            .map(|j| j.msg.drive_state[0])
            .expect("sample")
    };
    assert_eq!(state_at(1100), 4, "faulted");
    assert_eq!(state_at(2000), 1, "position control again");
    // The sequence: one reset (mode 3), from the first sample after the commands came back
    // that still showed the fault, then holding (2) at the measured posture, then following (1).
    let commands = read_topic(&log, &SERVO_COMMAND).expect("commands");
    let resets: Vec<u64> = commands
        .iter()
        .filter(|c| c.msg.mode == 3)
        .map(|c| c.msg.header.tick)
        .collect();
    assert!(!resets.is_empty(), "no reset");
    assert!(
        resets.iter().all(|&t| (1050..1200).contains(&t)),
        "{resets:?}"
    );
    let after = resets[resets.len() - 1];
    let next = commands
        .iter()
        .find(|c| c.msg.header.tick == after + 1)
        .expect("next");
    let reset = commands
        .iter()
        .find(|c| c.msg.header.tick == after)
        .expect("reset");
    assert_eq!(next.msg.mode, 2, "held");
    assert_eq!(
        next.msg.position, reset.msg.position,
        "at the posture measured"
    );
    assert!(
        commands
            .iter()
            .any(|c| c.msg.header.tick > after && c.msg.mode == 1),
        "following again"
    );
    // And it walked its six steps afterwards.
    assert!(run.summary.steps_taken >= 6, "{:?}", run.summary);
}

use capstep_tests::true_yaw;

/// walk-turn.toml: a velocity command turns the robot in place; a zero command stops it. On the
/// simulator's truth, it ends turned 90 degrees (within 5), the pelvis within 10 cm of where it
/// started, standing on both feet side by side, and the plans name the command they follow.
#[test]
fn a_velocity_command_turns_the_robot_90_degrees_in_place() {
    let scenario = SimScenario::load(&scenario_file("walk-turn.toml")).expect("scenario");
    let (run, log) = run(&scenario, "walk-turn");
    let s = &run.summary;
    assert!(!s.fell, "{s:?}");
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    let (start, end) = (&truth[0].msg, &truth[truth.len() - 1].msg);
    let turned = true_yaw(end) - true_yaw(start);
    assert!(
        (turned - std::f64::consts::FRAC_PI_2).abs() < 5f64.to_radians(),
        "turned {:.1} degrees",
        turned.to_degrees()
    );
    let moved = (end.base_position[0] - start.base_position[0])
        .hypot(end.base_position[1] - start.base_position[1]);
    assert!(moved < 0.10, "the pelvis moved {moved:.3} m");
    // Side by side: the left sole 0.22 m left of the right across the new heading, not ahead of
    // it (the truth lists the right sole first).
    let d = [
        end.sole_position[3] - end.sole_position[0],
        end.sole_position[4] - end.sole_position[1],
    ];
    let (c, sn) = (true_yaw(end).cos(), true_yaw(end).sin());
    let (along, across) = (c * d[0] + sn * d[1], -sn * d[0] + c * d[1]);
    assert!(
        along.abs() < 0.03 && (across - 0.22).abs() < 0.03,
        "{along} {across}"
    );
    assert!(
        end.sole_force[2] > 0.3 * s.weight_n && end.sole_force[5] > 0.3 * s.weight_n,
        "{end:?}"
    );
    let plans = read_topic(&log, &PLAN_PATTERN).expect("plans");
    let driven = plans
        .iter()
        .filter(|p| p.msg.velocity_command[2] > 0.16)
        .count();
    assert!(driven > 1500, "{driven} plans follow the command");
    assert_eq!(plans.last().expect("plans").msg.velocity_command, [0.0; 3]);
    // Every node the registry can replay re-runs on this log bit for bit, the requests included.
    for node in capstep_launch::registry::replayable() {
        let r = capstep_launch::registry::replay_node(node, &log).expect("replay");
        assert!(r.bit_exact() && r.skipped == 0, "{node}: {r:?}");
    }
}

/// The truth sample nearest `t` \[s\].
fn truth_at(
    truth: &[capstep_record::Logged<capstep_msg::SimTruth>],
    t: f64,
) -> capstep_msg::SimTruth {
    truth
        .iter()
        .min_by(|a, b| (a.msg.time - t).abs().total_cmp(&(b.msg.time - t).abs()))
        .expect("truth")
        .msg
}

/// walk-circle.toml: one velocity command of 0.225 m/s turning at 0.15 rad/s walks a circle of
/// 1.5 m radius: from the first step to the stop, the CoM stays within 10 cm of it (on the
/// simulator's truth), and the robot goes more than once round. Its gyro's vertical reading is
/// 0.005 rad/s off, 0.3 rad over the minute if integrated as it comes: the estimator measures the
/// bias while the robot stands before the command (the 2.3 s it takes turn the heading by 0.012
/// rad, taken back then), and its heading ends within 0.01 rad of the truth's.
#[test]
fn one_velocity_command_walks_a_circle_of_its_radius() {
    let scenario = SimScenario::load(&scenario_file("walk-circle.toml")).expect("scenario");
    let (run, log) = run(&scenario, "walk-circle");
    assert!(!run.summary.fell, "{:?}", run.summary);
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    let radius = 0.225 / 0.15;
    // The CoM averaged over a gait cycle (1.6 s, two steps): the path, without the sway from
    // foot to foot.
    let cycle = 1600;
    let mut worst: f64 = 0.0;
    for w in truth
        .windows(cycle)
        .filter(|w| (5.0..60.0).contains(&w[0].msg.time))
    {
        let n = w.len() as f64;
        let c = [0, 1].map(|a| w.iter().map(|t| t.msg.com[a]).sum::<f64>() / n);
        worst = worst.max((c[0].hypot(c[1] - radius) - radius).abs());
    }
    assert!(
        worst < 0.10,
        "the CoM's path left the circle by {worst:.3} m"
    );
    // The turn unwrapped sample by sample: it passes half a turn.
    let round: f64 = truth
        .windows(2)
        .map(|w| {
            let d = true_yaw(&w[1].msg) - true_yaw(&w[0].msg);
            (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
        })
        .sum();
    assert!(round > std::f64::consts::TAU, "turned {round:.2} rad");
    let e = &run.summary.estimator;
    assert!(e.yaw_max_rad < 0.02 && e.yaw_last_rad.abs() < 0.01, "{e:?}");
}

/// walk-velocity.toml: forward, sideways, turning and backward commands, each measured over two
/// whole gait cycles (3.2 s, so the sway cancels) once its steps have taken over: the robot moves
/// at each commanded speed within 10 %, and the zero command stops it, feet side by side.
#[test]
fn velocity_commands_reach_their_speeds_and_a_zero_command_stops_the_robot() {
    let scenario = SimScenario::load(&scenario_file("walk-velocity.toml")).expect("scenario");
    let (run, log) = run(&scenario, "walk-velocity");
    assert!(!run.summary.fell, "{:?}", run.summary);
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    // Displacement over [t0, t0 + 3.2 s] in the frame of the heading at t0, and the turn.
    let over = |t0: f64| {
        let (a, b) = (truth_at(&truth, t0), truth_at(&truth, t0 + 3.2));
        let d = [b.com[0] - a.com[0], b.com[1] - a.com[1]];
        let yaw = true_yaw(&a);
        let (c, s) = (yaw.cos(), yaw.sin());
        let along = [c * d[0] + s * d[1], -s * d[0] + c * d[1]];
        [along[0] / 3.2, along[1] / 3.2, (true_yaw(&b) - yaw) / 3.2]
    };
    for (name, t0, axis, want) in [
        ("forward", 3.4, 0, 0.2),
        ("sideways", 8.6, 1, -0.04),
        ("turning", 13.4, 2, 0.15),
        ("backward", 18.6, 0, -0.1),
    ] {
        let got = over(t0);
        assert!(
            (got[axis] - want).abs() <= 0.1 * want.abs(),
            "{name}: {got:?} for {want}"
        );
    }
    let end = &truth[truth.len() - 1].msg;
    let stopped = over(25.0);
    assert!(
        stopped[0].abs() < 0.01 && stopped[1].abs() < 0.01,
        "{stopped:?}"
    );
    assert!(
        end.sole_force[2] > 0.3 * run.summary.weight_n
            && end.sole_force[5] > 0.3 * run.summary.weight_n,
        "{end:?}"
    );
}

/// walk-footsteps.toml: an explicit list with a turn is walked as given: the feet end on its last
/// two footholds (within 5 cm, on the simulator's truth) turned 0.5 rad. A second list sent while
/// it walks, whose left foot crosses over the right, is refused and counted, and the walk under
/// way goes on as if it had not come.
#[test]
fn a_footstep_list_with_a_turn_is_walked_as_given() {
    let text = std::fs::read_to_string(scenario_file("walk-footsteps.toml")).expect("scenario");
    let crossing = capstep_tests::crossing_footstep_request(3.0);
    let scenario =
        SimScenario::parse(&format!("{text}\n{crossing}"), "walk-footsteps").expect("scenario");
    let (run, log) = run(&scenario, "walk-footsteps");
    assert!(!run.summary.fell, "{:?}", run.summary);
    assert_eq!(run.summary.walk_requests_refused, 1, "{:?}", run.summary);
    // The walk drawn from above, its turned soles with it.
    let png = std::fs::read(out_dir_of(&run).join("top_view.png")).expect("top_view.png");
    assert!(png.starts_with(b"\x89PNG"));
    let plans = read_topic(&log, &capstep_msg::topics::PLAN_PATTERN).expect("plans");
    assert!(
        plans
            .iter()
            .all(|p| p.msg.walk_id == 1 || p.msg.walk_id == 0),
        "only the first list was planned"
    );
    let truth = read_topic(&log, &SIM_TRUTH).expect("truth");
    let end = &truth[truth.len() - 1].msg;
    // Each landing may be off by a few centimetres (the sole's compliance, the stabilizer).
    for (k, want) in [(0, [0.9778, 0.0631]), (3, [0.8723, 0.2561])] {
        let got = [end.sole_position[k], end.sole_position[k + 1]];
        let off = (got[0] - want[0]).hypot(got[1] - want[1]);
        assert!(off < 0.05, "sole {k}: {got:?} for {want:?}");
    }
    let turned = true_yaw(end) - true_yaw(&truth[0].msg);
    assert!(
        (turned - 0.5).abs() < 5f64.to_radians(),
        "turned {turned:.3} rad"
    );
}

/// push-turning.toml: a backward push of 42.5 N s in the world's -x while the robot turns in
/// place (the soles then at about 0.5 rad, so the push is along and across them): recovered by
/// the MPC's footstep adjustment, and lost without it.
#[test]
fn a_push_while_turning_is_recovered_by_a_step_and_lost_without_one() {
    let text = std::fs::read_to_string(scenario_file("push-turning.toml")).expect("scenario");
    let scenario = SimScenario::parse(&text, "push-turning").expect("scenario");
    let (with, log) = run(&scenario, "push-turning");
    assert!(!with.summary.fell, "{:?}", with.summary);
    assert!(
        with.summary.footstep_adjustment_max_m > 0.1,
        "{:?}",
        with.summary
    );
    assert_turned_during_push(&log);
    let without = run_changed(
        &text,
        "[params.mpc]\nfootstep_adjustment = false",
        "push-turning-no-adjust",
    );
    assert!(without.summary.fell, "{:?}", without.summary);
}

/// The push of `log` came while the robot was turned (its true heading then beyond 0.3 rad).
fn assert_turned_during_push(log: &[u8]) {
    let truth = read_topic(log, &SIM_TRUTH).expect("truth");
    let pushed = truth
        .iter()
        .find(|t| t.msg.push_force[0] != 0.0)
        .expect("the push is in the truth");
    assert!(
        true_yaw(&pushed.msg) > 0.3,
        "heading {}",
        true_yaw(&pushed.msg)
    );
}
