//! The recorder node: every topic of the table (nothing per topic written here) mirrored to an
//! MCAP log, which the driver hands it as its output device (a file in a process, any writer in
//! lockstep).
//!
//! Beside the topics, for viewers, it writes the robot's transforms and the paper's quantities as
//! markers at 100 Hz ([`capstep_record::scene`]), from the newest samples it has.
//!
//! It never slows a publisher: its inputs buffer as much as each topic's recorder buffer
//! ([`capstep_node::Input::recording`]) and lose their own oldest samples when it falls behind,
//! and the sequence numbers tell how many ([`TopicReport::missing`]).

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use capstep_msg::topics::{self, Topic, TopicMessage, TopicVisitor};
use capstep_node::{Context, EveryTopic, Input, Node, PortReader, Ports, ReceiveStats, StepError};
use capstep_record::scene::{self, Scene};
use capstep_record::{Channel, LogWorker, McapLog, RecordError, TimeBase};
use serde::Serialize;

/// What was recorded of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TopicReport {
    /// Topic.
    pub topic: &'static str,
    /// Samples written.
    pub recorded: u64,
    /// Samples lost according to the sequence numbers.
    pub missing: u64,
    /// Samples refused as non-finite, out of range or stale.
    pub rejected: u64,
}

/// How often the recorder writes what arrived \[ticks\].
pub const PERIOD_TICKS: u64 = 5;
/// How often it closes an MCAP chunk \[ticks\]: about the most a `kill -9` can lose.
pub const CHUNK_TICKS: u64 = 500;

/// Where the recorder's messages go: the log itself, or its writing thread ([`LogWorker`]).
enum Sink<W: Write + Seek + Send + 'static> {
    Inline(Box<McapLog<W>>),
    Worker(LogWorker<W>),
}

impl<W: Write + Seek + Send + 'static> Sink<W> {
    fn time_base(&self) -> TimeBase {
        match self {
            Sink::Inline(l) => l.time_base(),
            Sink::Worker(w) => w.time_base(),
        }
    }

    fn write<T: TopicMessage>(
        &mut self,
        ch: Channel,
        m: &T,
        at_ns: u64,
    ) -> Result<(), RecordError> {
        match self {
            Sink::Inline(l) => l.write(ch, m, at_ns),
            Sink::Worker(w) => {
                w.write(ch, m, at_ns);
                Ok(())
            }
        }
    }

    fn write_raw(&mut self, ch: Channel, data: &[u8], at_ns: u64) -> Result<(), RecordError> {
        match self {
            Sink::Inline(l) => l.write_raw(ch, data, at_ns, at_ns),
            Sink::Worker(w) => {
                w.write_raw(ch, data, at_ns, at_ns);
                Ok(())
            }
        }
    }

    /// The end of a step: a worker gets the messages of every few steps
    /// ([`capstep_record::STEPS_PER_BATCH`]).
    fn end_step(&mut self) -> Result<(), RecordError> {
        match self {
            Sink::Inline(_) => Ok(()),
            Sink::Worker(w) => w.end_step(),
        }
    }

    fn flush_chunk(&mut self) -> Result<(), RecordError> {
        match self {
            Sink::Inline(l) => l.flush_chunk(),
            Sink::Worker(w) => w.flush_chunk(),
        }
    }

    fn finish(self) -> Result<W, RecordError> {
        match self {
            Sink::Inline(l) => l.finish(),
            Sink::Worker(w) => w.finish(),
        }
    }
}

/// The viewer's scene and its channels.
struct Viewer {
    scene: Scene,
    tf: Channel,
    markers: Channel,
    /// The tick of the last scene written.
    last: Option<u64>,
}

impl Viewer {
    fn new<W: Write + Seek>(log: &mut McapLog<W>) -> Result<Self, RecordError> {
        Ok(Self {
            scene: Scene::builtin()?,
            tf: log.add_raw_channel(scene::TF_TOPIC, scene::TF_SCHEMA_NAME, &scene::tf_schema())?,
            markers: log.add_raw_channel(
                scene::MARKERS_TOPIC,
                scene::MARKERS_SCHEMA_NAME,
                &scene::markers_schema(),
            )?,
            last: None,
        })
    }

