//! The viz node: every topic of the table, the robot's transforms and the paper's markers
//! ([`capstep_record::scene`]), handed to a [`VizSink`] (a live viewer's server in a process, a
//! vector in tests) with the log's conventions: ROS 2 schemas, CDR, times on the Unix epoch.
//!
//! A viewer needs far less than the stack's rates, and must never slow it: each input keeps only
//! the newest sample of a step (a publisher never waits for it, and what it skips, it counts),
//! each channel is throttled to at most [`VizOptions::max_rate_hz`], the scene is drawn at
//! [`SCENE_PERIOD_TICKS`], and the robot description is sent again every
//! [`DESCRIPTION_PERIOD_TICKS`] so that a viewer connecting late gets it (a live connection keeps
//! no history).
//!
//! The one thing a viewer may send back is a Twist on `/cmd_vel` ([`crate::cmd_vel`]): the
//! newest accepted of a step goes out on `plan/walk` as a velocity command; what is refused is
//! counted in the `/cmd_vel` report and logged.

use capstep_common::footstep::Walk;
use capstep_common::params::WalkingParams;
use capstep_msg::topics::{self, PLAN_WALK, Topic, TopicMessage, TopicVisitor};
use capstep_msg::{CdrWriter, WALK_IDS_VIZ, WalkCommand, next_walk_id, walk_message};
use capstep_node::{Context, EveryTopic, Input, Node, Output, PortReader, Ports, StepError};

use crate::cmd_vel::ClientMessage;
use capstep_record::TimeBase;
use capstep_record::scene::{self, Scene, SceneError};
use serde::Serialize;

/// How often the node steps \[ticks\].
pub const PERIOD_TICKS: u64 = 10;
/// How often it draws the scene \[ticks\]: 50 Hz.
pub const SCENE_PERIOD_TICKS: u64 = 20;
/// How often it sends the robot description again \[ticks\]: every 2 s.
pub const DESCRIPTION_PERIOD_TICKS: u64 = 2000;

/// Where the viz node's messages go.
pub trait VizSink {
    /// Opens the channel `topic` of CDR messages of the ROS 2 type `schema_name`, whose `ros2msg`
    /// definition is `schema`; returns its index (channels are numbered from 0 in opening order).
    ///
    /// # Errors
    /// The sink refused the channel.
    fn open(&mut self, topic: &str, schema_name: &str, schema: &str) -> Result<usize, VizError>;
    /// Sends one message on channel `channel`, at `unix_ns` (nanoseconds since the Unix epoch).
    fn send(&mut self, channel: usize, data: &[u8], unix_ns: u64);
    /// Moves the messages clients published since the last call into `into`; returns how many
    /// were lost before they could be (a full queue). A sink without clients has none.
    fn take_client_messages(&mut self, into: &mut Vec<ClientMessage>) -> u64 {
        let _ = into;
        0
    }
}

capstep_node::ports! {
    /// The viz node's outputs.
    pub struct VizOutputs {
        /// Velocity commands from the viewers' `/cmd_vel`.
        walk: Output<WalkCommand>,
    }
}

/// Why the viz node could not start.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// The sink refused a channel.
    #[error("channel {topic}: {why}")]
    Channel {
        /// The topic.
        topic: String,
        /// What the sink said.
        why: String,
    },
    /// The scene cannot be drawn for the robot model.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// An option out of its range.
    #[error("{key} = {value}: must be in {range}")]
    Option {
        /// The option.
        key: &'static str,
        /// Its value.
        value: f64,
        /// The allowed range.
        range: &'static str,
    },
}

/// The viz node's options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VizOptions {
    /// Highest rate of any one channel \[Hz\].
    pub max_rate_hz: f64,
}

impl Default for VizOptions {
    fn default() -> Self {
        Self { max_rate_hz: 50.0 }
    }
}

/// What the node did with one channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct VizReport {
    /// The channel's topic.
    pub topic: &'static str,
    /// Messages sent.
    pub sent: u64,
    /// Samples that arrived and were not sent: the channel's throttle, or a newer sample of the
    /// same step.
    pub throttled: u64,
    /// Samples lost before they arrived, according to the sequence numbers.
    pub missing: u64,
    /// Messages from clients refused (`/cmd_vel` only).
    pub refused: u64,
}

