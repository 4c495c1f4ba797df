//! The node model's conformance test, one body for every driver's transport (as iceoryx2 writes
//! `fn test<S: Service>()`): each node, stepped tick by tick on the same inputs, publishes the same
//! samples on the lockstep driver's in-process queues as on the iceoryx2 bus of the process
//! driver, start-up included. Inputs are the topics of a lockstep run of the robot walking in
//! place; both transports re-stamp them the same way. The two nodes at the CAN bus, can-io and
//! the simulated robot, run as a pair on in-process channels, their read phases before their
//! steps, on the run's servo commands.

use capstep_bus::{Bus, BusConfig, BusFilesGuard, BusTransport};
use capstep_estimator::{EstimatorNode, EstimatorParams};
use capstep_msg::CdrWriter;
use capstep_msg::topics::{self, Topic, TopicMessage};
use capstep_node::lockstep::Topics;
use capstep_node::{Node, Runner, TickClock, Transport, describe};
use capstep_pattern_gen::PatternGenNode;
use capstep_record::read_messages;
use capstep_robot::RobotModel;
use capstep_servo::ServoNode;
use capstep_wbik::WbikNode;

mod support;

/// Recorded samples of one topic, published when their tick comes.
struct Feed<T: TopicMessage> {
    topic: &'static Topic<T>,
    samples: Vec<T>,
    port: Option<usize>,
    next: usize,
}

trait Pump<X: Transport> {
    fn connect(&mut self, t: &mut X, wanted: &[&str]);
    fn pump(&mut self, t: &mut X, tick: u64);
}

impl<T: TopicMessage, X: Transport> Pump<X> for Feed<T> {
    fn connect(&mut self, t: &mut X, wanted: &[&str]) {
        if wanted.contains(&self.topic.spec.name) {
            self.port = Some(t.advertise(self.topic).expect("publisher"));
        }
    }
    fn pump(&mut self, t: &mut X, tick: u64) {
        let Some(port) = self.port else { return };
        while let Some(m) = self.samples.get(self.next) {
            let at = m.header().tick;
            if at > tick {
                break;
            }
            t.publish(port, at, *m).expect("publish");
            self.next += 1;
        }
    }
}

/// A node's output topic, read after each step; each sample encoded with its time stamp zeroed
/// (the bus stamps the system's time, the lockstep queues simulated time).
struct Collect<T: TopicMessage> {
    topic: &'static Topic<T>,
    sub: Option<usize>,
}