    /// Offers the scene this step's samples; every [`scene::SCENE_PERIOD_TICKS`], writes the
    /// transforms and the markers at `at_ns`.
    fn update<W: Write + Seek + Send + 'static>(
        &mut self,
        log: &mut Sink<W>,
        inputs: &EveryTopic,
        tick: u64,
        at_ns: u64,
    ) -> Result<(), RecordError> {
        self.scene.offer(
            inputs.SENSORS_JOINTS.latest(),
            inputs.STATE_ESTIMATE.latest(),
            inputs.PLAN_PATTERN.latest(),
            inputs.SIM_TRUTH.latest(),
        );
        if self
            .last
            .is_some_and(|t| tick < t + scene::SCENE_PERIOD_TICKS)
        {
            return Ok(());
        }
        self.last = Some(tick);
        let base = log.time_base();
        if let Some(tf) = self.scene.transforms(base) {
            log.write_raw(self.tf, tf, at_ns)?;
        }
        let markers = self.scene.markers(at_ns, base);
        log.write_raw(self.markers, markers, at_ns)
    }
}

/// The recorder.
pub struct RecorderNode<W: Write + Seek + Send + 'static> {
    log: Option<Sink<W>>,
    viewer: Viewer,
    /// Each topic's channel, in table order (the order [`EveryTopic`] visits its ports).
    channels: Vec<Channel>,
    report: Vec<TopicReport>,
    last_chunk: Option<u64>,
    /// The clock at the last step \[ns\].
    last_ns: u64,
    /// The first failure to write: the log is given up (what is in it stays readable up to the
    /// last closed chunk).
    failed: Option<RecordError>,
    /// What closing the log gave: the writer, or why it failed.
    closed: Option<Result<W, RecordError>>,
}

impl<W: Write + Seek + Send + 'static> std::fmt::Debug for RecorderNode<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecorderNode")
            .field("topics", &self.channels.len())
            .finish_non_exhaustive()
    }
}