/// A bus topic's channel.
#[derive(Debug)]
struct TopicChannel {
    channel: usize,
    /// Fewest ticks between two messages.
    interval: u64,
    last: Option<u64>,
    report: VizReport,
}

/// The viz node.
pub struct VizNode<S: VizSink> {
    sink: S,
    base: TimeBase,
    scene: Scene,
    /// One per topic of the table, in table order (the order [`EveryTopic`] visits its ports).
    topics: Vec<TopicChannel>,
    /// The scene's channels: transforms, markers, robot description.
    tf: usize,
    markers: usize,
    description: usize,
    scene_report: [VizReport; 3],
    /// What came from clients: sent on `plan/walk`, superseded in their step, lost, refused.
    cmd_vel: VizReport,
    params: WalkingParams,
    received: Vec<ClientMessage>,
    last_walk_id: u64,
    last_scene: Option<u64>,
    last_description: Option<u64>,
    cdr: CdrWriter,
}

impl<S: VizSink> std::fmt::Debug for VizNode<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VizNode")
            .field("channels", &(self.topics.len() + 3))
            .finish_non_exhaustive()
    }
}

fn report(topic: &'static str) -> VizReport {
    VizReport {
        topic,
        sent: 0,
        throttled: 0,
        missing: 0,
        refused: 0,
    }
}

