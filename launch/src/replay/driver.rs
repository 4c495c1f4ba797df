//! The replay driver: any node re-run on the inputs it recorded consuming, compared bit for bit
//! with what it published.
//!
//! Every driver publishes, after each step of a node, the step's record ([`NodeStep`] on
//! [`topics::NODE_STEPS`]): which samples each input was offered (by tick and sequence number)
//! and how many each output published. The replay rebuilds the node as the run built it, and for
//! each record offers each input exactly those samples from the log (through the same gates, by
//! the same [`Runner`]), steps the node at the record's tick and compares every output with the
//! log's sample of the same tick and sequence number (fields that measure the run, such as
//! compute times, aside). A record numbered 1 is a new life of the node (a restart): the replay
//! starts a new node there.

use std::any::Any;
use std::collections::{HashMap, VecDeque};
use std::rc::Rc;

use capstep_msg::topics::{self, Topic, TopicMessage};
use capstep_msg::{CdrWriter, Header, NodeStep, without_measurements};
use capstep_node::{
    Node, Offered, Output, PortVisitor, Ports, Run, Runner, TICK_NS, TickClock, Transport,
};
use capstep_record::{RecordError, read_messages, read_topic_until_damage};

use super::{ReplayError, ReplayReport};

/// The samples of one topic in a log, found by (tick, sequence number).
struct Track<T> {
    msgs: Vec<T>,
    index: HashMap<(u64, u64), Vec<usize>>,
}

/// The messages of `topic` in `log`; in a log damaged at its end (a recorder killed while
/// writing), those before the damage, and the damage.
pub(super) fn read_up_to_damage<T: TopicMessage>(
    log: &[u8],
    topic: &Topic<T>,
) -> Result<(Vec<T>, Option<RecordError>), RecordError> {
    match read_messages(log, topic) {
        Ok(msgs) => Ok((msgs, None)),
        Err(RecordError::NoChannel(_)) => Ok((Vec::new(), None)),
        Err(e @ RecordError::SchemaMismatch { .. }) => Err(e),
        Err(e) => {
            let (msgs, damage) = read_topic_until_damage(log, topic);
            Ok((
                msgs.into_iter().map(|m| m.msg).collect(),
                damage.or(Some(e)),
            ))
        }
    }
}

impl<T: TopicMessage> Track<T> {
    fn read(log: &[u8], topic: &Topic<T>) -> Result<(Self, Option<RecordError>), RecordError> {
        let (msgs, damage) = read_up_to_damage(log, topic)?;
        Ok((Self::of(msgs), damage))
    }

    fn of(msgs: Vec<T>) -> Self {
        let mut index: HashMap<_, Vec<usize>> = HashMap::new();
        for (i, m) in msgs.iter().enumerate() {
            let h = m.header();
            index.entry((h.tick, h.seq)).or_default().push(i);
        }
        Self { msgs, index }
    }

    /// Where the sample `key` is: the first at or after `from`, else the first (two publishers of
    /// one topic may number a sample alike in one tick; log order decides).
    fn find(&self, key: (u64, u64), from: usize) -> Option<usize> {
        let at = self.index.get(&key)?;
        at.iter()
            .copied()
            .find(|&i| i >= from)
            .or(at.first().copied())
    }
}

/// An input port of the replayed node: the samples to offer at the next step.
struct InSlot<T> {
    track: Rc<Track<T>>,
    topic: &'static str,
    cursor: usize,
    queue: VecDeque<T>,
}

/// An output port: its sequence numbers, and what the node published in the step.
struct OutSlot<T> {
    track: Rc<Track<T>>,
    topic: &'static str,
    seq: u64,
    cursor: usize,
    replayed: Vec<T>,
}

/// What the driver does with a port of either kind, whatever its payload type.
trait Slot {
    /// Input: queues the samples the record says the port was offered, or says why the log
    /// cannot give them.
    fn prepare(&mut self, offered: Offered) -> Result<(), String>;
    /// Output: compares what the node published with the log (the record says how many there
    /// were), and forgets it.
    fn check(&mut self, published: u32, cmp: &mut Compare, tick: u64);
    fn any(&mut self) -> &mut dyn Any;
}

