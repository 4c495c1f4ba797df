//! `capstep replay --node NAME FILE.mcap`: re-runs one node offline on the inputs it consumed in a
//! recorded run and checks that it produces the recorded outputs bit for bit.
//!
//! Nodes record what they consumed: a plan names the sequence number of the state estimate it was
//! computed from, a servo command the sequence numbers of the first and the newest plan and joint
//! targets received, and of the joint sample whose posture it held before its first targets. The replay feeds the node exactly those inputs, in the order they were
//! published, tick by tick, and compares the CDR bytes of each output (same header) with the log.

use capstep_common::params::WalkingParams;
use capstep_msg::CdrWriter;
use capstep_msg::topics::{self, TopicMessage};
use capstep_pattern_gen::{LoggedBudget, PatternGenNode, walk_request};
use capstep_record::{RecordError, read_topic};
use capstep_servo::ServoNode;
use serde::Serialize;

/// Why a replay could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The log could not be read.
    #[error(transparent)]
    Log(#[from] RecordError),
    /// The node is not one the registry can replay.
    #[error("unknown node {name} (replayable: {})", crate::registry::replayable().join(", "), name = .0)]
    UnknownNode(String),
    /// The robot model.
    #[error(transparent)]
    Model(#[from] capstep_robot::ModelError),
    /// The estimator could not be built as the run built it.
    #[error("estimator: {0}")]
    Estimator(#[from] capstep_common::filter::FilterError),
    /// wbik could not be built as the run built it.
    #[error("wbik: {0}")]
    Wbik(#[from] capstep_wbik::WbikError),
    /// pattern-gen refused the log's walk or parameters.
    #[error("pattern-gen: {0}")]
    Pattern(#[from] capstep_common::pattern::PatternError),
    /// The log lacks what the node needs.
    #[error("{0}")]
    Missing(String),
}

/// The outcome of a replay.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ReplayReport {
    /// Node.
    pub node: String,
    /// Outputs compared.
    pub compared: usize,
    /// Outputs that differ.
    pub mismatches: usize,
    /// The first difference, described.
    pub first_mismatch: Option<String>,
    /// Times the node was restarted during the run (a new life begins at sequence number 1).
    pub restarts: usize,
}

impl ReplayReport {
    /// Whether every output matched.
    pub fn bit_exact(&self) -> bool {
        self.compared > 0 && self.mismatches == 0
    }
}

struct Compare {
    a: CdrWriter,
    b: CdrWriter,
    report: ReplayReport,
}

impl Compare {
    fn new(node: &str) -> Self {
        Self {
            a: CdrWriter::new(),
            b: CdrWriter::new(),
            report: ReplayReport {
                node: node.to_string(),
                compared: 0,
                mismatches: 0,
                first_mismatch: None,
                restarts: 0,
            },
        }
    }

    /// The replay gave no output where the run recorded one.
    fn none(&mut self, tick: u64, why: &dyn std::fmt::Display) {
        self.report.compared += 1;
        self.report.mismatches += 1;
        self.report
            .first_mismatch
            .get_or_insert_with(|| format!("tick {tick}: the replay produced nothing: {why}"));
    }

    fn check<T: TopicMessage>(&mut self, recorded: &T, mut replayed: T) {
        *replayed.header_mut() = *recorded.header();
        recorded.encode(&mut self.a);
        replayed.encode(&mut self.b);
        self.report.compared += 1;
        if self.a.bytes() != self.b.bytes() {
            self.report.mismatches += 1;
            if self.report.first_mismatch.is_none() {
                self.report.first_mismatch = Some(format!(
                    "tick {}: recorded {recorded:?}, replayed {replayed:?}",
                    recorded.header().tick
                ));
            }
        }
    }
}

/// Re-runs `node` on the log `log`.
pub fn replay_node(node: &str, log: &[u8]) -> Result<ReplayReport, ReplayError> {
    match crate::registry::find(node).and_then(|n| n.replay) {
        Some(replay) => replay(log),
        None => Err(ReplayError::UnknownNode(node.to_string())),
    }
}

/// Re-runs the node on `log` (its registry entry's replay).
pub fn replay_servo(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    let plans = read_topic(log, &topics::PLAN_PATTERN)?;
    let targets = read_topic(log, &topics::IK_JOINTS)?;
    let commands = read_topic(log, &topics::SERVO_COMMAND)?;
    // Joint samples: the power-on posture, and the torques of the newest one each tick.
    let joints = match read_topic(log, &topics::SENSORS_JOINTS) {
        Err(RecordError::NoChannel(_)) => Vec::new(),
        other => other?,
    };
    let mut cmp = Compare::new("servo");
    let model = capstep_robot::RobotModel::builtin()?;
    let limits = capstep_servo::joint_limits(&model);
    let mut node = ServoNode::new(limits.clone());
    let (mut pi, mut ti) = (None, None);
    // Where the joint samples were read up to, and the one whose torques the node has.
    let (mut ji, mut fed) = (0, None);
    for c in &commands {
        let c = &c.msg;
        if c.header.seq == 1 && cmp.report.compared > 0 {
            cmp.report.restarts += 1;
            node = ServoNode::new(limits.clone());
            (pi, ti, fed) = (None, None, None);
        }
        // Where its inputs begin: the first plan and targets this servo received.
        if pi.is_none() && c.plan_seq_from != 0 {
            pi = plans
                .iter()
                .position(|p| p.msg.header.seq == c.plan_seq_from);
        }
        if ti.is_none() && c.targets_seq_from != 0 {
            ti = targets
                .iter()
                .position(|t| t.msg.header.seq == c.targets_seq_from);
        }
        if let Some(i) = pi.as_mut() {
            while node.consumed().0 != c.plan_seq && *i < plans.len() {
                node.on_plan(&plans[*i].msg);
                *i += 1;
            }
        }
        if let Some(i) = ti.as_mut() {
            while node.consumed().1 != c.targets_seq && *i < targets.len() {
                node.on_targets(&targets[*i].msg);
                *i += 1;
            }
        }
        if c.hold_joints_seq != 0
            && !node.has_power_on_posture()
            && let Some(j) = joints
                .iter()
                .find(|j| j.msg.header.seq == c.hold_joints_seq)
        {
            node.on_joints(&j.msg);
            fed = None;
        }
        if c.joints_seq != 0 && fed != Some(c.joints_seq) {
            // Samples in log order; a restarted can-io numbers from 1 again.
            ji += joints[ji..]
                .iter()
                .position(|j| j.msg.header.seq == c.joints_seq)
                .ok_or_else(|| {
                    ReplayError::Missing(format!("joint sample {} of the servo", c.joints_seq))
                })?;
            node.on_joints(&joints[ji].msg);
            fed = Some(c.joints_seq);
        }
        let (replayed, _) = node.decide(c.header.tick);
        cmp.check(c, replayed);
    }
    Ok(cmp.report)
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
        Some(text) => WalkingParams::with_overrides_str(text)
            .map_err(|e| ReplayError::Missing(format!("metadata {WALKING_PARAMS_KEY}: {e}"))),
        None => Ok(WalkingParams::paper()),
    }
}

/// Re-runs the node on `log` (its registry entry's replay).
pub fn replay_pattern_gen(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    let walks = read_topic(log, &topics::PLAN_WALK)?;
    let params = walking_params(log)?;
    let estimates = read_topic(log, &topics::STATE_ESTIMATE)?;
    let plans = read_topic(log, &topics::PLAN_PATTERN)?;
    // pattern-gen announces its walk on its first tick and at once when it takes a request (in
    // the tick its plans first name it); a request taken on the first tick replaces a standing
    // walk.
    let walk_at = |tick: u64| {
        walks
            .iter()
            .rev()
            .find(|w| w.msg.header.tick == tick)
            .map(|w| w.msg)
    };
    let announced = |tick: u64, id: u64| {
        walks
            .iter()
            .find(|w| w.msg.header.tick == tick && w.msg.id == id)
            .map(|w| w.msg)
    };
    let first = plans.first().map_or(0, |p| p.msg.header.tick);
    let initial = walk_at(first)
        .or_else(|| walks.first().map(|w| w.msg))
        .map(|m| walk_request(&m))
        .ok_or_else(|| ReplayError::Missing("no walk request (plan/walk) in the log".into()))?;
    let standing = capstep_common::footstep::WalkRequest {
        steps: 0,
        ..initial
    };
    let new_node = |walk_tick: u64| {
        let walk = if walk_tick == 0 { &initial } else { &standing };
        PatternGenNode::with_params(&params, walk).map_err(ReplayError::Pattern)
    };
    let mut cmp = Compare::new("pattern-gen");
    let mut node = new_node(plans.first().map_or(0, |p| p.msg.walk_tick))?;
    let mut ei = 0;
    for p in &plans {
        let p = &p.msg;
        if p.header.seq == 1 && cmp.report.compared > 0 {
            cmp.report.restarts += 1;
            node = new_node(p.walk_tick)?;
        }
        if p.walk_id != node.walk_id() {
            let m = announced(p.header.tick, p.walk_id).ok_or_else(|| {
                ReplayError::Missing(format!(
                    "walk {} not announced at tick {}",
                    p.walk_id, p.header.tick
                ))
            })?;
            // A refusal shows as mismatching plans.
            let _ = node.on_walk_request(&m, p.header.tick);
        }
        if p.estimate_seq != 0 {
            // Estimates come in order: look from the last one used, and from the start only if
            // the estimator restarted (its numbers began again).
            let at = |from: usize| {
                estimates[from..]
                    .iter()
                    .position(|e| e.msg.header.seq == p.estimate_seq)
                    .map(|j| from + j)
            };
            if let Some(j) = at(ei).or_else(|| at(0)) {
                ei = j;
                node.on_estimate(&estimates[ei].msg);
            }
        }
        match node.step_with_budget(p.header.tick, &mut LoggedBudget::of(p)) {
            // The process's own compute time is a measurement, not an output of its inputs.
            Ok(replayed) => cmp.check(
                p,
                capstep_msg::PatternPlan {
                    compute_us: p.compute_us,
                    ..replayed
                },
            ),
            Err(e) => cmp.none(p.header.tick, &e),
        }
    }
    Ok(cmp.report)
}

/// Feeds a node the samples it consumed between two of its outputs, numbered `from..=to` (`from`
/// 0: none), in order, from `msgs[*next..]`. Samples between them that are missing from that
/// range were dropped by a full subscriber and never reached the node.
fn feed_range<T: TopicMessage>(
    msgs: &[capstep_record::Logged<T>],
    next: &mut usize,
    from: u64,
    to: u64,
    mut feed: impl FnMut(&T),
) {
    if from == 0 {
        return;
    }
    let seq = |i: usize| msgs[i].msg.header().seq;
    let Some(start) = (*next..msgs.len()).find(|&i| seq(i) == from) else {
        return;
    };
    for i in start..msgs.len() {
        feed(&msgs[i].msg);
        *next = i + 1;
        if seq(i) == to {
            break;
        }
    }
}

/// Feeds the newest of the samples up to the one numbered `seq` (a node that keeps only the
/// latest sample of a topic).
fn feed_latest<T: TopicMessage>(
    msgs: &[capstep_record::Logged<T>],
    next: &mut usize,
    seq: u64,
    mut feed: impl FnMut(&T),
) {
    if seq == 0 {
        return;
    }
    if let Some(i) = (*next..msgs.len()).find(|&i| msgs[i].msg.header().seq == seq) {
        feed(&msgs[i].msg);
        *next = i + 1;
    }
}

/// Re-runs the node on `log` (its registry entry's replay).
pub fn replay_estimator(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    use capstep_estimator::{EstimatorNode, EstimatorParams};
    let params = EstimatorParams::for_walking(&walking_params(log)?);
    let model = capstep_robot::RobotModel::builtin()?;
    let new_node = || EstimatorNode::new(&model, params).map_err(ReplayError::from);
    let joints = read_topic(log, &topics::SENSORS_JOINTS)?;
    let imu = read_topic(log, &topics::SENSORS_IMU)?;
    let ft = read_topic(log, &topics::SENSORS_FT)?;
    let estimates = read_topic(log, &topics::STATE_ESTIMATE)?;
    let mut cmp = Compare::new("estimator");
    let mut node = new_node()?;
    let mut next = [0usize; 3];
    for e in &estimates {
        let e = &e.msg;
        if e.header.seq == 1 && cmp.report.compared > 0 {
            cmp.report.restarts += 1;
            node = new_node()?;
        }
        feed_range(
            &joints,
            &mut next[0],
            e.joints_from_seq,
            e.joints_seq,
            |m| node.on_joints(m),
        );
        feed_range(&imu, &mut next[1], e.imu_from_seq, e.imu_seq, |m| {
            node.on_imu(m)
        });
        feed_latest(&ft, &mut next[2], e.ft_seq, |m| node.on_ft(m));
        cmp.check(e, node.estimate());
    }
    Ok(cmp.report)
}

/// Re-runs the node on `log` (its registry entry's replay).
pub fn replay_wbik(log: &[u8]) -> Result<ReplayReport, ReplayError> {
    use capstep_wbik::WbikNode;
    let params = walking_params(log)?;
    let model = capstep_robot::RobotModel::builtin()?;
    let new_node = || WbikNode::from_params(&model, &params).map_err(ReplayError::from);
    let plans = read_topic(log, &topics::PLAN_PATTERN)?;
    let ft = read_topic(log, &topics::SENSORS_FT)?;
    let targets = read_topic(log, &topics::IK_JOINTS)?;
    let mut cmp = Compare::new("wbik");
    let mut node = new_node()?;
    let mut next = [0usize; 2];
    for t in &targets {
        let t = &t.msg;
        if t.header.seq == 1 && cmp.report.compared > 0 {
            cmp.report.restarts += 1;
            node = new_node()?;
        }
        feed_range(
            &plans,
            &mut next[0],
            t.plans_from_seq,
            t.plans_received_seq,
            |m| node.on_plan(m),
        );
        feed_latest(&ft, &mut next[1], t.ft_seq, |m| node.on_wrench(m));
        match node.targets(t.header.tick) {
            Ok(replayed) => cmp.check(t, replayed),
            Err(e) => cmp.none(t.header.tick, &e),
        }
    }
    Ok(cmp.report)
}

/// One recorded topic being re-published.
trait Stream {
    /// Bus tick of the next message, if any is left.
    fn next_time(&self) -> Option<u64>;
    /// Publishes the next message as recorded (header included).
    fn publish_next(&mut self) -> Result<(), String>;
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
    fn publish_next(&mut self) -> Result<(), String> {
        let m = self.msgs[self.next].msg;
        self.next += 1;
        self.publisher.publish_as_is(m).map_err(|e| e.to_string())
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
    error: Option<String>,
}

impl topics::TopicVisitor for OpenStreams<'_> {
    fn visit<T: TopicMessage>(&mut self, topic: &topics::Topic<T>) {
        if self.error.is_some() || !self.wanted.iter().any(|w| w == topic.spec.name) {
            return;
        }
        let made = read_topic(self.log, topic)
            .map_err(|e| e.to_string())
            .and_then(|msgs| {
                let publisher = self.bus.publisher(topic).map_err(|e| e.to_string())?;
                Ok(TopicStream {
                    msgs,
                    next: 0,
                    publisher,
                })
            });
        match made {
            Ok(s) => self.streams.push(Box::new(s)),
            Err(e) => self.error = Some(format!("{}: {e}", topic.spec.name)),
        }
    }
}

/// The newest tick a live node has published on one topic: the acknowledgement of a lockstep
/// replay.
pub struct Ack {
    latest: Box<dyn FnMut() -> Result<Option<u64>, String>>,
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
    made: Option<Result<Ack, String>>,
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
                .map_err(|e| e.to_string())
                .map(|mut sub| {
                    let latest = move || -> Result<Option<u64>, String> {
                        let m = sub.latest().map_err(|e| e.to_string())?;
                        Ok(m.map(|m| m.header().tick))
                    };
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
            Some(r) => r.map_err(ReplayError::Missing),
            None => Err(ReplayError::Missing(format!("unknown topic {topic}"))),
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
                return Err(ReplayError::Missing(format!("unknown topic {w}")));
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
            return Err(ReplayError::Missing(e));
        }
        let first_tick = open
            .streams
            .iter()
            .filter_map(|s| s.next_time())
            .min()
            .ok_or_else(|| ReplayError::Missing("none of the topics has a message".into()))?;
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
            self.streams[i]
                .publish_next()
                .map_err(ReplayError::Missing)?;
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
                    s.publish_next().map_err(ReplayError::Missing)?;
                }
            }
            let since = std::time::Instant::now();
            while acked.is_none_or(|a| a < t) {
                if let Some(k) = (ack.latest)().map_err(ReplayError::Missing)? {
                    acked = Some(acked.map_or(k, |a| a.max(k)));
                    continue;
                }
                if since.elapsed() > timeout {
                    return Err(ReplayError::Missing(format!(
                        "lockstep: {} did not reach tick {t} within {timeout:?}",
                        ack.topic
                    )));
                }
                std::thread::sleep(std::time::Duration::from_micros(100));
            }
        }
        Ok(self.streams.iter().map(|s| s.done()).collect())
    }
}

/// Sensor-to-command latency of a recorded run through the chain, for every servo command that
/// follows targets [us]: from the stamp of the joint sample that the command derives from (command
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
/// took: (stamp [ns], tick, sequence number).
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
/// follows targets computed from it [us] (command stamp minus sample stamp; traced through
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
