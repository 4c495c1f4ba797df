//! `capstep replay`: re-runs one node offline on the inputs it consumed in a recorded run and
//! checks that it produces the recorded outputs bit for bit ([`driver`], the same for every node;
//! `--node NAME`), or re-publishes recorded topics on a live bus ([`Republisher`]; `--topics`).
//! Also the chain-latency figures of a log.

pub mod driver;

use capstep_common::params::{ParamError, WalkingParams};
use capstep_msg::topics::{self, TopicMessage};
use capstep_pattern_gen::{PatternGenNode, walk_request};
use capstep_record::{RecordError, read_topic};
use capstep_recorder::RecorderNode;
use capstep_servo::ServoNode;
use serde::Serialize;

/// Why a replay could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The log could not be read.
    #[error(transparent)]
    Log(#[from] RecordError),
    /// The node is not one the registry can replay.
    #[error("unknown node {name} (replayable: {replayable})")]
    UnknownNode {
        /// The name asked for.
        name: String,
        /// The nodes that can be replayed, `, `-separated.
        replayable: String,
    },
    /// A replay's factory built a node of another name than the one it replays.
    #[error("the replay of {expected} built node {built}")]
    NodeMismatch {
        /// The node replayed.
        expected: String,
        /// The node its factory built.
        built: String,
    },
    /// The robot model.
    #[error(transparent)]
    Model(#[from] capstep_robot::ModelError),
    /// The estimator could not be built as the run built it.
    #[error("estimator: {0}")]
    Estimator(#[from] capstep_estimator::EstimatorError),
    /// can-io could not be built as the run built it.
    #[error("can-io: {0}")]
    CanIo(#[from] capstep_can_io::CanIoError),
    /// wbik could not be built as the run built it.
    #[error("wbik: {0}")]
    Wbik(#[from] capstep_wbik::WbikError),
    /// pattern-gen refused the log's walk or parameters.
    #[error("pattern-gen: {0}")]
    Pattern(#[from] capstep_common::pattern::PatternError),
    /// The log's walking parameters do not parse.
    #[error("metadata {WALKING_PARAMS_KEY}: {0}")]
    Params(ParamError),
    /// The log holds no start of the node (no step record numbered 1).
    #[error("the log holds no start of node {0} (no node/steps record of it numbered 1)")]
    NoSteps(String),
    /// No walk announced where a pattern-gen life began.
    #[error("no walk (plan/walk) announced at tick {0}, where pattern-gen started")]
    NoWalk(u64),
    /// A topic of the log decoded as two payload types.
    #[error("topic {0}: read with two payload types")]
    TypeMismatch(&'static str),
    /// A topic name that the topic table lacks.
    #[error("unknown topic {0}")]
    UnknownTopic(String),
    /// None of the topics to re-publish has a message.
    #[error("none of the topics has a message")]
    Empty,
    /// The bus refused a publisher or a sample.
    #[error("{topic}: {source}")]
    Bus {
        /// Topic.
        topic: &'static str,
        /// Why.
        source: capstep_bus::BusError,
    },
    /// A live node did not acknowledge a tick in time.
    #[error("lockstep: {topic} did not reach tick {tick} within {timeout:?}")]
    NoAck {
        /// The acknowledging topic.
        topic: &'static str,
        /// The tick awaited.
        tick: u64,
        /// How long.
        timeout: std::time::Duration,
    },
}

/// The outcome of a replay.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ReplayReport {
    /// Node.
    pub node: String,
    /// Outputs compared.
    pub compared: usize,
    /// The node's periods the replayed steps cover: each step and the periods its driver skipped
    /// before it (a node behind its deadlines, the recorder on a loaded machine, runs fewer
    /// steps over the same run).
    pub periods: u64,
    /// Outputs that differ.
    pub mismatches: usize,
    /// The first difference, described.
    pub first_mismatch: Option<String>,
    /// Times the node was restarted during the run (a new life begins at sequence number 1).
    pub restarts: usize,
    /// Steps recorded before the node's first recorded start, which cannot be re-created.
    pub skipped: usize,
    /// Where a damaged log (a recorder killed while writing) stopped the replay, and why.
    pub damaged: Option<String>,
    /// Steps not replayed: from a step whose inputs the log cannot give exactly as they were
    /// offered (a sample the log lacks, a record that could not name them all) to the end of
    /// that life of the node, whose state from there on the replay cannot know.
    pub not_replayed: usize,
    /// The first such step and why, described.
    pub first_not_replayed: Option<String>,
}

impl ReplayReport {
    /// Whether every step was replayed and every output matched.
    pub fn bit_exact(&self) -> bool {
        self.compared > 0 && self.mismatches == 0 && self.not_replayed == 0
    }
}

/// Metadata key of the walking parameters a run used (TOML, [`WalkingParams::to_toml_string`]).
pub const WALKING_PARAMS_KEY: &str = "walking_params";

/// The walking parameters of a log: its metadata's (keys a log of an older version lacks keep the
/// defaults), or the defaults for a log without them.
///
/// # Errors
/// The log is unreadable, or its parameters do not parse.
pub fn walking_params(log: &[u8]) -> Result<WalkingParams, ReplayError> {
    match capstep_record::read_metadata(log)?.get(WALKING_PARAMS_KEY) {
        Some(text) => WalkingParams::with_overrides_str(text).map_err(ReplayError::Params),
        None => Ok(WalkingParams::paper()),
    }
}

/// The CAN channels of a replayed can-io: in each tick (from the sync it sends), the frames it
/// received in that tick of the run, in their order, from the log's `can/frames`; what it sends
/// goes nowhere (its frames are compared as its outputs).
struct LoggedChannels {
    received:
        std::collections::HashMap<u32, std::collections::VecDeque<(usize, capstep_can::Frame)>>,
    now: std::collections::VecDeque<(usize, capstep_can::Frame)>,
    protocol: capstep_can::protocol::Protocol,
}

impl LoggedChannels {
    fn new(frames: &[capstep_msg::CanFrames], protocol: capstep_can::protocol::Protocol) -> Self {
        let mut received: std::collections::HashMap<u32, std::collections::VecDeque<_>> =
            std::collections::HashMap::new();
        for m in frames {
            let n = (m.count as usize).min(capstep_msg::MAX_FRAMES);
            for k in (0..n).filter(|&k| m.direction[k] == capstep_can_io::node::RECEIVED) {
                let mut f = capstep_can::Frame::new(m.id[k], usize::from(m.len[k]));
                let len = f.len();
                f.data_mut().copy_from_slice(&m.data[k][..len]);
                // The sync carries the tick's low 32 bits.
                received
                    .entry(m.header.tick as u32)
                    .or_default()
                    .push_back((usize::from(m.channel[k]), f));
            }
        }
        Self {
            received,
            now: std::collections::VecDeque::new(),
            protocol,
        }
    }
}

impl capstep_can::channels::CanChannels for LoggedChannels {
    fn send(&mut self, _: usize, frame: &capstep_can::Frame) -> Result<(), capstep_can::CanError> {
        if let Ok(capstep_can::protocol::Decoded::Sync { tick }) = self.protocol.decode(frame)
            && let Some(q) = self.received.remove(&tick)
        {
            self.now = q;
        }
        Ok(())
    }
    fn try_recv(&mut self) -> Result<Option<(usize, capstep_can::Frame)>, capstep_can::CanError> {
        Ok(self.now.pop_front())
    }
    fn wait(&mut self, _: std::time::Duration) -> Result<(), capstep_can::CanError> {
        Ok(())
    }
}

/// can-io on the frames it received in the run (its registry entry's replay).
pub fn replay_can_io(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    let model = capstep_robot::RobotModel::builtin()?;
    let names: Vec<&str> = model.joints().map(|j| j.name.as_str()).collect();
    let (frames, _) = driver::read_up_to_damage(log, &topics::CAN_FRAMES)?;
    let protocol = capstep_can_io::CanIo::new(&names)?.protocol().clone();
    driver::replay(log, "can-io", |_| {
        let channels = LoggedChannels::new(&frames, protocol.clone());
        Ok(capstep_can_io::CanIoNode::new(&names, Box::new(channels))?)
    })
}

/// The servo as the run built it (its registry entry's replay).
pub fn replay_servo(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    let model = capstep_robot::RobotModel::builtin()?;
    let limits = capstep_servo::joint_limits(&model);
    driver::replay(log, "servo", |_| Ok(ServoNode::new(limits.clone())))
}

/// The estimator as the run built it, from the log's walking parameters.
pub fn replay_estimator(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    use capstep_estimator::{EstimatorNode, EstimatorParams};
    let params = EstimatorParams::for_walking(&walking_params(log)?);
    let model = capstep_robot::RobotModel::builtin()?;
    driver::replay(log, "estimator", |_| {
        Ok(EstimatorNode::new(&model, params)?)
    })
}

/// wbik as the run built it, from the log's walking parameters.
pub fn replay_wbik(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    let params = walking_params(log)?;
    let model = capstep_robot::RobotModel::builtin()?;
    driver::replay(log, "wbik", |_| {
        Ok(capstep_wbik::WbikNode::from_params(&model, &params)?)
    })
}

/// The recorder on what it was offered: the log must hold every sample it took, and its steps
/// must come out as recorded.
pub fn replay_recorder(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    let meta = std::collections::BTreeMap::new();
    let base = capstep_record::read_time_base(log)?;
    driver::replay(log, "recorder", |_| {
        Ok(RecorderNode::new(
            std::io::Cursor::new(Vec::new()),
            &meta,
            base,
        )?)
    })
}

/// pattern-gen as the run built it: the log's walking parameters, and the walk of its command
/// line, which it announces (walk 0, with the bus tick of its time 0) at its first step. A life
/// whose first step took a request instead started standing where that walk stands.
pub fn replay_pattern_gen(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    let params = walking_params(log)?;
    let (walks, _) = driver::read_up_to_damage(log, &topics::PLAN_WALK)?;
    driver::replay(log, "pattern-gen", |tick| {
        let first = walks
            .iter()
            .filter(|w| w.header.tick == tick)
            .find(|w| w.id == 0);
        use capstep_common::footstep::{Walk, WalkRequest};
        // Where a walk of another form starts, the run stood with the driven step width.
        let standing = WalkRequest {
            steps: 0,
            step_length_m: 0.0,
            step_width_m: params.drive.step_width_m,
            first_swing: capstep_common::Side::Left,
            start_delay_s: 0.0,
        };
        let walk = match first {
            Some(w) => {
                // The walk of the command line is of the steps form.
                let walk = match walk_request(w) {
                    Ok(Walk::Steps(w)) => w,
                    _ => return Err(ReplayError::NoWalk(tick)),
                };
                let node = PatternGenNode::with_params(&params, &walk)?;
                return Ok(node.with_origin(w.origin_tick));
            }
            None => {
                let taken = walks
                    .iter()
                    .find(|w| w.header.tick == tick)
                    .ok_or(ReplayError::NoWalk(tick))?;
                match walk_request(taken) {
                    Ok(Walk::Steps(w)) => WalkRequest { steps: 0, ..w },
                    _ => standing,
                }
            }
        };
        Ok(PatternGenNode::with_params(&params, &walk)?)
    })
}

/// One recorded topic being re-published.
trait Stream {
    /// Bus tick of the next message, if any is left.
    fn next_time(&self) -> Option<u64>;
    /// Publishes the next message as recorded (header included).
    fn publish_next(&mut self) -> Result<(), ReplayError>;
    /// Topic and messages published.
    fn done(&self) -> (&'static str, usize);
}

struct TopicStream<T: TopicMessage> {
    msgs: Vec<capstep_record::Logged<T>>,
    next: usize,
    publisher: capstep_bus::Publisher<T>,
}

impl<T: TopicMessage> Stream for TopicStream<T> {
    fn next_time(&self) -> Option<u64> {
        self.msgs.get(self.next).map(|m| m.msg.header().tick)
    }
    fn publish_next(&mut self) -> Result<(), ReplayError> {
        let m = self.msgs[self.next].msg;
        self.next += 1;
        let topic = self.publisher.spec().name;
        self.publisher
            .publish_as_is(m)
            .map_err(|source| ReplayError::Bus { topic, source })
    }
    fn done(&self) -> (&'static str, usize) {
        (self.publisher.spec().name, self.next)
    }
}

struct OpenStreams<'a> {
    log: &'a [u8],
    bus: &'a capstep_bus::Bus,
    wanted: &'a [String],
    streams: Vec<Box<dyn Stream>>,
    error: Option<ReplayError>,
}

impl topics::TopicVisitor for OpenStreams<'_> {
    fn visit<T: TopicMessage>(&mut self, topic: &topics::Topic<T>) {
        if self.error.is_some() || !self.wanted.iter().any(|w| w == topic.spec.name) {
            return;
        }
        let name = topic.spec.name;
        let made = read_topic(self.log, topic)
            .map_err(ReplayError::from)
            .and_then(|msgs| {
                let publisher = self
                    .bus
                    .publisher(topic)
                    .map_err(|source| ReplayError::Bus {
                        topic: name,
                        source,
                    })?;
                Ok(TopicStream {
                    msgs,
                    next: 0,
                    publisher,
                })
            });
        match made {
            Ok(s) => self.streams.push(Box::new(s)),
            Err(e) => self.error = Some(e),
        }
    }
}

/// The newest tick a live node has published on one topic: the acknowledgement of a lockstep
/// replay.
pub struct Ack {
    latest: Box<dyn FnMut() -> Result<Option<u64>, capstep_bus::BusError>>,
    topic: &'static str,
}

impl std::fmt::Debug for Ack {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ack")
            .field("topic", &self.topic)
            .finish_non_exhaustive()
    }
}

struct OpenAck<'a> {
    bus: &'a capstep_bus::Bus,
    wanted: &'a str,
    made: Option<Result<Ack, ReplayError>>,
}

impl topics::TopicVisitor for OpenAck<'_> {
    fn visit<T: TopicMessage>(&mut self, topic: &topics::Topic<T>) {
        if topic.spec.name != self.wanted {
            return;
        }
        let name = topic.spec.name;
        self.made = Some(
            self.bus
                .subscriber(topic)
                .map_err(|source| ReplayError::Bus {
                    topic: name,
                    source,
                })
                .map(|mut sub| {
                    let latest = move || Ok(sub.latest()?.map(|m| m.header().tick));
                    Ack {
                        latest: Box::new(latest),
                        topic: name,
                    }
                }),
        );
    }
}

impl Ack {
    /// Watches `topic` on `bus`.
    pub fn new(bus: &capstep_bus::Bus, topic: &str) -> Result<Self, ReplayError> {
        let mut open = OpenAck {
            bus,
            wanted: topic,
            made: None,
        };
        topics::visit_all(&mut open);
        match open.made {
            Some(r) => r,
            None => Err(ReplayError::UnknownTopic(topic.to_string())),
        }
    }
}

/// Recorded topics ready to be re-published (decoded, publishers created).
pub struct Republisher {
    streams: Vec<Box<dyn Stream>>,
    first_tick: u64,
}

impl std::fmt::Debug for Republisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Republisher")
            .field("topics", &self.streams.len())
            .field("first_tick", &self.first_tick)
            .finish()
    }
}

