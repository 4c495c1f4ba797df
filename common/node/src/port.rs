//! A node's ports: each input and output is a topic of the one topic table
//! ([`capstep_msg::topics`]), declared by the node as a field of its port structs (see
//! [`crate::ports!`]). Drivers visit the ports generically ([`Ports`], [`PortVisitor`]) to
//! connect them to their transport.

use capstep_msg::topics::{Topic, TopicMessage};

use capstep_msg::MAX_RUNS;

use crate::gate::{Gate, ReceiveStats};

/// How a node reads an input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Read {
    /// Every sample that arrived since the node's last step, oldest first (up to the topic's
    /// buffer; older ones were dropped and are counted as missing).
    All,
    /// Only the newest of them.
    Latest,
}

/// An input port: the samples of one topic that the driver delivered for this step, each through
/// the port's [`Gate`].
#[derive(Debug)]
pub struct Input<T: TopicMessage> {
    /// The topic.
    pub topic: &'static Topic<T>,
    /// Whether an arriving sample should wake the node (with the tick deadline as the fallback).
    pub trigger: bool,
    /// Every sample or only the newest.
    pub read: Read,
    /// Samples the transport buffers for the port between two steps.
    pub buffer: usize,
    gate: Gate,
    samples: Vec<T>,
    offered: Offered,
    /// The last sample offered in this step: (tick, seq, publisher).
    previous: Option<(u64, u64, Option<[u8; 32]>)>,
}

/// A run of the samples an input was offered in one step: consecutive in the order offered, and
/// numbered one after the other by one publisher.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Run {
    /// How many.
    pub count: u32,
    /// The first one's (tick, seq).
    pub first: (u64, u64),
    /// The last one's tick.
    pub last_tick: u64,
}

impl Run {
    /// The last one's (tick, seq): its sequence number follows the first's by `count - 1`.
    pub fn last(&self) -> (u64, u64) {
        (
            self.last_tick,
            self.first.1 + u64::from(self.count.saturating_sub(1)),
        )
    }
}

/// The samples an input was offered for one step, named in runs ([`Run`]): what a replay needs
/// to offer it the same ones. However many samples its queue dropped between two reads of the
/// step, the ones offered form one run before the drop and one after; a publisher that
/// restarted, or two taking turns, start new runs. At most [`MAX_RUNS`] runs are named, and
/// those beyond are counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Offered {
    /// How many.
    pub count: u32,
    runs: [Run; MAX_RUNS],
    len: usize,
    /// Runs beyond [`MAX_RUNS`], not named.
    pub lost: u32,
    /// Whether the latest run is one of the lost.
    in_lost: bool,
}

impl Offered {
    /// The named runs, in the order offered.
    pub fn runs(&self) -> &[Run] {
        &self.runs[..self.len]
    }

    /// `count` samples in `runs` (as a step's record names them); runs beyond [`MAX_RUNS`] are
    /// counted as lost.
    pub fn of_runs(count: u32, runs: &[Run]) -> Self {
        let mut o = Self {
            count,
            ..Self::default()
        };
        for r in runs {
            if o.len < MAX_RUNS {
                o.runs[o.len] = *r;
                o.len += 1;
            } else {
                o.lost += 1;
            }
        }
        o
    }

    /// Counts the sample `id` (tick, seq), which `continues` the latest run or begins a new one.
    fn add(&mut self, id: (u64, u64), continues: bool) {
        self.count += 1;
        if continues && (self.in_lost || self.len > 0) {
            if !self.in_lost {
                let r = &mut self.runs[self.len - 1];
                r.count += 1;
                r.last_tick = id.0;
            }
        } else if self.len < MAX_RUNS {
            self.runs[self.len] = Run {
                count: 1,
                first: id,
                last_tick: id.0,
            };
            self.len += 1;
            self.in_lost = false;
        } else {
            self.lost += 1;
            self.in_lost = true;
        }
    }
}

impl<T: TopicMessage> Input<T> {
    /// A port on `topic` that reads every sample, with no freshness limit and no trigger.
    pub fn new(topic: &'static Topic<T>) -> Self {
        Self {
            topic,
            trigger: false,
            read: Read::All,
            buffer: topic.spec.buffer,
            gate: Gate::default(),
            samples: Vec::with_capacity(topic.spec.buffer),
            offered: Offered::default(),
            previous: None,
        }
    }

