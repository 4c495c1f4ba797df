//! MCAP logs of capstep's topics: profile `ros2`, one schema per message type (`ros2msg`), one
//! channel per topic (`cdr`), zstd-compressed chunks, log and publish times on the Unix epoch
//! ([`TimeBase`]), and metadata (launch profile, configuration, version); beside the topics, what
//! a viewer draws ([`scene`]). Such files open in Foxglove and decode with any ROS 2 MCAP reader.
//!
//! The writer is generic over the output so that tests can write into memory; the recorder
//! process writes a file and closes a chunk at least every second ([`McapLog::flush_chunk`]), so a
//! `kill -9` loses at most about a second.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use capstep_msg::topics::{Topic, TopicMessage, TopicSpec};
use capstep_msg::{CdrError, CdrWriter};

pub mod scene;

/// The `library` field of the MCAP header.
pub const LIBRARY: &str = concat!("capstep ", env!("CARGO_PKG_VERSION"));

/// Why a log could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The MCAP library refused (I/O error, malformed file, unknown channel).
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message of the log does not decode as its topic's type.
    #[error("topic {topic}, message {index}: {source}")]
    Decode {
        /// Topic.
        topic: String,
        /// Index of the message on that topic.
        index: usize,
        /// What the decoder said.
        source: CdrError,
    },
    /// The log's output could not be written.
    #[error("writing the log: {0}")]
    Io(#[from] std::io::Error),
    /// The summary indexes a metadata record where there is none.
    #[error("the metadata index points at byte {offset} ({length} bytes), where no metadata is")]
    BadMetadataIndex {
        /// Where it points.
        offset: u64,
        /// How long it says the record is.
        length: u64,
    },
    /// The viewer's scene cannot be built for the robot.
    #[error("scene: {0}")]
    Scene(#[from] scene::SceneError),
    /// The time base record has no valid base.
    #[error(
        "metadata {TIME_BASE_RECORD}: {TIME_BASE_KEY} is {0:?}, not nanoseconds since the Unix epoch"
    )]
    BadTimeBase(Option<String>),
    /// The log has no channel for a topic that was asked for.
    #[error("no channel for topic {0} in the log")]
    NoChannel(String),
    /// A channel's schema is not the type the topic table says.
    #[error("topic {topic}: schema {found} in the log, {expected} in the topic table")]
    SchemaMismatch {
        /// Topic.
        topic: String,
        /// Schema name in the file.
        found: String,
        /// Schema name of the table.
        expected: &'static str,
    },
    /// The thread of a [`LogWorker`] ended without its log (it panicked).
    #[error("the log's writing thread ended without the log")]
    WorkerGone,
}

/// A channel of an open log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Channel(u16);

/// Where a log's times stand on the Unix epoch. The stack's clock (every sample's stamp, the
/// bus ticks) is monotonic and counts from an arbitrary zero, the machine's boot in a process and
/// the simulation's start in lockstep; the MCAP convention of rosbag2, which viewers follow, is
/// nanoseconds since the Unix epoch. A log writes `log_time` and `publish_time` as the stack's
/// time plus [`TimeBase::unix_ns_at_zero`], records the base ([`TIME_BASE_RECORD`]), and its
/// readers subtract it again, so what they return ([`Logged::log_time_ns`]) is the stack's time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimeBase {
    /// The Unix time of the stack clock's zero \[ns\].
    pub unix_ns_at_zero: u64,
}

impl TimeBase {
    /// The base of lockstep runs, fixed so that their logs stay identical from run to run:
    /// 2026-01-01T00:00:00Z, with simulated time from there.
    pub const LOCKSTEP: Self = Self {
        unix_ns_at_zero: 1_767_225_600_000_000_000,
    };

    /// The Unix time of `ns` on the stack's clock \[ns\].
    pub fn unix(self, ns: u64) -> u64 {
        ns.saturating_add(self.unix_ns_at_zero)
    }
}

/// The metadata record that holds a log's [`TimeBase`], key [`TIME_BASE_KEY`], written before
/// any message. A log without it (older ones) has its times on the stack's clock (base 0).
pub const TIME_BASE_RECORD: &str = "capstep.time";
/// See [`TIME_BASE_RECORD`].
pub const TIME_BASE_KEY: &str = "unix_ns_at_clock_zero";

/// An MCAP log being written.
pub struct McapLog<W: Write + Seek> {
    writer: mcap::Writer<W>,
    cdr: CdrWriter,
    sequence: u32,
    /// Whether the robot description is written (with the first message, at its time).
    described: bool,
    base: TimeBase,
}

impl<W: Write + Seek> std::fmt::Debug for McapLog<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapLog")
            .field("sequence", &self.sequence)
            .finish_non_exhaustive()
    }
}

