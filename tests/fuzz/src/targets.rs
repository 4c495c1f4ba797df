//! The targets: every parser of data that comes from outside a process.

use std::cell::RefCell;
use std::collections::BTreeMap;

use capstep_msg::CdrWriter;
use capstep_msg::topics::{self, Topic, TopicMessage, TopicVisitor};

use crate::Target;

/// Every target, in the order the command lists them.
pub static TARGETS: &[Target] = &[
    Target {
        name: "can-frames",
        about: "CAN frames of any id, length and content into can-io, then its cycle's samples",
        seeds: can_seeds,
        run: can_run,
    },
    Target {
        name: "sim-frames",
        about: "CAN frames of any id, length and content into the simulated robot, a sync among them",
        seeds: can_seeds,
        run: sim_run,
    },
    Target {
        name: "dbc",
        about: "text as the bus description (a DBC), with the channel layout over it, and as the layout",
        seeds: dbc_seeds,
        run: dbc_run,
    },
    Target {
        name: "cdr",
        about: "CDR bytes decoded as every message type of the topic table, then range-checked",
        seeds: cdr_seeds,
        run: cdr_run,
    },
    Target {
        name: "toml",
        about: "text as walking parameters, robot and LIPM scenarios and launch profiles",
        seeds: toml_seeds,
        run: toml_run,
    },
    Target {
        name: "mcap",
        about: "bytes as an MCAP log: metadata, a topic, up to the damage, segments merged",
        seeds: mcap_seeds,
        run: mcap_run,
    },
    Target {
        name: "replay",
        about: "bytes as a log replayed (the recorder's replay reads every topic)",
        seeds: mcap_seeds,
        run: replay_run,
    },
];

/// One frame of a `can-frames` input: channel, id (little endian), length, eight data bytes.
const FRAME_BYTES: usize = 14;

fn can_seeds() -> Vec<Vec<u8>> {
    let Ok(dbc) = capstep_can::dbc::Dbc::parse(capstep_can::ROBOT_DBC) else {
        return vec![Vec::new()];
    };
    // Every message of the robot's DBC once, on channel 0 and 1 in turn, with varied content.
    let mut all = Vec::new();
    for (k, m) in dbc.messages.iter().enumerate() {
        all.push((k % 2) as u8);
        all.extend_from_slice(&m.id.to_le_bytes());
        all.push(m.size as u8);
        all.extend((0..8).map(|i| (k * 31 + i * 7) as u8));
    }
    vec![all.clone(), all[..all.len() / 2].to_vec(), Vec::new()]
}

fn can_run(input: &[u8]) {
    thread_local! {
        static NAMES: Vec<String> = capstep_robot::RobotModel::builtin()
            .map(|m| m.joints().map(|j| j.name.clone()).collect())
            .unwrap_or_default();
    }
    let names = NAMES.with(Clone::clone);
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    let Ok(mut node) = capstep_can_io::CanIo::new(&names) else {
        return;
    };
    for (c, frame) in frames(input) {
        node.receive(c, &frame);
    }
    let out = node.finish_cycle();
    std::hint::black_box(out);
}

/// The frames of a `can-frames` input.
fn frames(input: &[u8]) -> impl Iterator<Item = (usize, capstep_can::Frame)> + '_ {
    input
        .chunks(FRAME_BYTES)
        .take_while(|f| f.len() >= 6)
        .filter_map(|f| {
            let id = u32::from_le_bytes([f[1], f[2], f[3], f[4]]);
            let len = usize::from(f[5]);
            let data = &f[6..];
            capstep_can::Frame::from_bytes(id, &data[..len.min(data.len())])
                .map(|frame| (usize::from(f[0]), frame))
        })
}

fn sim_run(input: &[u8]) {
    thread_local! {
        // Built once and reset per input: a new robot's MuJoCo model and standing IK cost 3 ms.
        static ROBOT: RefCell<Option<capstep_sim::node::SimRobot>> = RefCell::new({
            let text = include_str!("../../../launch/scenarios/stand.toml");
            let model = capstep_robot::RobotModel::builtin().ok();
            let scenario = capstep_sim::scenario::SimScenario::parse(text, "stand.toml").ok();
            model.zip(scenario).and_then(|(model, scenario)| {
                capstep_sim::node::SimRobot::new(
                    &model,
                    scenario.params,
                    &scenario.initial,
                    scenario.events,
                )
                .ok()
            })
        });
    }
    ROBOT.with_borrow_mut(|robot| {
        let Some(robot) = robot else { return };
        robot.reset();
        // Commands (of any value) latched, then each sync run: the physics and the answers.
        let mut out = Vec::new();
        for (_, f) in frames(input) {
            if let Some(tick) = robot.handle(&f) {
                out.clear();
                robot.cycle(tick, &mut out);
                std::hint::black_box((&out, robot.truth()));
            }
        }
    });
}