impl<S: VizSink> VizNode<S> {
    /// A node sending to `sink`, its times on the epoch at `base`: a channel per topic of the
    /// table, then the transforms, the markers and the robot description. The clients' velocity
    /// commands are checked against `params.drive`.
    ///
    /// # Errors
    /// [`VizError`]: an option out of range, a channel the sink refused, the robot model.
    pub fn new(
        mut sink: S,
        base: TimeBase,
        options: VizOptions,
        params: &WalkingParams,
    ) -> Result<Self, VizError> {
        if !(options.max_rate_hz > 0.0 && options.max_rate_hz <= 1000.0) {
            return Err(VizError::Option {
                key: "max_rate_hz",
                value: options.max_rate_hz,
                range: "(0, 1000] Hz",
            });
        }
        struct Open<'a, S: VizSink> {
            sink: &'a mut S,
            max_rate_hz: f64,
            topics: Vec<TopicChannel>,
            err: Option<VizError>,
        }
        impl<S: VizSink> TopicVisitor for Open<'_, S> {
            fn visit<T: TopicMessage>(&mut self, topic: &Topic<T>) {
                let name = topic.spec.name;
                match self.sink.open(name, T::ROS_NAME, &T::schema()) {
                    Ok(channel) => {
                        let hz = self.max_rate_hz.min(topic.spec.rate_hz.max(1e-3));
                        self.topics.push(TopicChannel {
                            channel,
                            // At least one tick: the highest rate is the bus's.
                            interval: ((1000.0 / hz).ceil() as u64).max(1),
                            last: None,
                            report: report(name),
                        });
                    }
                    Err(e) => self.err = self.err.take().or(Some(e)),
                }
            }
        }
        let mut open = Open {
            sink: &mut sink,
            max_rate_hz: options.max_rate_hz,
            topics: Vec::new(),
            err: None,
        };
        topics::visit_all(&mut open);
        if let Some(e) = open.err {
            return Err(e);
        }
        let topics = open.topics;
        let tf = sink.open(scene::TF_TOPIC, scene::TF_SCHEMA_NAME, &scene::tf_schema())?;
        let markers = sink.open(
            scene::MARKERS_TOPIC,
            scene::MARKERS_SCHEMA_NAME,
            &scene::markers_schema(),
        )?;
        let description = sink.open(
            scene::ROBOT_DESCRIPTION_TOPIC,
            scene::ROBOT_DESCRIPTION_SCHEMA_NAME,
            scene::ROBOT_DESCRIPTION_SCHEMA,
        )?;
        Ok(Self {
            sink,
            base,
            scene: Scene::builtin()?,
            topics,
            tf,
            markers,
            description,
            scene_report: [
                report(scene::TF_TOPIC),
                report(scene::MARKERS_TOPIC),
                report(scene::ROBOT_DESCRIPTION_TOPIC),
            ],
            last_scene: None,
            last_description: None,
            cdr: CdrWriter::new(),
            cmd_vel: report(crate::cmd_vel::CMD_VEL_TOPIC),
            params: *params,
            received: Vec::new(),
            last_walk_id: 0,
        })
    }

    /// Per channel: the bus topics in table order, then the scene's, then what came from
    /// clients on `/cmd_vel`.
    pub fn report(&self) -> Vec<VizReport> {
        let mut out: Vec<VizReport> = self.topics.iter().map(|t| t.report).collect();
        out.extend(self.scene_report);
        out.push(self.cmd_vel);
        out
    }

    /// Takes the clients' messages: the newest velocity command among them goes out on
    /// `plan/walk`, under a new number so that pattern-gen holds it (each message of the Teleop
    /// panel renews the command; when the panel falls silent, `drive.command_timeout_s` stops
    /// the robot).
    fn take_from_clients(&mut self, tick: u64, out: &mut VizOutputs) {
        self.received.clear();
        self.cmd_vel.missing += self.sink.take_client_messages(&mut self.received);
        let mut newest = None;
        for m in &self.received {
            match crate::cmd_vel::velocity_command(m, &self.params) {
                Ok(c) => {
                    if newest.replace(c).is_some() {
                        self.cmd_vel.throttled += 1;
                    }
                }
                Err(e) => {
                    self.cmd_vel.refused += 1;
                    if self.cmd_vel.refused.is_power_of_two() {
                        tracing::warn!(tick, refused = self.cmd_vel.refused, "viz: refused {e}");
                    }
                }
            }
        }
        if let Some(c) = newest {
            self.last_walk_id = next_walk_id(WALK_IDS_VIZ, tick, self.last_walk_id);
            out.walk
                .push(walk_message(self.last_walk_id, &Walk::Velocity(c)));
            self.cmd_vel.sent += 1;
        }
    }

    /// The sink.
    pub fn sink(&self) -> &S {
        &self.sink
    }

    /// Sends each topic's newest sample if its throttle allows.
    fn forward(&mut self, inputs: &EveryTopic, tick: u64) {
        struct Forward<'a, S: VizSink> {
            sink: &'a mut S,
            topics: &'a mut [TopicChannel],
            cdr: &'a mut CdrWriter,
            base: TimeBase,
            tick: u64,
            next: usize,
        }
        impl<S: VizSink> PortReader for Forward<'_, S> {
            fn input<T: TopicMessage>(&mut self, port: &Input<T>) {
                let Some(t) = self.topics.get_mut(self.next) else {
                    return;
                };
                self.next += 1;
                let stats = port.stats();
                t.report.missing = stats.missing;
                if let Some(m) = port.latest()
                    && t.last.is_none_or(|l| self.tick >= l + t.interval)
                {
                    t.last = Some(self.tick);
                    m.encode(self.cdr);
                    let at = self.base.unix(m.header().stamp_ns);
                    self.sink.send(t.channel, self.cdr.bytes(), at);
                    t.report.sent += 1;
                }
                t.report.throttled = stats.accepted.saturating_sub(t.report.sent);
            }
        }
        inputs.read(&mut Forward {
            sink: &mut self.sink,
            topics: &mut self.topics,
            cdr: &mut self.cdr,
            base: self.base,
            tick,
            next: 0,
        });
    }
}

impl<S: VizSink> Node for VizNode<S> {
    type Inputs = EveryTopic;
    type Outputs = VizOutputs;