impl<W: Write + Seek> McapLog<W> {
    /// Starts a log on `out` whose times stand on the epoch at `base`, and writes `metadata` as
    /// the record `capstep`.
    pub fn create(
        out: W,
        metadata: &BTreeMap<String, String>,
        base: TimeBase,
    ) -> Result<Self, RecordError> {
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(LIBRARY)
            .compression(Some(mcap::Compression::Zstd))
            // In the caller's thread: the crate's default, a pool of one worker per core, would
            // compete with the control processes for the cores and buys nothing on small chunks.
            .compression_threads(0)
            .create(out)?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "capstep".into(),
            metadata: metadata.clone(),
        })?;
        writer.write_metadata(&mcap::records::Metadata {
            name: TIME_BASE_RECORD.into(),
            metadata: BTreeMap::from([(
                TIME_BASE_KEY.to_string(),
                base.unix_ns_at_zero.to_string(),
            )]),
        })?;
        Ok(Self {
            writer,
            cdr: CdrWriter::new(),
            sequence: 0,
            described: false,
            base,
        })
    }

    /// The log's time base.
    pub fn time_base(&self) -> TimeBase {
        self.base
    }

    /// The robot description, at `log_time` (on the epoch).
    fn describe_robot(&mut self, log_time: u64) -> Result<(), RecordError> {
        let channel = self.add_raw_channel(
            scene::ROBOT_DESCRIPTION_TOPIC,
            scene::ROBOT_DESCRIPTION_SCHEMA_NAME,
            scene::ROBOT_DESCRIPTION_SCHEMA,
        )?;
        self.described = true;
        self.put(channel, &scene::robot_description(), log_time, log_time)
    }

    fn put(
        &mut self,
        channel: Channel,
        data: &[u8],
        log_time: u64,
        publish_time: u64,
    ) -> Result<(), RecordError> {
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel.0,
                sequence: self.sequence,
                log_time,
                publish_time,
            },
            data,
        )?;
        Ok(())
    }

    /// Adds the channel of `topic` (and its schema, once per type).
    pub fn add_topic<T: TopicMessage>(&mut self, topic: &Topic<T>) -> Result<Channel, RecordError> {
        let schema = self
            .writer
            .add_schema(T::ROS_NAME, "ros2msg", T::schema().as_bytes())?;
        let mut meta = BTreeMap::new();
        meta.insert("rate_hz".to_string(), topic.spec.rate_hz.to_string());
        let id = self
            .writer
            .add_channel(schema, topic.spec.name, "cdr", &meta)?;
        Ok(Channel(id))
    }

    /// Adds a channel that is not a bus topic (what a viewer reads, [`scene`]): CDR messages of
    /// the ROS 2 type `schema_name`, whose `ros2msg` definition is `schema`.
    pub fn add_raw_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &str,
    ) -> Result<Channel, RecordError> {
        let schema = self
            .writer
            .add_schema(schema_name, "ros2msg", schema.as_bytes())?;
        let id = self
            .writer
            .add_channel(schema, topic, "cdr", &BTreeMap::new())?;
        Ok(Channel(id))
    }

    /// Writes one CDR message on a channel of [`Self::add_raw_channel`], times on the stack's
    /// clock.
    pub fn write_raw(
        &mut self,
        channel: Channel,
        data: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), RecordError> {
        let log_time = self.base.unix(log_time_ns);
        if !self.described {
            self.describe_robot(log_time)?;
        }
        self.put(channel, data, log_time, self.base.unix(publish_time_ns))
    }

    /// Writes one message; `log_time_ns` is when the recorder got it, the publish time is the
    /// sample's own stamp, both on the stack's clock (the log adds its [`TimeBase`]).
    pub fn write<T: TopicMessage>(
        &mut self,
        channel: Channel,
        msg: &T,
        log_time_ns: u64,
    ) -> Result<(), RecordError> {
        let log_time = self.base.unix(log_time_ns);
        if !self.described {
            self.describe_robot(log_time)?;
        }
        let mut cdr = std::mem::take(&mut self.cdr);
        msg.encode(&mut cdr);
        let written = self.put(
            channel,
            cdr.bytes(),
            log_time,
            self.base.unix(msg.header().stamp_ns),
        );
        self.cdr = cdr;
        written
    }

    /// Closes the current chunk and flushes it to the output.
    pub fn flush_chunk(&mut self) -> Result<(), RecordError> {
        self.writer.flush()?;
        Ok(())
    }

    /// Writes the summary and returns the output.
    pub fn finish(mut self) -> Result<W, RecordError> {
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }
}

/// An [`McapLog`] written by a thread of its own, so that the zstd compression of its chunks
/// (the largest single cost in a profile of a lockstep run that records) runs beside the caller
/// instead of in its loop. The caller encodes each message and queues it with its times; every
/// [`STEPS_PER_BATCH`] calls of [`end_step`](Self::end_step) (and at a chunk's flush and the end)
/// the steps' messages go to the thread in one batch, which writes them through the same log in
/// the same order, so that the file is byte for byte the one the log would have written itself.
/// A thread that falls behind holds the caller at the queue's bound ([`WORKER_QUEUE`] batches):
/// nothing is dropped.
pub struct LogWorker<W: Write + Seek + Send + 'static> {
    base: TimeBase,
    cdr: CdrWriter,
    batch: Batch,
    tx: Option<std::sync::mpsc::SyncSender<Job>>,
    /// Batches the thread wrote, emptied with their memory kept, for the next steps: the loop
    /// does not allocate a step's buffers anew.
    spent: std::sync::mpsc::Receiver<Batch>,
    thread: Option<std::thread::JoinHandle<Result<W, RecordError>>>,
}

/// Batches queued for a [`LogWorker`]'s thread before the caller waits for it.
pub const WORKER_QUEUE: usize = 64;