fn dbc_seeds() -> Vec<Vec<u8>> {
    vec![
        capstep_can::ROBOT_DBC.as_bytes().to_vec(),
        capstep_can::BUSES_TOML.as_bytes().to_vec(),
    ]
}

fn dbc_run(input: &[u8]) {
    let text = String::from_utf8_lossy(input);
    if let Ok(dbc) = capstep_can::dbc::Dbc::parse(&text) {
        let _ = capstep_can::load::Layout::parse(capstep_can::BUSES_TOML, &dbc);
        let _ = capstep_can::load::Layout::robot(&dbc);
    }
    thread_local! {
        // Parsed once: the input is the layout here, the bus description the shipped one.
        static ROBOT: Option<capstep_can::dbc::Dbc<'static>> =
            capstep_can::dbc::Dbc::parse(capstep_can::ROBOT_DBC).ok();
    }
    ROBOT.with(|robot| {
        if let Some(robot) = robot {
            let _ = capstep_can::load::Layout::parse(&text, robot);
        }
    });
}

struct Encode(Vec<Vec<u8>>);

impl TopicVisitor for Encode {
    fn visit<T: TopicMessage>(&mut self, _: &Topic<T>) {
        let mut w = CdrWriter::new();
        T::default().encode(&mut w);
        self.0.push(w.bytes().to_vec());
    }
}

fn cdr_seeds() -> Vec<Vec<u8>> {
    let mut e = Encode(Vec::new());
    topics::visit_all(&mut e);
    e.0
}

struct Decode<'a>(&'a [u8]);

impl TopicVisitor for Decode<'_> {
    fn visit<T: TopicMessage>(&mut self, _: &Topic<T>) {
        if let Ok(m) = T::decode(self.0) {
            std::hint::black_box((m.finite(), m.out_of_range()));
        }
    }
}

fn cdr_run(input: &[u8]) {
    topics::visit_all(&mut Decode(input));
}

fn toml_seeds() -> Vec<Vec<u8>> {
    [
        capstep_common::params::DEFAULT_WALKING_TOML,
        include_str!("../../../launch/scenarios/paper-push.toml"),
        include_str!("../../../launch/scenarios/walk-stop.toml"),
        include_str!("../../../launch/scenarios/paper-push-lipm.toml"),
        include_str!("../../../launch/scenarios/step-in-place-open-loop.toml"),
        include_str!("../../../launch/profiles/sim-chain.toml"),
        include_str!("../../../launch/profiles/mock-all.toml"),
    ]
    .iter()
    .map(|t| t.as_bytes().to_vec())
    .collect()
}

fn toml_run(input: &[u8]) {
    let text = String::from_utf8_lossy(input);
    let _ = capstep_common::params::WalkingParams::with_overrides_str(&text);
    let _ = capstep_sim::scenario::SimScenario::parse(&text, "fuzz.toml");
    let _ = capstep_launch::runs::scenario::Scenario::parse(&text, "fuzz.toml");
    let _ = capstep_launch::supervisor::launcher::Profile::parse(
        &text,
        std::path::Path::new("fuzz.toml"),
    );
}

fn mcap_seeds() -> Vec<Vec<u8>> {
    let mut meta = BTreeMap::new();
    meta.insert(
        "walking_params".to_string(),
        "[cp]\nk_cp = 2.5\n".to_string(),
    );
    let Ok(mut log) = capstep_record::McapLog::create(
        std::io::Cursor::new(Vec::new()),
        &meta,
        capstep_record::TimeBase::LOCKSTEP,
    ) else {
        return vec![Vec::new()];
    };
    let (Ok(cs), Ok(cn)) = (
        log.add_topic(&topics::SERVO_STATUS),
        log.add_topic(&topics::NODE_STEPS),
    ) else {
        return vec![Vec::new()];
    };
    for k in 1..40u64 {
        let mut s = capstep_msg::ServoStatus::default();
        s.header.tick = k;
        s.header.seq = k;
        let mut r = capstep_msg::NodeStep {
            node: capstep_msg::name_bytes("recorder"),
            inputs: 1,
            ..capstep_msg::NodeStep::default()
        };
        r.header.tick = k;
        r.header.seq = k;
        let _ = log.write(cs, &s, k);
        let _ = log.write(cn, &r, k);
        if k % 10 == 0 {
            let _ = log.flush_chunk();
        }
    }
    match log.finish() {
        Ok(c) => {
            let whole = c.into_inner();
            let half = whole[..whole.len() / 2].to_vec();
            vec![whole, half]
        }
        Err(_) => vec![Vec::new()],
    }
}

fn mcap_run(input: &[u8]) {
    let _ = capstep_record::read_metadata(input);
    let _ = capstep_record::read_messages(input, &topics::SERVO_STATUS);
    let _ = capstep_record::read_topic_until_damage(input, &topics::NODE_STEPS);
    let _ = capstep_record::merge_segments(&[input.to_vec()]);
}

fn replay_run(input: &[u8]) {
    let _ = capstep_launch::registry::replay_node("recorder", input);
}