impl<W: Write + Seek + Send + 'static> RecorderNode<W> {
    /// Starts the log on `out` with `metadata`, its times on the epoch at `base`, a channel per
    /// topic of the table.
    ///
    /// # Errors
    /// The log cannot be written.
    pub fn new(
        out: W,
        metadata: &BTreeMap<String, String>,
        base: TimeBase,
    ) -> Result<Self, RecordError> {
        struct AddChannels<'a, W: Write + Seek> {
            log: &'a mut McapLog<W>,
            channels: Vec<Channel>,
            err: Option<RecordError>,
        }
        impl<W: Write + Seek> TopicVisitor for AddChannels<'_, W> {
            fn visit<T: TopicMessage>(&mut self, topic: &Topic<T>) {
                match self.log.add_topic(topic) {
                    Ok(c) => self.channels.push(c),
                    Err(e) => self.err = self.err.take().or(Some(e)),
                }
            }
        }
        let mut log = McapLog::create(out, metadata, base)?;
        let mut add = AddChannels {
            log: &mut log,
            channels: Vec::new(),
            err: None,
        };
        topics::visit_all(&mut add);
        if let Some(e) = add.err {
            return Err(e);
        }
        let channels = add.channels;
        let viewer = Viewer::new(&mut log)?;
        Ok(Self {
            log: Some(Sink::Inline(Box::new(log))),
            viewer,
            channels,
            report: Vec::new(),
            last_chunk: None,
            last_ns: 0,
            failed: None,
            closed: None,
        })
    }

    /// The recorder writing its log from a thread of its own ([`LogWorker`]): for a lockstep
    /// run, where the recorder steps in the loop's thread; the log is the same byte for byte. In
    /// a process group the recorder is a process of its own and writes in its own thread.
    pub fn on_worker(mut self) -> Self {
        if let Some(Sink::Inline(log)) = self.log.take() {
            self.log = Some(Sink::Worker(LogWorker::spawn(*log)));
        }
        self
    }

    /// Per-topic counts, as of the last step.
    pub fn report(&self) -> &[TopicReport] {
        &self.report
    }

    /// After deactivation: the writer with the finished log, or why it could not be finished.
    pub fn take_closed(&mut self) -> Option<Result<W, RecordError>> {
        self.closed.take()
    }

    /// Writes what the inputs hold, logged at `at_ns`, and refreshes the report.
    fn write(&mut self, inputs: &EveryTopic, at_ns: u64) -> Result<(), RecordError> {
        struct Write<'a, W: std::io::Write + Seek + Send + 'static> {
            log: &'a mut Sink<W>,
            channels: &'a [Channel],
            report: &'a mut Vec<TopicReport>,
            at_ns: u64,
            next: usize,
            err: Option<RecordError>,
        }
        impl<W: std::io::Write + Seek + Send + 'static> PortReader for Write<'_, W> {
            fn input<T: TopicMessage>(&mut self, port: &Input<T>) {
                let ch = self.channels[self.next];
                self.next += 1;
                for m in port.samples() {
                    if let Err(e) = self.log.write(ch, m, self.at_ns) {
                        self.err = self.err.take().or(Some(e));
                    }
                }
                let ReceiveStats {
                    accepted,
                    rejected_non_finite,
                    rejected_out_of_range,
                    missing,
                    rejected_stale,
                } = port.stats();
                self.report.push(TopicReport {
                    topic: port.topic.spec.name,
                    recorded: accepted,
                    missing,
                    rejected: rejected_non_finite + rejected_out_of_range + rejected_stale,
                });
            }
        }
        let Some(log) = self.log.as_mut() else {
            return Ok(());
        };
        self.report.clear();
        let mut w = Write {
            log,
            channels: &self.channels,
            report: &mut self.report,
            at_ns,
            next: 0,
            err: None,
        };
        inputs.read(&mut w);
        w.err.map_or(Ok(()), Err)
    }
}

impl<W: Write + Seek + Send + 'static> Node for RecorderNode<W> {
    type Inputs = EveryTopic;
    type Outputs = ();

    fn name(&self) -> &'static str {
        "recorder"
    }

    fn ports(&self) -> (EveryTopic, ()) {
        (EveryTopic::recording(), ())
    }

    fn period_ticks(&self) -> u64 {
        PERIOD_TICKS
    }

    fn step(
        &mut self,
        ctx: &Context<'_>,
        inputs: &EveryTopic,
        _: &mut (),
    ) -> Result<(), StepError> {
        let now = ctx.clock.now_ns();
        self.last_ns = now;
        let mut written = self.write(inputs, now);
        if let (Ok(()), Some(log)) = (&written, self.log.as_mut()) {
            written = self.viewer.update(log, inputs, ctx.tick, now);
        }
        if let (Ok(()), Some(log)) = (&written, self.log.as_mut()) {
            written = log.end_step();
        }
        let chunk = *self.last_chunk.get_or_insert(ctx.tick);
        if written.is_ok() && ctx.tick >= chunk + CHUNK_TICKS {
            self.last_chunk = Some(ctx.tick);
            if let Some(log) = self.log.as_mut() {
                written = log.flush_chunk();
            }
        }
        match written {
            Ok(()) => Ok(()),
            Err(e) => {
                let why = format!("the log is given up: {e}");
                self.log = None;
                self.failed = Some(e);
                Err(why.into())
            }
        }
    }

    fn deactivate(&mut self, last: &EveryTopic) {
        // Logged at the last step's time: when they arrived since is not known.
        let written = self.write(last, self.last_ns);
        if let Some(e) = self.failed.take() {
            self.closed = Some(Err(e));
            return;
        }
        self.closed = self.log.take().map(|log| {
            written?;
            let mut w = log.finish()?;
            w.flush().map_err(RecordError::from)?;
            Ok(w)
        });
    }
}
