//! The recorder: subscribes to every topic of the table (nothing per topic written here) and
//! mirrors it to an MCAP log.
//!
//! It never slows a publisher: its subscribers use the service's largest buffer with safe
//! overflow, so when it falls behind it loses its own oldest samples, and the sequence numbers
//! tell how many ([`TopicReport::missing`]).

use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use capstep_bus::{Bus, BusConfig, BusError, ReceiveStats, Subscriber, monotonic_ns};
use capstep_msg::topics::{self, Topic, TopicMessage, TopicVisitor};
use capstep_record::{Channel, McapLog, RecordError};
use serde::Serialize;

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    /// A subscription failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// Writing the log failed.
    #[error(transparent)]
    Record(#[from] RecordError),
}

/// Environment variable naming the launch profile file, which the recorder stores in the log.
pub const PROFILE_FILE_ENV: &str = "CAPSTEP_PROFILE_FILE";

/// What was recorded of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TopicReport {
    /// Topic.
    pub topic: &'static str,
    /// Samples written.
    pub recorded: u64,
    /// Samples lost according to the sequence numbers.
    pub missing: u64,
    /// Samples refused as non-finite.
    pub rejected: u64,
}

trait Drain<W: Write + Seek> {
    fn drain(&mut self, log: &mut McapLog<W>) -> Result<usize, RecorderError>;
    fn report(&self) -> TopicReport;
}

struct TopicDrain<T: TopicMessage> {
    sub: Subscriber<T>,
    channel: Channel,
}

impl<T: TopicMessage, W: Write + Seek> Drain<W> for TopicDrain<T> {
    fn drain(&mut self, log: &mut McapLog<W>) -> Result<usize, RecorderError> {
        let mut n = 0;
        while let Some(msg) = self.sub.receive()? {
            log.write(self.channel, &msg, monotonic_ns())?;
            n += 1;
        }
        Ok(n)
    }

    fn report(&self) -> TopicReport {
        let ReceiveStats {
            accepted,
            rejected_non_finite,
            rejected_out_of_range,
            missing,
            rejected_stale,
        } = self.sub.stats();
        TopicReport {
            topic: self.sub.spec().name,
            recorded: accepted,
            missing,
            rejected: rejected_non_finite + rejected_out_of_range + rejected_stale,
        }
    }
}

/// Records every topic of the bus into one log.
pub struct Recorder<W: Write + Seek> {
    log: McapLog<W>,
    drains: Vec<Box<dyn Drain<W>>>,
}

impl<W: Write + Seek> std::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("topics", &self.drains.len())
            .finish_non_exhaustive()
    }
}

struct Subscribe<'a, W: Write + Seek> {
    bus: &'a Bus,
    log: &'a mut McapLog<W>,
    drains: Vec<Box<dyn Drain<W>>>,
    error: Option<RecorderError>,
}

impl<W: Write + Seek + 'static> TopicVisitor for Subscribe<'_, W> {
    fn visit<T: TopicMessage>(&mut self, topic: &Topic<T>) {
        if self.error.is_some() {
            return;
        }
        let made = self
            .bus
            .recording_subscriber(topic)
            .map_err(RecorderError::from)
            .and_then(|sub| Ok((sub, self.log.add_topic(topic)?)));
        match made {
            Ok((sub, channel)) => self.drains.push(Box::new(TopicDrain { sub, channel })),
            Err(e) => self.error = Some(e),
        }
    }
}