trait Drain<X: Transport> {
    fn connect(&mut self, t: &mut X, wanted: &[&str]);
    fn drain(&mut self, t: &mut X, tick: u64, out: &mut Vec<(u64, &'static str, Vec<u8>)>);
}

impl<T: TopicMessage, X: Transport> Drain<X> for Collect<T> {
    fn connect(&mut self, t: &mut X, wanted: &[&str]) {
        if wanted.contains(&self.topic.spec.name) {
            self.sub = Some(
                t.subscribe(self.topic, self.topic.spec.buffer)
                    .expect("subscriber"),
            );
        }
    }
    fn drain(&mut self, t: &mut X, tick: u64, out: &mut Vec<(u64, &'static str, Vec<u8>)>) {
        let Some(sub) = self.sub else { return };
        while let Some(mut m) = t.receive::<T>(sub).expect("receive") {
            m.header_mut().stamp_ns = 0;
            let mut w = CdrWriter::new();
            m.encode(&mut w);
            out.push((tick, self.topic.spec.name, w.bytes().to_vec()));
        }
    }
}

struct Recorded {
    joints: Vec<capstep_msg::JointState>,
    imu: Vec<capstep_msg::Imu>,
    ft: Vec<capstep_msg::FootWrench>,
    estimate: Vec<capstep_msg::StateEstimate>,
    plan: Vec<capstep_msg::PatternPlan>,
    walk: Vec<capstep_msg::WalkCommand>,
    targets: Vec<capstep_msg::JointTargets>,
    command: Vec<capstep_msg::ServoCommand>,
    scenario: capstep_launch::runs::simrun::SimScenario,
    ticks: u64,
}

/// A lockstep run of 3 s of walking in place, in `out` (one per test: the tests run at once).
fn recorded(out: &str) -> Recorded {
    let (run, log) = support::lockstep_log(
        "walk-in-place.toml",
        "duration_s = 8.0",
        "duration_s = 3.0",
        out,
    );
    let text = capstep_record::read_metadata(&log).expect("metadata")["scenario"].clone();
    let scenario = capstep_launch::runs::simrun::SimScenario::parse(&text, "walk-in-place.toml")
        .expect("scenario");
    Recorded {
        joints: read_messages(&log, &topics::SENSORS_JOINTS).expect("topic"),
        imu: read_messages(&log, &topics::SENSORS_IMU).expect("topic"),
        ft: read_messages(&log, &topics::SENSORS_FT).expect("topic"),
        estimate: read_messages(&log, &topics::STATE_ESTIMATE).expect("topic"),
        plan: read_messages(&log, &topics::PLAN_PATTERN).expect("topic"),
        walk: read_messages(&log, &topics::PLAN_WALK).expect("topic"),
        targets: read_messages(&log, &topics::IK_JOINTS).expect("topic"),
        command: read_messages(&log, &topics::SERVO_COMMAND).expect("topic"),
        scenario,
        ticks: run.summary.ticks,
    }
}

fn feed<T: TopicMessage, X: Transport>(
    topic: &'static Topic<T>,
    samples: &[T],
) -> Box<dyn Pump<X>> {
    Box::new(Feed {
        topic,
        samples: samples.to_vec(),
        port: None,
        next: 0,
    })
}

fn collect<T: TopicMessage, X: Transport>(topic: &'static Topic<T>) -> Box<dyn Drain<X>> {
    Box::new(Collect { topic, sub: None })
}

/// Steps `node` on `transport` over the recorded ticks, on its period, and returns what it
/// published, tick by tick.
fn drive<N: Node, X: Transport>(
    transport: &mut X,
    node: N,
    rec: &Recorded,
) -> Vec<(u64, &'static str, Vec<u8>)> {
    let (mut i, mut o) = node.ports();
    let inputs: Vec<&str> = describe(&mut i).iter().map(|p| p.topic).collect();
    let outputs: Vec<&str> = describe(&mut o).iter().map(|p| p.topic).collect();
    let mut runner = Runner::new(node, transport).expect("runner");
    let mut feeds: Vec<Box<dyn Pump<X>>> = vec![
        feed(&topics::SENSORS_JOINTS, &rec.joints),
        feed(&topics::SENSORS_IMU, &rec.imu),
        feed(&topics::SENSORS_FT, &rec.ft),
        feed(&topics::STATE_ESTIMATE, &rec.estimate),
        feed(&topics::PLAN_PATTERN, &rec.plan),
        feed(&topics::PLAN_WALK, &rec.walk),
        feed(&topics::IK_JOINTS, &rec.targets),
        feed(&topics::SERVO_COMMAND, &rec.command),
    ];
    let mut collectors: Vec<Box<dyn Drain<X>>> = vec![
        collect(&topics::STATE_ESTIMATE),
        collect(&topics::PLAN_PATTERN),
        collect(&topics::PLAN_WALK),
        collect(&topics::IK_JOINTS),
        collect(&topics::SERVO_COMMAND),
        collect(&topics::SERVO_STATUS),
    ];
    for f in &mut feeds {
        f.connect(transport, &inputs);
    }
    for c in &mut collectors {
        c.connect(transport, &outputs);
    }
    let period = runner.node().period_ticks();
    let mut out = Vec::new();
    for tick in 0..rec.ticks {
        for f in &mut feeds {
            f.pump(transport, tick);
        }
        if tick.is_multiple_of(period) {
            runner
                .step(transport, tick, 0, &TickClock(tick))
                .expect("step");
        }
        for c in &mut collectors {
            c.drain(transport, tick, &mut out);
        }
    }
    assert_eq!(runner.errors(), 0, "{}: step errors", runner.node().name());
    out
}

/// can-io and the simulated robot on `transport`, on in-process CAN channels, over the recorded
/// ticks: each tick their read phases (can-io's sync, the robot's answers, can-io's samples),
/// then their steps (can-io sends the run's servo command); returns what they published.
fn drive_plant<X: Transport>(
    transport: &mut X,
    rec: &Recorded,
) -> Vec<(u64, &'static str, Vec<u8>)> {
    use capstep_can::local_bus::{LocalCan, LocalChannel};
    use capstep_node::Sensed;
    let model = RobotModel::builtin().expect("model");
    let names: Vec<&str> = model.joints().map(|j| j.name.as_str()).collect();
    let layout = capstep_launch::runs::simrun::bus_layout().expect("layout");
    let (mut io_side, mut sim_side): (Vec<LocalCan>, Vec<LocalCan>) = (Vec::new(), Vec::new());
    for c in &layout.channels {
        let channel = LocalChannel::new(&c.name);
        io_side.push(channel.join());
        sim_side.push(channel.join());
    }
    let io = capstep_can_io::CanIoNode::new(&names, Box::new(io_side)).expect("can-io");
    let sim =
        capstep_sim::node::SimNode::new(&model, &rec.scenario, Box::new(sim_side)).expect("sim");
    let mut feeds: Vec<Box<dyn Pump<X>>> = vec![feed(&topics::SERVO_COMMAND, &rec.command)];
    for f in &mut feeds {
        f.connect(transport, &[topics::SERVO_COMMAND.spec.name]);
    }
    let mut io = Runner::new(io, transport).expect("runner");
    let mut sim = Runner::new(sim, transport).expect("runner");
    let mut collectors: Vec<Box<dyn Drain<X>>> = vec![
        collect(&topics::SENSORS_JOINTS),
        collect(&topics::SENSORS_IMU),
        collect(&topics::SENSORS_FT),
        collect(&topics::CAN_FRAMES),
        collect(&topics::CAN_STATUS),
        collect(&topics::SIM_TRUTH),
    ];
    let outputs: Vec<&str> = topics::ALL.iter().map(|t| t.name).collect();
    for c in &mut collectors {
        c.connect(transport, &outputs);
    }
    let mut out = Vec::new();
    for tick in 0..rec.ticks {
        for f in &mut feeds {
            f.pump(transport, tick);
        }
        let clock = TickClock(tick);
        let mut done = [false; 2];
        for last in [false, false, true] {
            if !done[0] {
                done[0] = io.sense(transport, tick, last, &clock).expect("sense") == Sensed::Done;
            }
            if !done[1] {
                done[1] = sim.sense(transport, tick, last, &clock).expect("sense") == Sensed::Done;
            }
        }
        io.step(transport, tick, 0, &clock).expect("step");
        sim.step(transport, tick, 0, &clock).expect("step");
        for c in &mut collectors {
            c.drain(transport, tick, &mut out);
        }
    }
    assert_eq!((io.errors(), sim.errors()), (0, 0), "plant: step errors");
    out
}

/// The same outputs from two transports, and at least `expect_outputs` of them.
fn same(
    name: &str,
    local: &[(u64, &'static str, Vec<u8>)],
    on_bus: &[(u64, &'static str, Vec<u8>)],
    expect_outputs: usize,
) {
    assert!(
        local.len() >= expect_outputs,
        "{name}: {} outputs, expected at least {expect_outputs}",
        local.len()
    );
    assert_eq!(local.len(), on_bus.len(), "{name}: output counts differ");
    for (a, b) in local.iter().zip(on_bus) {
        assert_eq!(
            (a.0, a.1),
            (b.0, b.1),
            "{name}: outputs in a different order"
        );
        assert!(a.2 == b.2, "{name}: {} at tick {} differs", a.1, a.0);
    }
}

/// The same node on both transports: identical outputs, and some of them.
fn conforms<N: Node>(make: impl Fn() -> N, rec: &Recorded, expect_outputs: usize) {
    let name = make().name();
    let local = drive(&mut Topics::default(), make(), rec);
    let config = BusConfig::isolated(&format!("conformance-{name}"));
    let _files = BusFilesGuard::new(&config);
    let bus = Bus::open(&config, "conformance").expect("bus");
    let on_bus = drive(&mut BusTransport::new(&bus), make(), rec);
    same(name, &local, &on_bus, expect_outputs);
}

#[test]
fn every_controller_node_publishes_the_same_samples_under_the_lockstep_and_the_process_transport() {
    let rec = recorded("conformance-controller");
    let model = RobotModel::builtin().expect("model");
    let params = capstep_common::params::WalkingParams::paper();
    let ticks = rec.ticks as usize;
    conforms(
        || EstimatorNode::new(&model, EstimatorParams::for_walking(&params)).expect("estimator"),
        &rec,
        ticks,
    );
    conforms(
        || WbikNode::from_params(&model, &params).expect("wbik"),
        &rec,
        ticks / 2,
    );
    conforms(
        || ServoNode::new(capstep_servo::joint_limits(&model)),
        &rec,
        2 * ticks,
    );
    let walk = capstep_common::footstep::WalkRequest {
        steps: 6,
        step_length_m: 0.0,
        step_width_m: 0.22,
        first_swing: capstep_common::Side::Left,
        start_delay_s: 1.0,
    };
    conforms(
        || PatternGenNode::with_params(&params, &walk).expect("pattern-gen"),
        &rec,
        ticks / 5,
    );
}

#[test]
fn can_io_and_the_simulated_robot_publish_the_same_samples_under_both_transports() {
    let rec = recorded("conformance-plant");
    let local = drive_plant(&mut Topics::default(), &rec);
    let config = BusConfig::isolated("conformance-plant");
    let _files = BusFilesGuard::new(&config);
    let bus = Bus::open(&config, "conformance").expect("bus");
    let on_bus = drive_plant(&mut BusTransport::new(&bus), &rec);
    // Joints, IMU, F/T, frames, status and truth every tick.
    same("can-io and sim", &local, &on_bus, 6 * rec.ticks as usize);
    // The run's own samples again: the pair on the run's commands is the run's plant.
    let joints: Vec<&Vec<u8>> = local
        .iter()
        .filter(|s| s.1 == topics::SENSORS_JOINTS.spec.name)
        .map(|s| &s.2)
        .collect();
    assert_eq!(joints.len(), rec.joints.len());
    for (got, m) in joints.iter().zip(&rec.joints) {
        use capstep_msg::{Ros2Message, Stamped};
        let mut m = *m;
        m.header_mut().stamp_ns = 0;
        let mut w = CdrWriter::new();
        m.encode(&mut w);
        assert!(
            **got == w.bytes(),
            "joints at tick {} differ from the run's",
            m.header.tick
        );
    }
}
