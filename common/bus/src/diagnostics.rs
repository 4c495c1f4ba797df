//! Diagnostics: every process logs through `tracing`. [`init`] installs the subscriber once per
//! process: human-readable lines on stderr (or a file, [`lines_to`]), filtered by `RUST_LOG`
//! (default `info`), and every
//! event at warn level or above queued for the bus, where the process driver publishes it on the
//! `log` topic ([`publish_pending`]) so that the recorder writes it into the MCAP log beside the
//! data. The queue is bounded and lock-free: logging never blocks a loop, and what does not fit
//! is counted ([`dropped`]).

use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};

use capstep_msg::LogRecord;
use crossbeam_queue::ArrayQueue;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, SubscriberExt};
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

use crate::{BusError, Publisher};

/// Records waiting for the bus.
const QUEUE: usize = 64;

struct Sink {
    node: String,
    queue: ArrayQueue<LogRecord>,
}

static SINK: OnceLock<Sink> = OnceLock::new();
static DROPPED: AtomicU64 = AtomicU64::new(0);

/// The file the lines go to instead of stderr, once a command chose one.
static LINES: OnceLock<Mutex<std::fs::File>> = OnceLock::new();

/// From now on the process's diagnostic lines go to `file` instead of stderr: a command whose
/// terminal shows its own progress (a sweep of many runs) keeps the runs' diagnostics there.
/// Once per process; false if they already go to a file.
pub fn lines_to(file: std::fs::File) -> bool {
    LINES.set(Mutex::new(file)).is_ok()
}

/// Stderr, or the file of [`lines_to`].
struct Lines;

impl std::io::Write for Lines {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match LINES.get() {
            Some(f) => match f.lock() {
                Ok(mut f) => f.write(buf),
                // A writer that panicked holding it: the line is lost, not the process.
                Err(_) => Ok(buf.len()),
            },
            None => std::io::stderr().write(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        match LINES.get() {
            Some(f) => f.lock().map_or(Ok(()), |mut f| f.flush()),
            None => std::io::stderr().flush(),
        }
    }
}

/// Installs the process's `tracing` subscriber (once; later calls do nothing) for the process
/// `node`.
pub fn init(node: &str) {
    let _ = SINK.set(Sink {
        node: node.to_string(),
        queue: ArrayQueue::new(QUEUE),
    });
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let _ = tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(|| Lines)
                // No colours: the lines may go to a file later (`lines_to`).
                .with_ansi(false)
                .with_target(false)
                .with_filter(filter),
        )
        .with(BusLayer)
        .try_init();
}

/// Records the bus could not take because the queue was full.
pub fn dropped() -> u64 {
    DROPPED.load(Ordering::Relaxed)
}

/// Publishes the records queued so far on `publisher` for bus tick `tick`.
///
/// # Errors
/// The publisher's.
pub fn publish_pending(publisher: &mut Publisher<LogRecord>, tick: u64) -> Result<(), BusError> {
    let Some(sink) = SINK.get() else {
        return Ok(());
    };
    while let Some(r) = sink.queue.pop() {
        publisher.publish(tick, r)?;
    }
    Ok(())
}

/// The layer that queues warnings and errors for the bus.
struct BusLayer;

/// An event's message and fields, as one line.
struct Text(String);

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if !self.0.is_empty() {
            self.0.push(' ');
        }
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        } else {
            let _ = write!(self.0, "{}={value:?}", field.name());
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            if !self.0.is_empty() {
                self.0.push(' ');
            }
            self.0.push_str(value);
        } else {
            self.record_debug(field, &value);
        }
    }
}

/// The record level of a `tracing` level.
pub fn level_code(level: &Level) -> u8 {
    match *level {
        Level::TRACE => 1,
        Level::DEBUG => 2,
        Level::INFO => 3,
        Level::WARN => 4,
        Level::ERROR => 5,
    }
}

impl<S: Subscriber> Layer<S> for BusLayer {
    fn on_event(&self, event: &Event<'_>, _: Context<'_, S>) {
        let level = event.metadata().level();
        if *level > Level::WARN {
            return;
        }
        let Some(sink) = SINK.get() else { return };
        let mut text = Text(String::new());
        event.record(&mut text);
        if sink
            .queue
            .push(LogRecord::new(level_code(level), &sink.node, &text.0))
            .is_err()
        {
            DROPPED.fetch_add(1, Ordering::Relaxed);
        }
    }
}