impl<T: TopicMessage> InSlot<T> {
    /// Queues the log's samples of `run`: the first at its (tick, seq), the next ones of the same
    /// publisher numbered one after the other, up to the last at its (tick, seq).
    fn queue_run(&mut self, run: &Run) -> Result<(), String> {
        let missing = |(tick, seq): (u64, u64)| {
            format!(
                "{}: the log lacks the sample of tick {tick}, seq {seq} it was offered",
                self.topic
            )
        };
        let msgs = &self.track.msgs;
        let a = self
            .track
            .find(run.first, self.cursor)
            .ok_or_else(|| missing(run.first))?;
        let b = match run.count {
            0 | 1 => a,
            _ => self
                .track
                .find(run.last(), a)
                .ok_or_else(|| missing(run.last()))?,
        };
        let publisher = msgs[a].publisher_name().copied();
        let follows = |prev: &T, next: &T| {
            next.header().seq == prev.header().seq.wrapping_add(1)
                && next.header().tick >= prev.header().tick
                && next.publisher_name().copied() == publisher
        };
        let n = run.count.max(1) as usize;
        // Usually the run is the log's samples from the first to the last; another publisher's
        // samples may lie between them, which are passed over.
        let contiguous =
            b >= a && b - a + 1 == n && msgs[a..=b].windows(2).all(|w| follows(&w[0], &w[1]));
        if contiguous {
            self.queue.extend(msgs[a..=b].iter().copied());
        } else {
            let mut at = a;
            self.queue.push_back(msgs[a]);
            for _ in 1..n {
                let next = (at + 1..=b.max(at))
                    .find(|&j| follows(&msgs[at], &msgs[j]))
                    .ok_or_else(|| {
                        let h = msgs[at].header();
                        format!(
                            "{}: the log lacks the sample seq {} after tick {} it was offered",
                            self.topic,
                            h.seq.wrapping_add(1),
                            h.tick
                        )
                    })?;
                self.queue.push_back(msgs[next]);
                at = next;
            }
            if at != b {
                return Err(format!(
                    "{}: the log's samples from tick {} seq {} do not end at tick {} seq {} \
                     after {n} samples",
                    self.topic,
                    run.first.0,
                    run.first.1,
                    run.last_tick,
                    run.last().1
                ));
            }
        }
        // Runs of two publishers may lie in the log in another order than taken.
        self.cursor = self.cursor.max(b + 1);
        Ok(())
    }
}

impl<T: TopicMessage> Slot for InSlot<T> {
    fn prepare(&mut self, o: Offered) -> Result<(), String> {
        self.queue.clear();
        let named: u32 = o.runs().iter().map(|r| r.count).sum();
        if named != o.count {
            return Err(format!(
                "{}: offered {} samples, its runs name {named}",
                self.topic, o.count
            ));
        }
        for run in o.runs() {
            if run.count == 0 {
                return Err(format!("{}: a run of no sample", self.topic));
            }
            self.queue_run(run)?;
        }
        Ok(())
    }

    fn check(&mut self, _: u32, _: &mut Compare, _: u64) {}

    fn any(&mut self) -> &mut dyn Any {
        self
    }
}

impl<T: TopicMessage> OutSlot<T> {
    /// The log's samples of the next `count` this port publishes at `tick`.
    fn recorded(&self, tick: u64, count: u32) -> impl Iterator<Item = Option<T>> + '_ {
        let mut from = self.cursor;
        (1..=u64::from(count)).map(move |k| {
            let i = self.track.find((tick, self.seq + k), from)?;
            from = i + 1;
            Some(self.track.msgs[i])
        })
    }
}

impl<T: TopicMessage> Slot for OutSlot<T> {
    fn prepare(&mut self, _: Offered) -> Result<(), String> {
        Ok(())
    }

    fn check(&mut self, published: u32, cmp: &mut Compare, tick: u64) {
        if self.replayed.len() != published as usize {
            cmp.differs(
                tick,
                &format!(
                    "{}: published {published} in the run, {} in the replay",
                    self.topic,
                    self.replayed.len()
                ),
            );
        }
        for m in std::mem::take(&mut self.replayed) {
            let h = *m.header();
            match self.track.find((h.tick, h.seq), self.cursor) {
                Some(i) => {
                    cmp.check(&self.track.msgs[i], m);
                    self.cursor = i + 1;
                }
                None => cmp.differs(
                    h.tick,
                    &format!("{}: the log lacks the output seq {}", self.topic, h.seq),
                ),
            }
        }
    }