impl Republisher {
    /// Decodes the topics `wanted` of `log` and creates their publishers on `bus`.
    pub fn new(log: &[u8], bus: &capstep_bus::Bus, wanted: &[String]) -> Result<Self, ReplayError> {
        for w in wanted {
            if !topics::ALL.iter().any(|s| s.name == w.as_str()) {
                return Err(ReplayError::UnknownTopic(w.clone()));
            }
        }
        let mut open = OpenStreams {
            log,
            bus,
            wanted,
            streams: Vec::new(),
            error: None,
        };
        topics::visit_all(&mut open);
        if let Some(e) = open.error {
            return Err(e);
        }
        let first_tick = open
            .streams
            .iter()
            .filter_map(|s| s.next_time())
            .min()
            .ok_or(ReplayError::Empty)?;
        Ok(Self {
            streams: open.streams,
            first_tick,
        })
    }

    /// Tick of the first message.
    pub fn first_tick(&self) -> u64 {
        self.first_tick
    }

    /// Publishes everything as recorded (headers included), the first tick at monotonic time
    /// `start_ns` and each later one at its tick, the recorded spacing divided by `speed`.
    /// Returns how many messages per topic.
    pub fn run(
        mut self,
        start_ns: u64,
        speed: f64,
    ) -> Result<Vec<(&'static str, usize)>, ReplayError> {
        while let Some((i, t)) = self
            .streams
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.next_time().map(|t| (i, t)))
            .min_by_key(|(_, t)| *t)
        {
            let due = start_ns
                + ((t - self.first_tick) as f64 * capstep_bus::TICK_NS as f64 / speed) as u64;
            let now = capstep_bus::monotonic_ns();
            if due > now {
                std::thread::sleep(std::time::Duration::from_nanos(due - now));
            }
            self.streams[i].publish_next()?;
        }
        Ok(self.streams.iter().map(|s| s.done()).collect())
    }

    /// Publishes tick by tick in lockstep with a live node: every message of a tick, then a wait
    /// until `ack` shows the node's output of that tick (at most `timeout` each), then the next
    /// tick. The replay so goes exactly as fast as the node, and none of its inputs is dropped
    /// from a queue because the replay ran ahead.
    pub fn run_lockstep(
        mut self,
        mut ack: Ack,
        timeout: std::time::Duration,
    ) -> Result<Vec<(&'static str, usize)>, ReplayError> {
        let mut acked: Option<u64> = None;
        while let Some(t) = self.streams.iter().filter_map(|s| s.next_time()).min() {
            for s in self.streams.iter_mut() {
                while s.next_time() == Some(t) {
                    s.publish_next()?;
                }
            }
            let since = std::time::Instant::now();
            while acked.is_none_or(|a| a < t) {
                let latest = (ack.latest)().map_err(|source| ReplayError::Bus {
                    topic: ack.topic,
                    source,
                })?;
                if let Some(k) = latest {
                    acked = Some(acked.map_or(k, |a| a.max(k)));
                    continue;
                }
                if since.elapsed() > timeout {
                    return Err(ReplayError::NoAck {
                        topic: ack.topic,
                        tick: t,
                        timeout,
                    });
                }
                std::thread::sleep(std::time::Duration::from_micros(100));
            }
        }
        Ok(self.streams.iter().map(|s| s.done()).collect())
    }
}