/// Steps a [`LogWorker`] gathers in one batch. Each hand-over wakes the thread, a system call on
/// the caller's side; 8 steps of the recorder's (every 5 ms) are 40 ms, well within a chunk
/// ([`LogWorker::flush_chunk`] hands over at once). An error of the thread is reported at the
/// hand-over after it.
pub const STEPS_PER_BATCH: usize = 8;

/// The messages of up to [`STEPS_PER_BATCH`] steps: their bytes back to back, and where each ends
/// with its channel and times.
#[derive(Default)]
struct Batch {
    data: Vec<u8>,
    entries: Vec<(Channel, usize, u64, u64)>,
    /// Steps ended in it.
    steps: usize,
}

enum Job {
    Batch(Batch),
    FlushChunk,
}

impl<W: Write + Seek + Send + 'static> LogWorker<W> {
    /// Moves `log` to a thread of its own.
    pub fn spawn(mut log: McapLog<W>) -> Self {
        let base = log.time_base();
        let (tx, rx) = std::sync::mpsc::sync_channel::<Job>(WORKER_QUEUE);
        let (give_back, spent) = std::sync::mpsc::channel::<Batch>();
        let thread = std::thread::spawn(move || {
            for job in rx {
                match job {
                    Job::Batch(mut b) => {
                        let mut start = 0;
                        for &(channel, end, log_ns, publish_ns) in &b.entries {
                            log.write_raw(channel, &b.data[start..end], log_ns, publish_ns)?;
                            start = end;
                        }
                        b.data.clear();
                        b.entries.clear();
                        b.steps = 0;
                        // The caller may have finished; then the batch is dropped here.
                        let _ = give_back.send(b);
                    }
                    Job::FlushChunk => log.flush_chunk()?,
                }
            }
            log.finish()
        });
        Self {
            base,
            cdr: CdrWriter::new(),
            batch: Batch::default(),
            tx: Some(tx),
            spent,
            thread: Some(thread),
        }
    }

    /// The log's time base.
    pub fn time_base(&self) -> TimeBase {
        self.base
    }

    /// Queues one message as [`McapLog::write`] writes it.
    pub fn write<T: TopicMessage>(&mut self, channel: Channel, msg: &T, log_time_ns: u64) {
        let mut cdr = std::mem::take(&mut self.cdr);
        msg.encode(&mut cdr);
        self.write_raw(channel, cdr.bytes(), log_time_ns, msg.header().stamp_ns);
        self.cdr = cdr;
    }

    /// Queues one message as [`McapLog::write_raw`] writes it.
    pub fn write_raw(
        &mut self,
        channel: Channel,
        data: &[u8],
        log_time_ns: u64,
        publish_time_ns: u64,
    ) {
        self.batch.data.extend_from_slice(data);
        self.batch
            .entries
            .push((channel, self.batch.data.len(), log_time_ns, publish_time_ns));
    }

    /// Ends a step: every [`STEPS_PER_BATCH`] steps, hands their messages to the thread.
    ///
    /// # Errors
    /// The thread stopped on an error writing the log (seen at a hand-over): that error.
    pub fn end_step(&mut self) -> Result<(), RecordError> {
        self.batch.steps += 1;
        if self.batch.steps < STEPS_PER_BATCH {
            return Ok(());
        }
        self.hand_over()
    }

    /// Hands the messages queued so far to the thread.
    fn hand_over(&mut self) -> Result<(), RecordError> {
        if self.batch.entries.is_empty() {
            self.batch.steps = 0;
            return Ok(());
        }
        let next = self.spent.try_recv().unwrap_or_default();
        let batch = std::mem::replace(&mut self.batch, next);
        self.send(Job::Batch(batch))
    }

    /// As [`McapLog::flush_chunk`], after the messages queued so far.
    ///
    /// # Errors
    /// As [`Self::end_step`].
    pub fn flush_chunk(&mut self) -> Result<(), RecordError> {
        self.hand_over()?;
        self.send(Job::FlushChunk)
    }

    fn send(&mut self, job: Job) -> Result<(), RecordError> {
        let sent = self.tx.as_ref().is_some_and(|tx| tx.send(job).is_ok());
        if sent {
            Ok(())
        } else {
            // The thread is gone: it returned its error.
            self.tx = None;
            match self.join() {
                Err(e) => Err(e),
                Ok(_) => Err(RecordError::WorkerGone),
            }
        }
    }

    fn join(&mut self) -> Result<W, RecordError> {
        self.thread
            .take()
            .map_or(Err(RecordError::WorkerGone), |t| {
                t.join().unwrap_or(Err(RecordError::WorkerGone))
            })
    }

    /// Writes what is queued, the summary, and returns the output.
    ///
    /// # Errors
    /// Writing the log failed.
    pub fn finish(mut self) -> Result<W, RecordError> {
        self.hand_over()?;
        self.tx = None;
        self.join()
    }
}

impl<W: Write + Seek + Send + 'static> Drop for LogWorker<W> {
    /// A worker dropped without [`LogWorker::finish`] (its caller stopped on an error) still
    /// writes what was queued and closes the log, as the log itself does when dropped; an error
    /// doing so can only be reported through `tracing`.
    fn drop(&mut self) {
        if self.thread.is_none() {
            return;
        }
        let closed = self.hand_over().and_then(|()| {
            self.tx = None;
            self.join().map(drop)
        });
        if let Err(e) = closed {
            tracing::warn!("the log was dropped unfinished and could not be closed: {e}");
        }
    }
}