    /// Refuses (and counts) samples more than `ticks` older than the step's tick: a value that
    /// old must not be acted on.
    pub fn max_age(mut self, ticks: u64) -> Self {
        self.gate.max_age_ticks = Some(ticks);
        self
    }

    /// Keeps only the newest sample of each step.
    pub fn latest_only(mut self) -> Self {
        self.read = Read::Latest;
        self
    }

    /// Buffers as many samples as the topic's recorder buffer (a node that must lose nothing
    /// though it steps rarely, such as the recorder).
    pub fn recording(mut self) -> Self {
        self.buffer = self.topic.spec.recorder_buffer;
        self
    }

    /// An arrival wakes the node.
    pub fn trigger(mut self) -> Self {
        self.trigger = true;
        self
    }

    /// The samples delivered for this step, oldest first.
    pub fn samples(&self) -> &[T] {
        &self.samples
    }

    /// The newest sample delivered for this step.
    pub fn latest(&self) -> Option<&T> {
        self.samples.last()
    }

    /// What the port's gate saw so far.
    pub fn stats(&self) -> ReceiveStats {
        self.gate.stats()
    }

    /// The freshness limit \[ticks\].
    pub fn max_age_ticks(&self) -> Option<u64> {
        self.gate.max_age_ticks
    }

    /// Driver side: offers a received sample for the step at `now_tick`; it is kept if the gate
    /// admits it.
    pub fn offer(&mut self, msg: T, now_tick: u64) {
        let h = msg.header();
        let id = (h.tick, h.seq);
        let publisher = msg.publisher_name().copied();
        let continues = self.previous.is_some_and(|(tick, seq, p)| {
            h.seq == seq.wrapping_add(1) && h.tick >= tick && p == publisher
        });
        self.offered.add(id, continues);
        self.previous = Some((h.tick, h.seq, publisher));
        if !self.gate.admit(&msg, now_tick) {
            return;
        }
        if self.read == Read::Latest {
            self.samples.clear();
        }
        self.samples.push(msg);
    }

    /// What was offered for this step so far.
    pub fn offered(&self) -> &Offered {
        &self.offered
    }

    /// Driver side: forgets the step's samples.
    pub fn clear(&mut self) {
        self.samples.clear();
        self.offered = Offered::default();
        self.previous = None;
    }
}

/// An output port: what the node publishes in a step, stamped and numbered by the driver.
#[derive(Debug)]
pub struct Output<T: TopicMessage> {
    /// The topic.
    pub topic: &'static Topic<T>,
    items: Vec<(Option<u64>, T)>,
}

impl<T: TopicMessage> Output<T> {
    /// A port on `topic`.
    pub fn new(topic: &'static Topic<T>) -> Self {
        Self {
            topic,
            items: Vec::with_capacity(topic.spec.buffer),
        }
    }

    /// Publishes `msg` for the step's tick.
    pub fn push(&mut self, msg: T) {
        self.items.push((None, msg));
    }

    /// Publishes `msg` for bus tick `tick` (a sample that belongs to an earlier tick than the
    /// step's, such as the sensor answers to the previous sync).
    pub fn push_for_tick(&mut self, tick: u64, msg: T) {
        self.items.push((Some(tick), msg));
    }

    /// What was pushed so far in this step (a replay's recorded outputs, before the step).
    pub fn pending(&self) -> impl Iterator<Item = &T> {
        self.items.iter().map(|(_, m)| m)
    }

    /// Driver side: the step's samples with the tick each belongs to, in push order.
    pub fn drain(&mut self, step_tick: u64) -> impl Iterator<Item = (u64, T)> + '_ {
        self.items
            .drain(..)
            .map(move |(t, m)| (t.unwrap_or(step_tick), m))
    }
}

/// Code a driver runs for each port of a node, with the port's payload type. A set visits its
/// ports in the same order every time, so a driver can number them by counting.
pub trait PortVisitor {
    /// An input port.
    fn input<T: TopicMessage>(&mut self, port: &mut Input<T>) {
        let _ = port;
    }
    /// An output port.
    fn output<T: TopicMessage>(&mut self, port: &mut Output<T>) {
        let _ = port;
    }
}