    fn name(&self) -> &'static str {
        "viz"
    }

    fn ports(&self) -> (EveryTopic, VizOutputs) {
        (
            EveryTopic::newest(),
            VizOutputs {
                walk: Output::new(&PLAN_WALK),
            },
        )
    }

    fn period_ticks(&self) -> u64 {
        PERIOD_TICKS
    }

    fn step(
        &mut self,
        ctx: &Context<'_>,
        inputs: &EveryTopic,
        out: &mut VizOutputs,
    ) -> Result<(), StepError> {
        self.take_from_clients(ctx.tick, out);
        // One reading of the clock: the markers' stamps and every message's time agree.
        let now_ns = ctx.clock.now_ns();
        let now = self.base.unix(now_ns);
        if self
            .last_description
            .is_none_or(|t| ctx.tick >= t + DESCRIPTION_PERIOD_TICKS)
        {
            self.last_description = Some(ctx.tick);
            self.sink
                .send(self.description, &scene::robot_description(), now);
            self.scene_report[2].sent += 1;
        }
        self.forward(inputs, ctx.tick);
        self.scene.offer(
            inputs.SENSORS_JOINTS.latest(),
            inputs.STATE_ESTIMATE.latest(),
            inputs.PLAN_PATTERN.latest(),
            inputs.SIM_TRUTH.latest(),
        );
        if self
            .last_scene
            .is_some_and(|t| ctx.tick < t + SCENE_PERIOD_TICKS)
        {
            return Ok(());
        }
        self.last_scene = Some(ctx.tick);
        if let Some(tf) = self.scene.transforms(self.base) {
            self.sink.send(self.tf, tf, now);
            self.scene_report[0].sent += 1;
        }
        let markers = self.scene.markers(now_ns, self.base);
        self.sink.send(self.markers, markers, now);
        self.scene_report[1].sent += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstep_msg::Imu;
    use capstep_node::lockstep::Lockstep;

    /// Every message, by channel.
    #[derive(Debug, Default)]
    struct Collect {
        topics: Vec<String>,
        sent: Vec<(usize, Vec<u8>, u64)>,
        from_clients: Vec<ClientMessage>,
        lost: u64,
    }

    impl VizSink for Collect {
        fn open(&mut self, topic: &str, _: &str, _: &str) -> Result<usize, VizError> {
            self.topics.push(topic.to_string());
            Ok(self.topics.len() - 1)
        }
        fn send(&mut self, channel: usize, data: &[u8], unix_ns: u64) {
            self.sent.push((channel, data.to_vec(), unix_ns));
        }
        fn take_client_messages(&mut self, into: &mut Vec<ClientMessage>) -> u64 {
            into.append(&mut self.from_clients);
            std::mem::take(&mut self.lost)
        }
    }

    /// A node sending to a [`Collect`], with the default walking parameters.
    fn node(options: VizOptions) -> VizNode<Collect> {
        VizNode::new(
            Collect::default(),
            TimeBase::LOCKSTEP,
            options,
            &WalkingParams::paper(),
        )
        .expect("viz")
    }

    fn twist(vx: f64, yaw_rate: f64) -> ClientMessage {
        ClientMessage {
            topic: crate::cmd_vel::CMD_VEL_TOPIC.into(),
            encoding: "json".into(),
            schema_name: crate::cmd_vel::TWIST_SCHEMAS[0].into(),
            payload: format!(
                r#"{{"linear":{{"x":{vx},"y":0,"z":0}},"angular":{{"x":0,"y":0,"z":{yaw_rate}}}}}"#
            )
            .into_bytes(),
        }
    }

    #[test]
    fn the_newest_twist_of_a_step_goes_out_as_a_velocity_command_and_the_rest_is_counted() {
        let mut ls = Lockstep::new(false);
        let viz = ls.add(node(VizOptions::default())).expect("add");
        let mut walk = ls.subscriber(&topics::PLAN_WALK, None).expect("walk");
        let mut sent = Vec::new();
        for (tick, msgs, lost) in [
            (0u64, vec![twist(0.1, 0.0), twist(0.2, 0.05)], 0u64),
            (10, vec![twist(5.0, 0.0), twist(0.1, 0.0)], 3),
            (
                20,
                vec![ClientMessage {
                    topic: "plan/walk".into(),
                    ..twist(0.1, 0.0)
                }],
                0,
            ),
            (30, vec![twist(0.0, 0.0)], 0),
        ] {
            let sink = &mut ls.node_mut(&viz).sink;
            sink.from_clients = msgs;
            sink.lost = lost;
            ls.step(tick);
            while let Some(m) = ls.receive(&mut walk, tick) {
                sent.push(m);
            }
        }
        let commands: Vec<_> = sent
            .iter()
            .map(|m| capstep_msg::walk_request(m).expect("walk"))
            .collect();
        let v = |vx_mps, yaw_rate_rps| {
            Walk::Velocity(capstep_common::footstep::VelocityCommand {
                vx_mps,
                vy_mps: 0.0,
                yaw_rate_rps,
            })
        };
        assert_eq!(commands, [v(0.2, 0.05), v(0.1, 0.0), v(0.0, 0.0)]);
        // Each under a number of its own, from viz's range.
        assert!(sent.windows(2).all(|w| w[0].id < w[1].id), "{sent:?}");
        assert!(sent.iter().all(|m| m.id >= WALK_IDS_VIZ));
        let r = ls.node(&viz).report();
        let c = r
            .iter()
            .find(|r| r.topic == crate::cmd_vel::CMD_VEL_TOPIC)
            .expect("cmd_vel report");
        assert_eq!((c.sent, c.throttled, c.missing, c.refused), (3, 1, 3, 2));
    }

    #[test]
    fn a_topic_is_throttled_to_the_highest_rate_and_keeps_its_newest_sample() {
        let mut ls = Lockstep::new(false);
        let viz = ls.add(node(VizOptions { max_rate_hz: 25.0 })).expect("add");
        let imu = ls.publisher(&topics::SENSORS_IMU).expect("publisher");
        for tick in 0..=400u64 {
            let m = Imu {
                gyro: [tick as f64, 0.0, 0.0],
                ..Imu::default()
            };
            ls.publish(&imu, tick, m);
            ls.step(tick);
        }
        let node = ls.node(&viz);
        let sink = node.sink();
        let channel = sink
            .topics
            .iter()
            .position(|t| t == topics::SENSORS_IMU.spec.name)
            .expect("imu channel");
        let sent: Vec<Imu> = sink
            .sent
            .iter()
            .filter(|(c, ..)| *c == channel)
            .map(|(_, d, _)| <Imu as capstep_msg::Ros2Message>::decode(d).expect("decode"))
            .collect();
        // 25 Hz over 0.4 s: at ticks 0, 40, ..., 400; each the newest of its step.
        assert_eq!(sent.len(), 11);
        for (k, m) in sent.iter().enumerate() {
            assert_eq!(m.gyro[0], (40 * k) as f64, "{k}");
        }
        let r = node.report();
        let imu_report = r.iter().find(|r| r.topic == "sensors/imu").expect("report");
        assert_eq!(imu_report.sent, 11);
        // Each step after the first brings 10 samples, of which the port's buffer holds the
        // newest: what it drops is counted missing, what it holds and is not sent, throttled.
        let dropped = 40 * (10 - topics::SENSORS_IMU.spec.buffer.min(10) as u64);
        assert_eq!(imu_report.missing, dropped, "{imu_report:?}");
        assert_eq!(imu_report.throttled, 401 - 11 - dropped, "{imu_report:?}");
        // The description once at start (it repeats every 2 s), the scene at 50 Hz: without an
        // estimate no transforms, but markers (empty).
        let tf = r.iter().find(|r| r.topic == scene::TF_TOPIC).expect("tf");
        assert_eq!(tf.sent, 0);
        let markers = r
            .iter()
            .find(|r| r.topic == scene::MARKERS_TOPIC)
            .expect("markers");
        assert_eq!(markers.sent, 21);
        let d = r
            .iter()
            .find(|r| r.topic == scene::ROBOT_DESCRIPTION_TOPIC)
            .expect("description");
        assert_eq!(d.sent, 1);
    }

    #[test]
    fn a_rate_out_of_range_is_refused_naming_it() {
        for bad in [0.0, -1.0, f64::NAN, 2000.0] {
            let e = VizNode::new(
                Collect::default(),
                TimeBase::LOCKSTEP,
                VizOptions { max_rate_hz: bad },
                &WalkingParams::paper(),
            )
            .expect_err("refused");
            assert!(e.to_string().contains("max_rate_hz"), "{e}");
        }
    }
}