impl<W: Write + Seek + Send + 'static> std::fmt::Debug for LogWorker<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWorker")
            .field("queued", &self.batch.entries.len())
            .finish_non_exhaustive()
    }
}

/// A message of a log, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Logged<T> {
    /// When the recorder got it, on the stack's clock (the log's [`TimeBase`] taken off) \[ns\].
    pub log_time_ns: u64,
    /// The sample.
    pub msg: T,
}

/// The file of segment `n` of the log `path`: `path` itself for the first (0), then `run.1.mcap`,
/// `run.2.mcap`, ... beside it for `run.mcap` (a recorder restarted during a run writes a new
/// segment instead of overwriting what it wrote).
pub fn segment_path(path: &std::path::Path, n: u32) -> std::path::PathBuf {
    if n == 0 {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map_or_else(|| "log".to_string(), |s| s.to_string_lossy().into_owned());
    let ext = path
        .extension()
        .map_or_else(String::new, |e| format!(".{}", e.to_string_lossy()));
    path.with_file_name(format!("{stem}.{n}{ext}"))
}

/// The segments of the log `path` that exist, in order (see [`segment_path`]).
pub fn segments(path: &std::path::Path) -> Vec<std::path::PathBuf> {
    (0..)
        .map(|n| segment_path(path, n))
        .take_while(|p| p.exists())
        .collect()
}

/// Largest record a log may hold, inside a chunk or not \[bytes\]. The recorder closes a chunk at
/// least every half second, a few megabytes at most; the MCAP reader allocates what a record
/// declares, so a larger declaration (a damaged or crafted file) is refused first.
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// Calls `f(topic, schema, log_time, data)` for every message of `log`, in log order, with the
/// sizes bounded by [`MAX_RECORD_BYTES`]; stops at the first unreadable record, whose error it
/// returns. (The `mcap` crate's message stream sets no bound inside chunks, so a crafted length
/// there would make it allocate without limit.)
fn for_each_message(
    log: &[u8],
    mut f: impl FnMut(&str, &str, u64, &[u8]) -> Result<(), RecordError>,
) -> Result<(), RecordError> {
    use mcap::records::Record;
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_record_length_limit(MAX_RECORD_BYTES),
    );
    let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
    let mut channels: BTreeMap<u16, (String, u16)> = BTreeMap::new();
    let mut base = TimeBase { unix_ns_at_zero: 0 };
    let mut pos = 0;
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(n) => {
                let take = n.min(log.len() - pos);
                reader.insert(take).copy_from_slice(&log[pos..pos + take]);
                reader.notify_read(take);
                pos += take;
            }
            LinearReadEvent::Record { data, opcode } => match mcap::parse_record(opcode, data)? {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, header.name);
                }
                Record::Channel(c) => {
                    channels.insert(c.id, (c.topic, c.schema_id));
                }
                Record::Metadata(m) if m.name == TIME_BASE_RECORD => {
                    base = time_base_of(&m.metadata)?;
                }
                Record::Message { header, data } => {
                    let Some((topic, schema)) = channels.get(&header.channel_id) else {
                        continue;
                    };
                    let schema = schemas.get(schema).map_or("", String::as_str);
                    let log_time = header.log_time.saturating_sub(base.unix_ns_at_zero);
                    f(topic, schema, log_time, &data)?;
                }
                _ => {}
            },
        }
    }
    Ok(())
}

fn time_base_of(metadata: &BTreeMap<String, String>) -> Result<TimeBase, RecordError> {
    metadata
        .get(TIME_BASE_KEY)
        .and_then(|v| v.parse().ok())
        .map(|unix_ns_at_zero| TimeBase { unix_ns_at_zero })
        .ok_or_else(|| RecordError::BadTimeBase(metadata.get(TIME_BASE_KEY).cloned()))
}

/// The time base of a log, read from its start (so also of a log damaged at its end): base 0 if
/// the log has none.
///
/// # Errors
/// The log's start cannot be read, or its time base record is malformed.
pub fn read_time_base(log: &[u8]) -> Result<TimeBase, RecordError> {
    let reader = mcap::read::LinearReader::new_with_options(
        log,
        mcap::read::Options::IgnoreEndMagic.into(),
    )?;
    for record in reader {
        match record? {
            mcap::records::Record::Metadata(m) if m.name == TIME_BASE_RECORD => {
                return time_base_of(&m.metadata);
            }
            // Written before any message: a log whose messages begin has none.
            mcap::records::Record::Message { .. } | mcap::records::Record::Chunk { .. } => break,
            _ => {}
        }
    }
    Ok(TimeBase { unix_ns_at_zero: 0 })
}

/// Every message of `topic` in the MCAP bytes `log`, in log order.
///
/// # Errors
/// [`RecordError`]: the log cannot be read, lacks the topic's channel, or its schema differs.
pub fn read_messages<T: TopicMessage>(log: &[u8], topic: &Topic<T>) -> Result<Vec<T>, RecordError> {
    Ok(read_topic(log, topic)?.into_iter().map(|l| l.msg).collect())
}