/// Sensor-to-command latency of a recorded run through the chain, for every servo command that
/// follows targets \[us\]: from the stamp of the joint sample that the command derives from (command
/// -> its joint targets -> their plan -> its state estimate -> that estimate's joint sample) to
/// the command's own stamp. The path includes the plan's logical execution time.
pub fn chain_latency_us(log: &[u8]) -> Result<Vec<f64>, ReplayError> {
    use std::collections::HashMap;
    let by_seq = |stamps: Vec<(u64, u64)>| stamps.into_iter().collect::<HashMap<u64, u64>>();
    let joints = by_seq(
        read_topic(log, &topics::SENSORS_JOINTS)?
            .iter()
            .map(|m| (m.msg.header.seq, m.msg.header.stamp_ns))
            .collect(),
    );
    let estimates = by_seq(
        read_topic(log, &topics::STATE_ESTIMATE)?
            .iter()
            .map(|m| (m.msg.header.seq, m.msg.joints_seq))
            .collect(),
    );
    let plans = by_seq(
        read_topic(log, &topics::PLAN_PATTERN)?
            .iter()
            .map(|m| (m.msg.header.seq, m.msg.estimate_seq))
            .collect(),
    );
    let targets = by_seq(
        read_topic(log, &topics::IK_JOINTS)?
            .iter()
            .map(|m| (m.msg.header.seq, m.msg.plan_seq))
            .collect(),
    );
    let mut out = Vec::new();
    for c in read_topic(log, &topics::SERVO_COMMAND)? {
        if c.msg.mode != 1 {
            continue;
        }
        let sensor = targets
            .get(&c.msg.targets_seq)
            .and_then(|p| plans.get(p))
            .and_then(|e| estimates.get(e))
            .and_then(|j| joints.get(j));
        if let Some(&stamp) = sensor {
            out.push(c.msg.header.stamp_ns.saturating_sub(stamp) as f64 * 1e-3);
        }
    }
    Ok(out)
}