    fn any(&mut self) -> &mut dyn Any {
        self
    }
}

/// The replay's transport: inputs from the log as the records say, outputs kept for comparison.
struct Replayer<'a> {
    log: &'a [u8],
    tracks: HashMap<&'static str, Rc<dyn Any>>,
    ins: Vec<Box<dyn Slot>>,
    outs: Vec<Box<dyn Slot>>,
    /// Where the log is damaged, first found.
    damage: Option<RecordError>,
}

impl Replayer<'_> {
    fn track<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
    ) -> Result<Rc<Track<T>>, ReplayError> {
        let name = topic.spec.name;
        if !self.tracks.contains_key(name) {
            let (track, damage) = Track::read(self.log, topic)?;
            self.damage = self.damage.take().or(damage);
            let t: Rc<dyn Any> = Rc::new(track);
            self.tracks.insert(name, t);
        }
        self.tracks[name]
            .clone()
            .downcast::<Track<T>>()
            .map_err(|_| ReplayError::TypeMismatch(name))
    }
}

impl Transport for Replayer<'_> {
    type Error = ReplayError;

    fn subscribe<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
        _buffer: usize,
    ) -> Result<usize, ReplayError> {
        let track = self.track(topic)?;
        self.ins.push(Box::new(InSlot {
            track,
            topic: topic.spec.name,
            cursor: 0,
            queue: VecDeque::new(),
        }));
        Ok(self.ins.len() - 1)
    }

    fn advertise<T: TopicMessage>(
        &mut self,
        topic: &'static Topic<T>,
    ) -> Result<usize, ReplayError> {
        let track = self.track(topic)?;
        self.outs.push(Box::new(OutSlot {
            track,
            topic: topic.spec.name,
            seq: 0,
            cursor: 0,
            replayed: Vec::new(),
        }));
        Ok(self.outs.len() - 1)
    }

    fn receive<T: TopicMessage>(&mut self, sub: usize) -> Result<Option<T>, ReplayError> {
        Ok(self
            .ins
            .get_mut(sub)
            .and_then(|s| s.any().downcast_mut::<InSlot<T>>())
            .and_then(|s| s.queue.pop_front()))
    }

    fn publish<T: TopicMessage>(
        &mut self,
        port: usize,
        tick: u64,
        mut msg: T,
    ) -> Result<(), ReplayError> {
        if let Some(s) = self
            .outs
            .get_mut(port)
            .and_then(|s| s.any().downcast_mut::<OutSlot<T>>())
        {
            s.seq += 1;
            *msg.header_mut() = Header {
                tick,
                stamp_ns: tick * TICK_NS,
                seq: s.seq,
            };
            s.replayed.push(msg);
        }
        Ok(())
    }
}

/// Fills a fresh set of output ports with what the run published at one step, for
/// [`Node::recall`].
struct Recall<'a> {
    outs: &'a mut [Box<dyn Slot>],
    record: &'a NodeStep,
    next: usize,
}

impl PortVisitor for Recall<'_> {
    fn output<T: TopicMessage>(&mut self, port: &mut Output<T>) {
        let j = self.next;
        self.next += 1;
        let count = self.record.published.get(j).copied().unwrap_or(0);
        if let Some(s) = self
            .outs
            .get_mut(j)
            .and_then(|s| s.any().downcast_mut::<OutSlot<T>>())
        {
            for m in s.recorded(self.record.header.tick, count).flatten() {
                port.push(m);
            }
        }
    }
}