/// Every sample of `topic` in the log, in log order, with its log time.
///
/// # Errors
/// As [`read_messages`].
pub fn read_topic<T: TopicMessage>(
    log: &[u8],
    topic: &Topic<T>,
) -> Result<Vec<Logged<T>>, RecordError> {
    let (out, seen_channel, stopped) = collect(log, topic, true);
    if let Some(e) = stopped {
        return Err(e);
    }
    if !seen_channel && !has_channel(log, topic.spec.name)? {
        return Err(RecordError::NoChannel(topic.spec.name.to_string()));
    }
    Ok(out)
}

/// The messages of `topic` in a log that may be damaged at its end (a recorder killed while
/// writing): everything up to the first unreadable record, and what stopped the reading.
pub fn read_topic_until_damage<T: TopicMessage>(
    log: &[u8],
    topic: &Topic<T>,
) -> (Vec<Logged<T>>, Option<RecordError>) {
    let (out, _, stopped) = collect(log, topic, false);
    (out, stopped)
}

/// The messages of `topic` in `log` up to the first unreadable one (or, with `check_schema`, the
/// first of another schema); whether the topic's channel was met; what stopped the reading.
fn collect<T: TopicMessage>(
    log: &[u8],
    topic: &Topic<T>,
    check_schemas: bool,
) -> (Vec<Logged<T>>, bool, Option<RecordError>) {
    let mut out = Vec::new();
    let mut seen_channel = false;
    let read = for_each_message(log, |name, schema, log_time_ns, data| {
        if name != topic.spec.name {
            return Ok(());
        }
        seen_channel = true;
        if check_schemas {
            check_schema(name, schema, &topic.spec)?;
        }
        let msg = T::decode(data).map_err(|source| RecordError::Decode {
            topic: topic.spec.name.to_string(),
            index: out.len(),
            source,
        })?;
        out.push(Logged { log_time_ns, msg });
        Ok(())
    });
    (out, seen_channel, read.err())
}

fn check_schema(topic: &str, schema: &str, spec: &TopicSpec) -> Result<(), RecordError> {
    if schema != spec.ros_name {
        return Err(RecordError::SchemaMismatch {
            topic: topic.to_string(),
            found: schema.to_string(),
            expected: spec.ros_name,
        });
    }
    Ok(())
}

fn has_channel(log: &[u8], topic: &str) -> Result<bool, RecordError> {
    let summary = mcap::Summary::read(log)?;
    Ok(summary
        .map(|s| s.channels.values().any(|c| c.topic == topic))
        .unwrap_or(false))
}

/// The metadata record `capstep` of a log damaged at its end, read from the start up to the
/// damage.
fn metadata_before_damage(log: &[u8]) -> Option<BTreeMap<String, String>> {
    let reader =
        mcap::read::LinearReader::new_with_options(log, mcap::read::Options::IgnoreEndMagic.into())
            .ok()?;
    for record in reader {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == "capstep" => {
                return Some(m.metadata);
            }
            Ok(_) => {}
            Err(_) => return None,
        }
    }
    None
}

/// The metadata record `capstep` of a log.
pub fn read_metadata(log: &[u8]) -> Result<BTreeMap<String, String>, RecordError> {
    let summary = match mcap::Summary::read(log) {
        Ok(s) => s,
        // A log damaged at its end has no summary: the record is found by reading from the
        // start (it is written first).
        Err(e) => return metadata_before_damage(log).ok_or(e.into()),
    };
    let Some(summary) = summary else {
        return Ok(BTreeMap::new());
    };
    for idx in &summary.metadata_indexes {
        if idx.name == "capstep" {
            // Read where the index points, checked (the `mcap` crate's own reader slices the
            // file unchecked, and a crafted index made it panic); else from the start.
            return indexed_metadata(log, idx.offset, idx.length)
                .or_else(|| metadata_before_damage(log))
                .ok_or(RecordError::BadMetadataIndex {
                    offset: idx.offset,
                    length: idx.length,
                });
        }
    }
    Ok(BTreeMap::new())
}

/// The metadata record at `offset` (`length` bytes, opcode and length prefix included), if it is
/// one, within the file.
fn indexed_metadata(log: &[u8], offset: u64, length: u64) -> Option<BTreeMap<String, String>> {
    let start = usize::try_from(offset).ok()?;
    let end = start.checked_add(usize::try_from(length).ok()?)?;
    let (&opcode, rest) = log.get(start..end)?.split_first()?;
    match mcap::parse_record(opcode, rest.get(8..)?).ok()? {
        mcap::records::Record::Metadata(m) if m.name == "capstep" => Some(m.metadata),
        _ => None,
    }
}

/// Segments merged into one log ([`merge_segments`]).
#[derive(Debug)]
pub struct Merged {
    /// The log.
    pub log: Vec<u8>,
    /// Per damaged segment: its index, and what stopped the reading.
    pub damaged: Vec<(usize, RecordError)>,
}