/// Code that reads each port of a set without changing it (a node that handles every port
/// alike, such as the recorder).
pub trait PortReader {
    /// An input port.
    fn input<T: TopicMessage>(&mut self, port: &Input<T>) {
        let _ = port;
    }
    /// An output port.
    fn output<T: TopicMessage>(&mut self, port: &Output<T>) {
        let _ = port;
    }
}

/// One port of either kind.
pub trait Port {
    /// Calls the visitor's method for this port's kind.
    fn accept<V: PortVisitor>(&mut self, v: &mut V);
    /// Calls the reader's method for this port's kind.
    fn show<V: PortReader>(&self, v: &mut V);
}

impl<T: TopicMessage> Port for Input<T> {
    fn accept<V: PortVisitor>(&mut self, v: &mut V) {
        v.input(self);
    }
    fn show<V: PortReader>(&self, v: &mut V) {
        v.input(self);
    }
}

impl<T: TopicMessage> Port for Output<T> {
    fn accept<V: PortVisitor>(&mut self, v: &mut V) {
        v.output(self);
    }
    fn show<V: PortReader>(&self, v: &mut V) {
        v.output(self);
    }
}

/// A set of ports (a node's inputs, or its outputs); a set may hold other sets (a node that wraps
/// another).
pub trait Ports {
    /// Calls `v` for every port, always in the same order.
    fn visit<V: PortVisitor>(&mut self, v: &mut V);
    /// Calls `v` for every port to read it, in the same order as [`Ports::visit`].
    fn read<V: PortReader>(&self, v: &mut V);
}

impl Ports for () {
    fn visit<V: PortVisitor>(&mut self, _: &mut V) {}
    fn read<V: PortReader>(&self, _: &mut V) {}
}