/// Byte-wise comparison of outputs, and the report.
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
                periods: 0,
                mismatches: 0,
                first_mismatch: None,
                restarts: 0,
                skipped: 0,
                damaged: None,
                not_replayed: 0,
                first_not_replayed: None,
            },
        }
    }

    /// A step whose inputs the log cannot give as they were offered: it and the rest of its life
    /// are not replayed.
    fn not_replayed(&mut self, tick: u64, why: &str) {
        self.report
            .first_not_replayed
            .get_or_insert_with(|| format!("tick {tick}: {why}"));
    }

    /// A difference that is not between two samples (a count, a sample the log lacks).
    fn differs(&mut self, tick: u64, what: &str) {
        self.report.compared += 1;
        self.report.mismatches += 1;
        self.report
            .first_mismatch
            .get_or_insert_with(|| format!("tick {tick}: {what}"));
    }

    fn check<T: TopicMessage>(&mut self, recorded: &T, mut replayed: T) {
        *replayed.header_mut() = *recorded.header();
        without_measurements(*recorded).encode(&mut self.a);
        without_measurements(replayed).encode(&mut self.b);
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

/// How far before the last readable record of a damaged log the replay stops \[ticks\]: a few of
/// the recorder's periods.
const DAMAGE_MARGIN_TICKS: u64 = 4 * capstep_recorder::node::PERIOD_TICKS;

/// Re-runs the node `name` on `log`: `make(tick)` builds it as the run built the life that began
/// at bus tick `tick`.
///
/// # Errors
/// The log cannot be read or holds no step of the node, or the node cannot be built.
pub fn replay<N: Node>(
    log: &[u8],
    name: &str,
    mut make: impl FnMut(u64) -> Result<N, ReplayError>,
) -> Result<ReplayReport, ReplayError> {
    // A damaged log is replayed up to its damage. The recorder drains the topics one after the
    // other, so a record may be written one drain before a sample it names: the records of the
    // last recorder periods before the damage are left out.
    let (records, damage) = read_up_to_damage(log, &topics::NODE_STEPS)?;
    let mut records: Vec<NodeStep> = records.into_iter().filter(|r| r.node() == name).collect();
    if damage.is_some() {
        let end = records.last().map_or(0, |r| r.header.tick);
        records.retain(|r| r.header.tick + DAMAGE_MARGIN_TICKS <= end);
    }
    // Steps before the first recorded start of the node cannot be re-created.
    let start = records
        .iter()
        .position(|r| r.header.seq == 1)
        .ok_or_else(|| ReplayError::NoSteps(name.to_string()))?;
    let mut x = Replayer {
        log,
        tracks: HashMap::new(),
        ins: Vec::new(),
        outs: Vec::new(),
        damage,
    };
    let mut cmp = Compare::new(name);
    cmp.report.skipped = start;
    let mut life: Option<(Runner<N>, usize, usize)> = None;
    // The driver's count of skipped periods runs on within a life.
    let mut missed_before = 0;
    // Whether this life met a step the log cannot give exactly.
    let mut lost_life = false;
    for r in &records[start..] {
        let tick = r.header.tick;
        if r.header.seq == 1 {
            missed_before = 0;
            lost_life = false;
            if life.is_some() {
                cmp.report.restarts += 1;
            }
            let node = make(tick)?;
            if node.name() != name {
                return Err(ReplayError::NodeMismatch {
                    expected: name.to_string(),
                    built: node.name().to_string(),
                });
            }
            let (i0, o0) = (x.ins.len(), x.outs.len());
            life = Some((Runner::new(node, &mut x)?, i0, o0));
        }
        let Some((runner, i0, o0)) = life.as_mut() else {
            continue;
        };
        if !lost_life {
            let mut named = if r.runs_lost > 0 {
                Err(format!(
                    "its record names {} runs of the samples it was offered, {} more did not fit",
                    r.runs, r.runs_lost
                ))
            } else {
                Ok(())
            };
            for (k, slot) in x.ins[*i0..].iter_mut().enumerate() {
                if named.is_ok() {
                    named = slot.prepare(Offered::of(r, k));
                }
            }
            if let Err(why) = named {
                cmp.not_replayed(tick, &why);
                lost_life = true;
            }
        }
        if lost_life {
            cmp.report.not_replayed += 1;
            continue;
        }
        let mut recorded = runner.node().ports().1;
        recorded.visit(&mut Recall {
            outs: &mut x.outs[*o0..],
            record: r,
            next: 0,
        });
        runner.recall(&recorded);
        // A node at a device reads it first, as in the run: the device (built by `make`) holds
        // what it received then, so one read finishes.
        if runner.node().senses() {
            runner.sense(&mut x, tick, true, &TickClock(tick))?;
        }
        runner.step(&mut x, tick, r.missed_periods, &TickClock(tick))?;
        cmp.report.periods += 1 + r.missed_periods.saturating_sub(missed_before);
        missed_before = r.missed_periods;
        // The node's outputs, then its own record (the last port the runner made).
        let outs = &mut x.outs[*o0..];
        let (own, ports) = outs
            .split_last_mut()
            .ok_or(ReplayError::NoSteps(name.to_string()))?;
        for (j, slot) in ports.iter_mut().enumerate() {
            slot.check(r.published.get(j).copied().unwrap_or(0), &mut cmp, tick);
        }
        if let Some(s) = own.any().downcast_mut::<OutSlot<NodeStep>>() {
            for m in std::mem::take(&mut s.replayed) {
                cmp.check(r, m);
            }
        }
    }
    cmp.report.damaged = x.damage.map(|e| {
        let last = records.last().map_or(0, |r| r.header.tick);
        format!("the log is damaged after tick {last}: {e}")
    });
    Ok(cmp.report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstep_msg::WalkCommand;

    fn walk(tick: u64, seq: u64, id: u64) -> WalkCommand {
        let mut w = WalkCommand {
            id,
            ..WalkCommand::default()
        };
        w.header.tick = tick;
        w.header.seq = seq;
        w
    }

    fn slot(msgs: Vec<WalkCommand>) -> InSlot<WalkCommand> {
        InSlot {
            track: Rc::new(Track::of(msgs)),
            topic: "plan/walk",
            cursor: 0,
            queue: VecDeque::new(),
        }
    }

    fn ids(s: &InSlot<WalkCommand>) -> Vec<u64> {
        s.queue.iter().map(|w| w.id).collect()
    }

    fn run(count: u32, first: (u64, u64), last_tick: u64) -> Run {
        Run {
            count,
            first,
            last_tick,
        }
    }

    #[test]
    fn an_input_is_offered_exactly_the_samples_its_record_names() {
        // Two publishers of one topic (an operator numbering 1, 2, and pattern-gen announcing
        // its walks numbering 4, 5): the recorder logged them in another order than the node
        // took them.
        let log = vec![
            walk(10, 1, 7),
            walk(12, 4, 10),
            walk(15, 2, 8),
            walk(20, 5, 11),
        ];
        // The node took the announcement (tick 12) before the request (tick 10).
        let mut s = slot(log.clone());
        let two = Offered::of_runs(2, &[run(1, (12, 4), 12), run(1, (10, 1), 10)]);
        s.prepare(two).expect("both found");
        assert_eq!(ids(&s), [10, 7]);
        // One publisher's run, with the other's sample between its two in the log.
        let mut s = slot(log.clone());
        s.prepare(Offered::of_runs(2, &[run(2, (12, 4), 20)]))
            .expect("the run");
        assert_eq!(ids(&s), [10, 11]);
        // A sample the log lacks, or a count the runs do not make, is an error, not a guess.
        let mut s = slot(log.clone());
        let lacking = Offered::of_runs(1, &[run(1, (11, 1), 11)]);
        assert!(
            s.prepare(lacking)
                .expect_err("lacks")
                .contains("tick 11, seq 1")
        );
        let mut s = slot(log.clone());
        let too_many = Offered::of_runs(4, &[run(2, (12, 4), 20)]);
        assert!(
            s.prepare(too_many)
                .expect_err("count")
                .contains("offered 4")
        );
        // Nothing offered: nothing queued.
        s.prepare(Offered::default()).expect("nothing");
        assert!(s.queue.is_empty());
    }

    #[test]
    fn a_queue_that_dropped_many_samples_within_a_step_is_replayed_from_its_two_runs() {
        // One publisher, a thousand samples in the log; the step took three, then its queue
        // dropped most of the rest and it took the newest four.
        let log: Vec<WalkCommand> = (1..=1000).map(|k| walk(k, k, k)).collect();
        let mut s = slot(log.clone());
        let o = Offered::of_runs(7, &[run(3, (1, 1), 3), run(4, (997, 997), 1000)]);
        s.prepare(o).expect("both runs");
        assert_eq!(ids(&s), [1, 2, 3, 997, 998, 999, 1000]);
        // The recorder lost a sample inside a run: said, not bridged.
        let mut holed = log;
        holed.remove(998);
        let mut s = slot(holed);
        let why = s
            .prepare(Offered::of_runs(4, &[run(4, (997, 997), 1000)]))
            .expect_err("a hole");
        assert!(why.contains("seq 999 after tick 998"), "{why}");
    }
}