/// One log of the segments of a run ([`segments`]): every topic's messages, segment after
/// segment, each segment read up to its damage (the segment of a recorder killed while writing
/// ends early), with the metadata of the first segment that has readable metadata. Returns the
/// merged log and what was damaged.
///
/// # Errors
/// The merged log cannot be written.
pub fn merge_segments(segments: &[Vec<u8>]) -> Result<Merged, RecordError> {
    struct CopyTopics<'a> {
        from: &'a [u8],
        to: &'a mut McapLog<std::io::Cursor<Vec<u8>>>,
        channels: &'a BTreeMap<&'static str, Channel>,
        damage: Option<RecordError>,
        err: Option<RecordError>,
    }
    impl capstep_msg::topics::TopicVisitor for CopyTopics<'_> {
        fn visit<T: TopicMessage>(&mut self, topic: &Topic<T>) {
            let Some(&ch) = self.channels.get(topic.spec.name) else {
                return;
            };
            let (msgs, damage) = read_topic_until_damage(self.from, topic);
            self.damage = self.damage.take().or(damage);
            for m in msgs {
                if let Err(e) = self.to.write(ch, &m.msg, m.log_time_ns) {
                    self.err = self.err.take().or(Some(e));
                }
            }
        }
    }
    struct Channels<'a> {
        log: &'a mut McapLog<std::io::Cursor<Vec<u8>>>,
        channels: BTreeMap<&'static str, Channel>,
        err: Option<RecordError>,
    }
    impl capstep_msg::topics::TopicVisitor for Channels<'_> {
        fn visit<T: TopicMessage>(&mut self, topic: &Topic<T>) {
            match self.log.add_topic(topic) {
                Ok(c) => {
                    self.channels.insert(topic.spec.name, c);
                }
                Err(e) => self.err = self.err.take().or(Some(e)),
            }
        }
    }
    let metadata = segments
        .iter()
        .find_map(|s| read_metadata(s).ok())
        .unwrap_or_default();
    // Each segment's times come back on the stack's clock, whatever its own base (a restarted
    // recorder takes the realtime clock anew); the merged log has the first readable one.
    let base = segments
        .iter()
        .find_map(|s| read_time_base(s).ok())
        .unwrap_or(TimeBase { unix_ns_at_zero: 0 });
    let mut log = McapLog::create(std::io::Cursor::new(Vec::new()), &metadata, base)?;
    let mut add = Channels {
        log: &mut log,
        channels: BTreeMap::new(),
        err: None,
    };
    capstep_msg::topics::visit_all(&mut add);
    if let Some(e) = add.err {
        return Err(e);
    }
    let channels = add.channels;
    let mut damaged = Vec::new();
    for (i, s) in segments.iter().enumerate() {
        let mut copy = CopyTopics {
            from: s,
            to: &mut log,
            channels: &channels,
            damage: None,
            err: None,
        };
        capstep_msg::topics::visit_all(&mut copy);
        if let Some(e) = copy.err {
            return Err(e);
        }
        if let Some(d) = copy.damage {
            damaged.push((i, d));
        }
    }
    Ok(Merged {
        log: log.finish()?.into_inner(),
        damaged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstep_msg::topics::{PLAN_PATTERN, SENSORS_IMU, SERVO_STATUS};
    use capstep_msg::{Header, Imu, PatternPlan};
    use std::io::Cursor;

    fn imu(seq: u64) -> Imu {
        Imu {
            header: Header {
                tick: seq * 10,
                stamp_ns: 1_000 + seq,
                seq,
            },
            gyro: [seq as f64 * 0.5, -1.0, 2.0],
            accel: [0.0, 0.0, 9.81],
        }
    }

    #[test]
    fn written_messages_read_back_with_their_times_and_metadata() {
        let mut meta = BTreeMap::new();
        meta.insert("profile".to_string(), "test".to_string());
        let base = TimeBase::LOCKSTEP;
        let mut log = McapLog::create(Cursor::new(Vec::new()), &meta, base).expect("create");
        let ch_imu = log.add_topic(&SENSORS_IMU).expect("imu");
        let ch_plan = log.add_topic(&PLAN_PATTERN).expect("plan");
        let _status = log.add_topic(&SERVO_STATUS).expect("status");
        for s in 1..=50 {
            log.write(ch_imu, &imu(s), 5_000 + s).expect("write");
            if s % 5 == 0 {
                let mut p = PatternPlan::default();
                p.header.seq = s / 5;
                p.jerk[0][3] = s as f64;
                log.write(ch_plan, &p, 5_000 + s).expect("write");
            }
            if s == 25 {
                log.flush_chunk().expect("chunk");
            }
        }
        let bytes = log.finish().expect("finish").into_inner();
        let imus = read_topic(&bytes, &SENSORS_IMU).expect("read imu");
        assert_eq!(imus.len(), 50);
        for (i, l) in imus.iter().enumerate() {
            let s = i as u64 + 1;
            assert_eq!(l.msg, imu(s));
            assert_eq!(l.log_time_ns, 5_000 + s);
        }
        // In the file, both times are on the Unix epoch; the reader takes the base off again.
        assert_eq!(read_time_base(&bytes).expect("base"), base);
        let raw: Vec<_> = mcap::MessageStream::new(&bytes)
            .expect("stream")
            .map(|m| m.expect("message"))
            .filter(|m| m.channel.topic == SENSORS_IMU.spec.name)
            .collect();
        assert_eq!(raw.len(), 50);
        assert_eq!(raw[0].log_time, base.unix_ns_at_zero + 5_001);
        assert_eq!(raw[0].publish_time, base.unix_ns_at_zero + 1_001);
        let plans = read_topic(&bytes, &PLAN_PATTERN).expect("read plans");
        assert_eq!(plans.len(), 10);
        assert_eq!(plans[9].msg.jerk[0][3], 50.0);
        // A topic with a channel and no message reads as empty; the metadata comes back.
        assert!(
            read_topic(&bytes, &SERVO_STATUS)
                .expect("status")
                .is_empty()
        );
        assert_eq!(
            read_metadata(&bytes)
                .expect("meta")
                .get("profile")
                .map(String::as_str),
            Some("test")
        );
    }

    /// The log of 50 IMU samples and 10 plans, a chunk closed after the 25th, written inline or
    /// by a worker, whose steps end every `step` samples.
    fn fifty_samples(worker: bool, step: u64) -> Vec<u8> {
        let base = TimeBase {
            unix_ns_at_zero: 1_700_000_000_000_000_000,
        };
        let mut log =
            McapLog::create(Cursor::new(Vec::new()), &BTreeMap::new(), base).expect("log");
        let ch_imu = log.add_topic(&SENSORS_IMU).expect("imu");
        let ch_plan = log.add_topic(&PLAN_PATTERN).expect("plan");
        let mut w = worker.then(|| LogWorker::spawn(log));
        let mut inline = if w.is_none() {
            Some(McapLog::create(Cursor::new(Vec::new()), &BTreeMap::new(), base).expect("log"))
        } else {
            None
        };
        if let Some(l) = inline.as_mut() {
            l.add_topic(&SENSORS_IMU).expect("imu");
            l.add_topic(&PLAN_PATTERN).expect("plan");
        }
        for s in 1..=50 {
            let mut p = PatternPlan::default();
            p.header.seq = s / 5;
            match (w.as_mut(), inline.as_mut()) {
                (Some(w), _) => {
                    w.write(ch_imu, &imu(s), 5_000 + s);
                    if s % 5 == 0 {
                        w.write(ch_plan, &p, 5_000 + s);
                    }
                    w.write_raw(ch_plan, &[1, 2, 3], 5_000 + s, 7);
                    if s % step == 0 {
                        w.end_step().expect("step");
                    }
                    if s == 25 {
                        w.flush_chunk().expect("chunk");
                    }
                }
                (None, Some(l)) => {
                    l.write(ch_imu, &imu(s), 5_000 + s).expect("write");
                    if s % 5 == 0 {
                        l.write(ch_plan, &p, 5_000 + s).expect("write");
                    }
                    l.write_raw(ch_plan, &[1, 2, 3], 5_000 + s, 7)
                        .expect("write");
                    if s == 25 {
                        l.flush_chunk().expect("chunk");
                    }
                }
                _ => unreachable!(),
            }
        }
        match (w, inline) {
            (Some(w), _) => w.finish().expect("finish").into_inner(),
            (None, Some(l)) => l.finish().expect("finish").into_inner(),
            _ => unreachable!(),
        }
    }

    #[test]
    fn a_worker_writes_the_log_byte_for_byte_as_the_log_itself() {
        let inline = fifty_samples(false, 1);
        for step in [1, 3, 50] {
            assert_eq!(fifty_samples(true, step), inline, "steps of {step}");
        }
        assert_eq!(read_topic(&inline, &SENSORS_IMU).expect("imu").len(), 50);
    }

    /// An output that holds `limit` bytes at most.
    struct Failing {
        out: Cursor<Vec<u8>>,
        limit: u64,
    }

    impl std::io::Write for Failing {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            if self.out.position() + b.len() as u64 > self.limit {
                return Err(std::io::Error::other("disk full"));
            }
            self.out.write(b)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl std::io::Seek for Failing {
        fn seek(&mut self, to: std::io::SeekFrom) -> std::io::Result<u64> {
            self.out.seek(to)
        }
    }

    #[test]
    fn a_worker_that_cannot_write_says_why_at_the_next_hand_over() {
        let out = Failing {
            out: Cursor::new(Vec::new()),
            limit: 8192,
        };
        let mut log = McapLog::create(out, &BTreeMap::new(), TimeBase::LOCKSTEP).expect("header");
        let ch = log.add_topic(&SENSORS_IMU).expect("imu");
        let mut w = LogWorker::spawn(log);
        let mut failed = None;
        for s in 0..2000 {
            w.write_raw(ch, &[7; 200], s, s);
            if let Err(e) = w.flush_chunk() {
                failed = Some((s, e));
                break;
            }
        }
        let (s, e) = failed.expect("the full disk is reported");
        assert!(s < 100, "reported at step {s}");
        // The output's own error, under the MCAP library's.
        let mut chain = vec![e.to_string()];
        let mut source = std::error::Error::source(&e);
        while let Some(s) = source {
            chain.push(s.to_string());
            source = s.source();
        }
        assert!(chain.iter().any(|m| m.contains("disk full")), "{chain:?}");
    }

    #[test]
    fn a_topic_missing_from_the_log_is_an_error() {
        let mut log = McapLog::create(
            Cursor::new(Vec::new()),
            &BTreeMap::new(),
            TimeBase::LOCKSTEP,
        )
        .expect("create");
        log.add_topic(&SENSORS_IMU).expect("imu");
        let bytes = log.finish().expect("finish").into_inner();
        assert!(matches!(
            read_topic(&bytes, &PLAN_PATTERN),
            Err(RecordError::NoChannel(_))
        ));
    }

    #[test]
    fn segments_are_named_beside_the_first_and_merge_up_to_their_damage() {
        let p = std::path::Path::new("/x/run.mcap");
        assert_eq!(segment_path(p, 0), p);
        assert_eq!(segment_path(p, 2), std::path::Path::new("/x/run.2.mcap"));
        // A restarted recorder reads the realtime clock anew: each segment has its own base.
        let segment = |from: u64, to: u64, cut: bool| {
            let base = TimeBase {
                unix_ns_at_zero: 1_800_000_000_000_000_000 + from,
            };
            let mut log = McapLog::create(std::io::Cursor::new(Vec::new()), &BTreeMap::new(), base)
                .expect("log");
            let ch = log.add_topic(&SERVO_STATUS).expect("channel");
            for k in from..to {
                let mut m = capstep_msg::ServoStatus::default();
                m.header.tick = k;
                m.header.seq = k;
                log.write(ch, &m, k).expect("write");
                if k % 100 == 0 {
                    log.flush_chunk().expect("chunk");
                }
            }
            let mut bytes = log.finish().expect("finish").into_inner();
            if cut {
                // Killed while writing: the summary and the last chunk are gone.
                bytes.truncate(bytes.len() * 3 / 4);
            }
            bytes
        };
        let merged =
            merge_segments(&[segment(1, 500, true), segment(700, 900, false)]).expect("merged");
        assert_eq!(merged.damaged.len(), 1);
        assert_eq!(merged.damaged[0].0, 0);
        let got = read_topic(&merged.log, &SERVO_STATUS).expect("read");
        assert!(
            got.iter().all(|m| m.log_time_ns == m.msg.header.tick),
            "times kept"
        );
        let ticks: Vec<u64> = got.iter().map(|m| m.msg.header.tick).collect();
        let cut = ticks
            .iter()
            .position(|&t| t >= 700)
            .expect("the second segment");
        assert!(cut >= 100, "the first segment up to its damage: {cut}");
        assert_eq!(ticks[..cut], (1..=cut as u64).collect::<Vec<_>>()[..]);
        assert_eq!(ticks[cut..], (700..900).collect::<Vec<_>>()[..]);
    }

    #[test]
    fn a_crafted_record_length_inside_a_chunk_is_refused_not_allocated() {
        // Found by `capstep-fuzz mcap`: a zstd chunk whose first record claims 2^60 bytes made
        // the `mcap` crate's message stream try to allocate them (and abort the process).
        let mut log = mcap::MAGIC.to_vec();
        let record = |log: &mut Vec<u8>, op: u8, body: &[u8]| {
            log.push(op);
            log.extend_from_slice(&(body.len() as u64).to_le_bytes());
            log.extend_from_slice(body);
        };
        let mut header = Vec::new();
        for text in ["ros2", "fuzz"] {
            header.extend_from_slice(&(text.len() as u32).to_le_bytes());
            header.extend_from_slice(text.as_bytes());
        }
        record(&mut log, 0x01, &header);
        let mut inner = vec![0x05];
        inner.extend_from_slice(&(1u64 << 60).to_le_bytes());
        let packed = zstd::encode_all(&inner[..], 3).expect("zstd");
        let mut chunk = Vec::new();
        chunk.extend_from_slice(&0u64.to_le_bytes()); // start time
        chunk.extend_from_slice(&0u64.to_le_bytes()); // end time
        chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes()); // uncompressed size
        chunk.extend_from_slice(&0u32.to_le_bytes()); // crc
        chunk.extend_from_slice(&4u32.to_le_bytes());
        chunk.extend_from_slice(b"zstd");
        chunk.extend_from_slice(&(packed.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&packed);
        record(&mut log, 0x06, &chunk);
        log.extend_from_slice(mcap::MAGIC);
        assert!(read_messages(&log, &SERVO_STATUS).is_err());
        let (msgs, damage) = read_topic_until_damage(&log, &SERVO_STATUS);
        assert!(msgs.is_empty());
        assert!(damage.is_some());
    }

    #[test]
    fn a_metadata_index_pointing_anywhere_is_checked() {
        // Found by `capstep-fuzz mcap`: a summary whose metadata index pointed at a record cut
        // short made the `mcap` crate's metadata reader panic on a slice.
        let mut meta = BTreeMap::new();
        meta.insert("k".to_string(), "v".to_string());
        let log = McapLog::create(Cursor::new(Vec::new()), &meta, TimeBase::LOCKSTEP)
            .expect("log")
            .finish()
            .expect("finish")
            .into_inner();
        assert_eq!(
            read_metadata(&log)
                .expect("metadata")
                .get("k")
                .map(String::as_str),
            Some("v")
        );
        let idx = mcap::Summary::read(&log)
            .expect("summary")
            .expect("a summary")
            .metadata_indexes[0]
            .clone();
        for (offset, length) in [
            (idx.offset, 3),
            (idx.offset, 1 << 40),
            (u64::MAX, idx.length),
        ] {
            assert_eq!(indexed_metadata(&log, offset, length), None);
        }
        assert!(indexed_metadata(&log, idx.offset, idx.length).is_some());
    }
}