/// Declares a struct of ports and its [`Ports`] implementation:
///
/// ```
/// use capstep_msg::{FootWrench, JointState, StateEstimate};
/// capstep_node::ports! {
///     /// The inputs.
///     pub struct In {
///         /// Joint samples.
///         joints: Input<JointState>,
///         /// F/T samples.
///         ft: Input<FootWrench>,
///     }
/// }
/// capstep_node::ports! {
///     /// The outputs.
///     pub struct Out {
///         /// The estimate.
///         estimate: Output<StateEstimate>,
///     }
/// }
/// ```
#[macro_export]
macro_rules! ports {
    (
        $(#[$m:meta])* $vis:vis struct $name:ident {
            $( $(#[$fm:meta])* $field:ident : $kind:ident < $ty:ty > ),* $(,)?
        }
    ) => {
        $(#[$m])*
        #[derive(Debug)]
        $vis struct $name {
            $( $(#[$fm])* pub $field: $crate::$kind<$ty>, )*
        }
        impl $crate::Ports for $name {
            fn visit<V: $crate::PortVisitor>(&mut self, v: &mut V) {
                $( $crate::Port::accept(&mut self.$field, v); )*
            }
            fn read<V: $crate::PortReader>(&self, v: &mut V) {
                $( $crate::Port::show(&self.$field, v); )*
            }
        }
    };
}

/// Every port of a set, listed (topic name, whether an input, freshness limit, trigger), for the
/// registry's description of a node.
pub fn describe(ports: &mut impl Ports) -> Vec<PortInfo> {
    struct D(Vec<PortInfo>);
    impl PortVisitor for D {
        fn input<T: TopicMessage>(&mut self, p: &mut Input<T>) {
            self.0.push(PortInfo {
                topic: p.topic.spec.name,
                input: true,
                max_age_ticks: p.max_age_ticks(),
                trigger: p.trigger,
            });
        }
        fn output<T: TopicMessage>(&mut self, p: &mut Output<T>) {
            self.0.push(PortInfo {
                topic: p.topic.spec.name,
                input: false,
                max_age_ticks: None,
                trigger: false,
            });
        }
    }
    let mut d = D(Vec::new());
    ports.visit(&mut d);
    d.0
}

/// One port, described.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortInfo {
    /// Topic name.
    pub topic: &'static str,
    /// An input (true) or an output.
    pub input: bool,
    /// The input's freshness limit \[ticks\].
    pub max_age_ticks: Option<u64>,
    /// Whether the input wakes the node.
    pub trigger: bool,
}

macro_rules! every_topic {
    ( $( $konst:ident : $ty:ty ),* ) => {
        /// An input port on every topic of the table, each buffering as much as the topic's
        /// recorder buffer ([`Input::recording`]): the inputs of a node that takes everything
        /// (the recorder, a viewer).
        #[allow(non_snake_case)]
        #[derive(Debug)]
        pub struct EveryTopic {
            $(
                #[doc = concat!("The topic ", stringify!($konst), ".")]
                pub $konst: Input<$ty>,
            )*
        }

        impl EveryTopic {
            /// Every topic, read in full.
            pub fn recording() -> Self {
                Self {
                    $( $konst: Input::new(&capstep_msg::topics::$konst).recording(), )*
                }
            }

            /// Every topic, only the newest sample of each step (a viewer's).
            pub fn newest() -> Self {
                Self {
                    $( $konst: Input::new(&capstep_msg::topics::$konst).latest_only(), )*
                }
            }
        }

        impl Ports for EveryTopic {
            fn visit<V: PortVisitor>(&mut self, v: &mut V) {
                $( Port::accept(&mut self.$konst, v); )*
            }
            fn read<V: PortReader>(&self, v: &mut V) {
                $( Port::show(&self.$konst, v); )*
            }
        }
    };
}

capstep_msg::with_topics!(every_topic);

#[cfg(test)]
mod tests {
    use super::*;
    use capstep_msg::topics::{LOG, SENSORS_JOINTS};
    use capstep_msg::{JointState, LogRecord, name_bytes};

    fn joints(tick: u64, seq: u64) -> JointState {
        let mut m = JointState::default();
        m.header.tick = tick;
        m.header.seq = seq;
        m
    }

    #[test]
    fn an_input_names_what_it_was_offered_in_runs_of_one_publisher() {
        let mut p = Input::new(&SENSORS_JOINTS);
        for (tick, seq) in [(1, 1), (2, 2), (3, 3), (40, 40), (41, 41), (41, 1), (42, 2)] {
            p.offer(joints(tick, seq), 42);
        }
        let o = p.offered();
        assert_eq!(o.count, 7);
        let runs: Vec<_> = o
            .runs()
            .iter()
            .map(|r| (r.count, r.first, r.last()))
            .collect();
        // A drop, then a publisher that restarted numbering from 1.
        assert_eq!(
            runs,
            [
                (3, (1, 1), (3, 3)),
                (2, (40, 40), (41, 41)),
                (2, (41, 1), (42, 2))
            ]
        );
        p.clear();
        assert_eq!(*p.offered(), Offered::default());
        // On a topic many nodes publish, each node's samples are its own runs, though their
        // numbers follow one another.
        let mut p = Input::new(&LOG);
        for (node, seq) in [("servo", 7), ("wbik", 8), ("wbik", 9)] {
            let mut m = LogRecord {
                node: name_bytes(node),
                level: 3,
                ..LogRecord::default()
            };
            m.header.seq = seq;
            p.offer(m, 0);
        }
        let counts: Vec<u32> = p.offered().runs().iter().map(|r| r.count).collect();
        assert_eq!(counts, [1, 2]);
    }

    #[test]
    fn runs_past_the_bound_are_counted_and_their_samples_too() {
        let mut p = Input::new(&SENSORS_JOINTS);
        // Every sample its own run (each a gap after the one before).
        let n = MAX_RUNS as u64 + 5;
        for k in 0..n {
            p.offer(joints(k * 10, k * 10), k * 10);
            // The sample after a lost run's first continues the lost run.
            if k == n - 1 {
                p.offer(joints(k * 10 + 1, k * 10 + 1), k * 10 + 1);
            }
        }
        let o = p.offered();
        assert_eq!(o.count as u64, n + 1);
        assert_eq!(o.runs().len(), MAX_RUNS);
        assert_eq!(o.lost as u64, n - MAX_RUNS as u64);
        assert!(o.runs().iter().all(|r| r.count == 1));
        let again = Offered::of_runs(o.count, o.runs());
        assert_eq!((again.runs(), again.lost), (o.runs(), 0));
        // More runs than a record holds: the first ones named, the others counted.
        let many: Vec<Run> = (0..MAX_RUNS as u64 + 2)
            .map(|k| Run {
                count: 1,
                first: (k, k),
                last_tick: k,
            })
            .collect();
        let cut = Offered::of_runs(many.len() as u32, &many);
        assert_eq!((cut.runs(), cut.lost), (&many[..MAX_RUNS], 2));
    }
}
