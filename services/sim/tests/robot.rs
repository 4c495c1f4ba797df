//! The simulated robot on its bus: a reset gives back the robot that was built, bit for bit.

use capstep_can::protocol::{DriveCommand, DriveMode};
use capstep_robot::RobotModel;
use capstep_sim::node::SimRobot;
use capstep_sim::scenario::SimScenario;

/// A push and a box early enough for a short run to meet both.
const SCENARIO: &str = r#"
name = "reset"
description = "A push and a box within 0.3 s"
duration_s = 1.0

[initial]
com_height_m = 0.77
half_width_m = 0.11

[script]
kind = "stand"
start_s = 0.0
shift_s = 1.0
lift_s = 0.5
hold_s = 0.5
step_height_m = 0.05

[[push]]
force_n = [-60.0, 0.0, 0.0]
start_s = 0.1
duration_s = 0.1

[[debris]]
size_m = [0.1, 0.1, 0.02]
at_s = 0.05
position_m = [0.4, 0.0]
"#;

/// `ticks` ticks with every drive commanded to `q0` in position mode: the truth after each.
fn run(robot: &mut SimRobot, q0: &[f64], ticks: u64) -> Vec<String> {
    let mut out = Vec::new();
    let mut truths = Vec::new();
    for tick in 1..=ticks {
        for (j, &q) in q0.iter().enumerate() {
            let c = DriveCommand {
                position: q,
                velocity: 0.0,
                torque_ff: 0.0,
                mode: DriveMode::Position,
                counter: (tick % 16) as u8,
            };
            let frame = robot.protocol().command(j, &c).expect("command frame");
            assert_eq!(robot.handle(&frame), None);
        }
        let sync = robot.protocol().sync(tick);
        assert_eq!(robot.handle(&sync), Some(tick));
        out.clear();
        robot.cycle(tick, &mut out);
        let frames: Vec<_> = out
            .iter()
            .map(|(c, f)| (*c, f.id(), f.data().to_vec()))
            .collect();
        truths.push(format!("{:?} {frames:?}", robot.truth()));
    }
    truths
}

#[test]
fn a_reset_robot_runs_as_a_new_one() {
    let model = RobotModel::builtin().expect("model");
    let scenario = SimScenario::parse(SCENARIO, "reset.toml").expect("scenario");
    let new = || {
        SimRobot::new(
            &model,
            scenario.params,
            &scenario.initial,
            scenario.events.clone(),
        )
        .expect("robot")
    };
    let mut robot = new();
    let (_, q0) = robot.world().configuration();
    let first = run(&mut robot, &q0, 300);
    assert!(
        robot.world().placed_obstacles().count() == 1,
        "the box is on the ground"
    );
    let (_, moved) = robot.world().configuration();
    assert_ne!(moved, q0, "the push moved the robot");
    robot.reset();
    assert_eq!(
        robot.world().placed_obstacles().count(),
        0,
        "the box is parked again"
    );
    assert_eq!(robot.last_tick(), None);
    let again = run(&mut robot, &q0, 300);
    assert_eq!(first, again, "the same ticks, the same robot");
    assert_eq!(run(&mut new(), &q0, 300), first, "as a robot built anew");
}