impl<W: Write + Seek + 'static> Recorder<W> {
    /// Subscribes to every topic on `bus` and starts the log on `out` with `metadata`.
    pub fn new(
        bus: &Bus,
        out: W,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, RecorderError> {
        let mut log = McapLog::create(out, metadata)?;
        let mut v = Subscribe {
            bus,
            log: &mut log,
            drains: Vec::new(),
            error: None,
        };
        topics::visit_all(&mut v);
        if let Some(e) = v.error {
            return Err(e);
        }
        let drains = v.drains;
        Ok(Self { log, drains })
    }

    /// Writes everything that arrived; returns how many samples.
    pub fn poll(&mut self) -> Result<usize, RecorderError> {
        let mut n = 0;
        for d in &mut self.drains {
            n += d.drain(&mut self.log)?;
        }
        Ok(n)
    }

    /// Closes the current chunk, so that everything so far survives a crash.
    pub fn flush_chunk(&mut self) -> Result<(), RecorderError> {
        Ok(self.log.flush_chunk()?)
    }

    /// Per-topic counts so far.
    pub fn report(&self) -> Vec<TopicReport> {
        self.drains.iter().map(|d| d.report()).collect()
    }

    /// Drains once more, writes the summary and returns the per-topic counts and the output.
    pub fn finish(mut self) -> Result<(Vec<TopicReport>, W), RecorderError> {
        self.poll()?;
        let report = self.report();
        Ok((report, self.log.finish()?))
    }
}

/// How often the recorder drains its subscribers.
const POLL: Duration = Duration::from_millis(5);
/// How often it closes an MCAP chunk: the most a `kill -9` can lose.
const CHUNK: Duration = Duration::from_secs(1);

fn run(cli: &[String]) -> Result<(), String> {
    let mut out = None;
    let mut meta = BTreeMap::new();
    let mut args = cli.iter().cloned();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = Some(args.next().ok_or("--out needs a file")?),
            "--meta" => {
                let kv = args.next().ok_or("--meta needs KEY=VALUE")?;
                let (k, v) = kv.split_once('=').ok_or("--meta needs KEY=VALUE")?;
                // KEY=@FILE: the value is the file's text (a configuration too long for a
                // command line).
                let v = match v.strip_prefix('@') {
                    Some(path) => std::fs::read_to_string(path)
                        .map_err(|e| format!("--meta {k}: {path}: {e}"))?,
                    None => v.to_string(),
                };
                meta.insert(k.to_string(), v);
            }
            other => return Err(format!("unexpected argument {other}")),
        }
    }
    let out =
        out.ok_or("usage: capstep-recorder --out FILE.mcap [--meta KEY=VALUE|KEY=@FILE ...]")?;
    let cfg =
        BusConfig::from_env().ok_or("no bus in the environment: start it with capstep launch")?;
    meta.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    // The configuration of the run: the walking parameters and the launch profile.
    meta.insert(
        "walking_toml".into(),
        capstep_common::params::DEFAULT_WALKING_TOML.into(),
    );
    if let Ok(path) = std::env::var(PROFILE_FILE_ENV) {
        match std::fs::read_to_string(&path) {
            Ok(text) => {
                meta.insert("profile_toml".into(), text);
            }
            Err(e) => tracing::warn!("recorder: profile {path}: {e}"),
        }
    }
    let bus = Bus::open(&cfg, "recorder").map_err(|e| e.to_string())?;
    let file = std::fs::File::create(&out).map_err(|e| format!("{out}: {e}"))?;
    let mut rec =
        Recorder::new(&bus, std::io::BufWriter::new(file), &meta).map_err(|e| e.to_string())?;
    capstep_bus::signal_ready();
    let mut last_chunk = Instant::now();
    while bus.wait(POLL) {
        rec.poll().map_err(|e| e.to_string())?;
        if last_chunk.elapsed() >= CHUNK {
            rec.flush_chunk().map_err(|e| e.to_string())?;
            last_chunk = Instant::now();
        }
    }
    let (report, _) = rec.finish().map_err(|e| e.to_string())?;
    for r in report {
        println!("{}", serde_json::to_string(&r).map_err(|e| e.to_string())?);
    }
    Ok(())
}

/// The recorder's command line: `--out FILE.mcap [--meta KEY=VALUE|KEY=@FILE ...]`.
pub fn main_from_args(args: &[String]) -> ExitCode {
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("recorder: {e}");
            ExitCode::FAILURE
        }
    }
}
