//! The lockstep driver's own cost (a benchmark, not a timed test): the estimator, pattern-gen,
//! wbik and the servo stepped by `capstep_node::lockstep` on the recorded sensor samples of a
//! lockstep run of the robot walking in place, without MuJoCo and without the log. Per tick: the
//! whole tick (publishing the plant's samples, delivering them through the gates, stepping the
//! nodes, publishing their outputs), the nodes' own steps, and the difference, the driver. Run with
//! `cargo bench -p capstep-launch --bench lockstep`; it prints its table and writes it to
//! `docs/results/lockstep.md`.

use std::time::Instant;

use capstep_common::stats::Percentiles;
use capstep_estimator::{EstimatorNode, EstimatorParams};
use capstep_launch::results::{Table, publish};
use capstep_launch::runs::simrun::{SimOptions, SimScenario, run_sim};
use capstep_launch::supervisor::launcher::StealMeter;
use capstep_msg::topics::{self, Topic, TopicMessage};
use capstep_node::lockstep::Lockstep;
use capstep_pattern_gen::PatternGenNode;
use capstep_record::read_messages;
use capstep_robot::RobotModel;
use capstep_servo::ServoNode;
use capstep_wbik::WbikNode;

const ROUNDS: usize = 5;

fn msgs<T: TopicMessage>(log: &[u8], t: &Topic<T>) -> Vec<T> {
    read_messages(log, t).expect("topic")
}

fn main() {
    let steal = StealMeter::start();
    let dir = std::env::temp_dir().join(format!("capstep-bench-lockstep-{}", std::process::id()));
    let scenario =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/walk-in-place.toml");
    let scenario = SimScenario::load(&scenario).expect("scenario");
    let walk = match scenario.driver {
        capstep_sim::scenario::Driver::Walk(w) => w,
        capstep_sim::scenario::Driver::Script(_) => panic!("walk-in-place walks"),
    };
    let run = run_sim(
        &scenario,
        &SimOptions {
            log: true,
            plots: true,
            lockstep: true,
            out: dir.clone(),
            dump_qp: None,
        },
    )
    .expect("run");
    let log = std::fs::read(run.mcap.as_ref().expect("a recorded run")).expect("log");
    let _ = std::fs::remove_dir_all(&dir);
    let joints = msgs(&log, &topics::SENSORS_JOINTS);
    let imu = msgs(&log, &topics::SENSORS_IMU);
    let ft = msgs(&log, &topics::SENSORS_FT);
    let model = RobotModel::builtin().expect("model");
    let params = scenario.walking;
    let (mut total, mut nodes, mut driver) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        let mut ls = Lockstep::new(true);
        let est = ls
            .add(
                EstimatorNode::new(&model, EstimatorParams::for_walking(&params))
                    .expect("estimator"),
            )
            .expect("add");
        let pg = ls
            .add(PatternGenNode::with_params(&params, &walk).expect("pattern-gen"))
            .expect("add");
        let wbik = ls
            .add(WbikNode::from_params(&model, &params).expect("wbik"))
            .expect("add");
        let servo = ls
            .add(ServoNode::new(capstep_servo::joint_limits(&model)))
            .expect("add");
        let (pj, pi, pf) = (
            ls.publisher(&topics::SENSORS_JOINTS).expect("joints"),
            ls.publisher(&topics::SENSORS_IMU).expect("imu"),
            ls.publisher(&topics::SENSORS_FT).expect("ft"),
        );
        let node_time = |ls: &Lockstep| {
            [
                ls.step_times_us(&est).iter().sum::<f64>(),
                ls.step_times_us(&pg).iter().sum::<f64>(),
                ls.step_times_us(&wbik).iter().sum::<f64>(),
                ls.step_times_us(&servo).iter().sum::<f64>(),
            ]
            .iter()
            .sum::<f64>()
        };
        let (mut ji, mut ii, mut fi) = (0, 0, 0);
        let mut before = 0.0;
        for tick in 0..run.summary.ticks {
            let t0 = Instant::now();
            while ji < joints.len() && joints[ji].header.tick <= tick {
                ls.publish(&pj, tick, joints[ji]);
                ji += 1;
            }
            while ii < imu.len() && imu[ii].header.tick <= tick {
                ls.publish(&pi, tick, imu[ii]);
                ii += 1;
            }
            while fi < ft.len() && ft[fi].header.tick <= tick {
                ls.publish(&pf, tick, ft[fi]);
                fi += 1;
            }
            ls.step(tick);
            let all = t0.elapsed().as_secs_f64() * 1e6;
            let after = node_time(&ls);
            total.push(all);
            nodes.push(after - before);
            driver.push(all - (after - before));
            before = after;
        }
    }
    let mut t = Table::of_percentiles("per 1 kHz tick");
    for (name, mut v) in [
        (
            "whole tick (the plant's samples published, four nodes with their ports)",
            total,
        ),
        ("the nodes' own steps", nodes),
        (
            "the driver (gates, queues, stamping, publishing, the steps' records)",
            driver,
        ),
    ] {
        t.percentiles(name, &Percentiles::of(&mut v), 2, "us");
    }
    let body = format!(
        "The estimator, pattern-gen, wbik and the servo on the recorded sensor samples of a {} s \
         lockstep walk in place, {ROUNDS} rounds, no MuJoCo and no log.\n\n{t}",
        scenario.duration_s
    );
    println!("{body}");
    publish(
        "lockstep",
        "The lockstep driver",
        "cargo bench -p capstep-launch --bench lockstep",
        steal.share(),
        &body,
    )
    .unwrap_or_else(|e| panic!("{e}"));
}