/// For each joint-targets sample of a log (by sequence number), the F/T sample its stabilizer
/// took: (stamp \[ns\], tick, sequence number).
fn ft_of_targets(
    log: &[u8],
) -> Result<std::collections::HashMap<u64, (u64, u64, u64)>, RecordError> {
    use std::collections::HashMap;
    let ft: HashMap<u64, (u64, u64)> = read_topic(log, &topics::SENSORS_FT)?
        .iter()
        .map(|m| (m.msg.header.seq, (m.msg.header.stamp_ns, m.msg.header.tick)))
        .collect();
    Ok(read_topic(log, &topics::IK_JOINTS)?
        .iter()
        .filter_map(|m| {
            let &(stamp, tick) = ft.get(&m.msg.ft_seq)?;
            Some((m.msg.header.seq, (stamp, tick, m.msg.ft_seq)))
        })
        .collect())
}

/// The stabilizer's chain in a log, from each ankle F/T sample to the first servo command that
/// follows targets computed from it \[us\] (command stamp minus sample stamp; traced through
/// `ik/joints.ft_seq` and `servo/command.targets_seq`): can-io -> wbik -> servo.
///
/// # Errors
/// The log cannot be read.
pub fn ft_to_command_us(log: &[u8]) -> Result<Vec<f64>, RecordError> {
    let ft = ft_of_targets(log)?;
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    for c in read_topic(log, &topics::SERVO_COMMAND)? {
        if c.msg.mode != 1 {
            continue;
        }
        if let Some(&(stamp, _, seq)) = ft.get(&c.msg.targets_seq)
            && seen.insert(seq)
        {
            out.push(c.msg.header.stamp_ns.saturating_sub(stamp) as f64 * 1e-3);
        }
    }
    Ok(out)
}

/// Of the servo commands in a log that follow joint targets (mode 1), how many answer sensor
/// frames of their own tick (the F/T sample their targets took belongs to the command's tick: the
/// chain ran within the tick), and how many there are.
///
/// # Errors
/// The log cannot be read.
pub fn commands_answering_their_tick(log: &[u8]) -> Result<(usize, usize), RecordError> {
    let ft = ft_of_targets(log)?;
    let (mut same, mut total) = (0, 0);
    for c in read_topic(log, &topics::SERVO_COMMAND)? {
        if c.msg.mode != 1 {
            continue;
        }
        total += 1;
        let tick = ft.get(&c.msg.targets_seq).map(|&(_, tick, _)| tick);
        same += usize::from(tick == Some(c.msg.header.tick));
    }
    Ok((same, total))
}
