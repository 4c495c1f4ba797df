//! The viz process: the node under the process driver, sending to a Foxglove WebSocket server (the
//! `foxglove` crate's), which Foxglove's app and any client of the protocol connect to.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use capstep_bus::{Bus, BusConfig, BusError, DriverOptions};
use capstep_common::params::WalkingParams;
use capstep_record::TimeBase;
use crossbeam_queue::ArrayQueue;
use foxglove::websocket::{Capability, Client, ClientChannel, ServerListener};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};

use crate::cmd_vel::{ClientMessage, ENCODINGS};
use crate::node::{VizError, VizNode, VizOptions, VizSink};

/// The default port of the protocol.
pub const DEFAULT_PORT: u16 = 8765;
/// Messages queued per client before its oldest are dropped: a slow viewer loses its own
/// messages, and never holds the node (which sends at most some hundred a second).
pub const CLIENT_BACKLOG: usize = 256;
/// Client messages held between two steps of the node (10 ms; the Teleop panel sends some ten a
/// second): more are lost, and counted.
pub const CLIENT_QUEUE: usize = 64;

/// Why the viz process stopped.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A bad command line.
    #[error("{0}")]
    Usage(String),
    /// The bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The node.
    #[error(transparent)]
    Viz(#[from] VizError),
    /// The walking parameters.
    #[error("{0}")]
    Params(String),
    /// The server could not start.
    #[error("the WebSocket server on {host}:{port}: {why}")]
    Server {
        /// Its host.
        host: String,
        /// Its port.
        port: u16,
        /// What it said.
        why: String,
    },
}

const USAGE: &str =
    "usage: capstep-viz [--port P] [--host H] [--max-rate-hz R] [--params FILE.toml]";

/// The command line's settings.
struct Settings {
    host: String,
    port: u16,
    options: VizOptions,
    /// Whose `[drive]` limits the clients' velocity commands are checked against.
    params: WalkingParams,
}

/// The settings of a command line.
fn parse(cli: &[String]) -> Result<Settings, RunError> {
    let usage = |why: &str| RunError::Usage(format!("{why}; {USAGE}"));
    let (mut host, mut port, mut options) =
        ("127.0.0.1".to_string(), DEFAULT_PORT, VizOptions::default());
    let mut params = WalkingParams::paper();
    let mut args = cli.iter();
    while let Some(a) = args.next() {
        let mut value = |what: &str| {
            args.next()
                .cloned()
                .ok_or_else(|| usage(&format!("{a} needs {what}")))
        };
        match a.as_str() {
            "--host" => host = value("a host")?,
            "--port" => {
                port = value("a port")?
                    .parse()
                    .map_err(|_| usage("--port needs a port in [0, 65535]"))?;
            }
            "--max-rate-hz" => {
                options.max_rate_hz = value("a rate")?
                    .parse()
                    .map_err(|_| usage("--max-rate-hz needs a rate in (0, 1000] Hz"))?;
            }
            "--params" => {
                params = capstep_bus::walking_params_file(&value("a file")?)
                    .map_err(|e| RunError::Params(e.to_string()))?;
            }
            other => return Err(usage(&format!("unexpected argument {other}"))),
        }
    }
    Ok(Settings {
        host,
        port,
        options,
        params,
    })
}

/// What clients publish, from the server's threads to the node.
struct FromClients {
    queue: ArrayQueue<ClientMessage>,
    lost: AtomicU64,
}

impl ServerListener for FromClients {
    fn on_message_data(&self, _: Client, channel: &ClientChannel, payload: &[u8]) {
        let m = ClientMessage {
            topic: channel.topic.clone(),
            encoding: channel.encoding.clone(),
            schema_name: channel.schema_name.clone(),
            payload: payload.to_vec(),
        };
        if self.queue.push(m).is_err() {
            self.lost.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The server's channels.
struct Server {
    channels: Vec<Arc<RawChannel>>,
    clients: Arc<FromClients>,
}

impl VizSink for Server {
    fn open(&mut self, topic: &str, schema_name: &str, schema: &str) -> Result<usize, VizError> {
        let channel = ChannelBuilder::new(topic)
            .message_encoding("cdr")
            .schema(Schema::new(
                schema_name,
                "ros2msg",
                schema.as_bytes().to_vec(),
            ))
            .build_raw()
            .map_err(|e| VizError::Channel {
                topic: topic.to_string(),
                why: e.to_string(),
            })?;
        self.channels.push(channel);
        Ok(self.channels.len() - 1)
    }

    fn send(&mut self, channel: usize, data: &[u8], unix_ns: u64) {
        if let Some(c) = self.channels.get(channel) {
            c.log_with_meta(data, PartialMetadata::with_log_time(unix_ns));
        }
    }

    fn take_client_messages(&mut self, into: &mut Vec<ClientMessage>) -> u64 {
        while let Some(m) = self.clients.queue.pop() {
            into.push(m);
        }
        self.clients.lost.swap(0, Ordering::Relaxed)
    }
}

fn run(cli: &[String]) -> Result<(), RunError> {
    let Settings {
        host,
        port,
        options,
        params,
    } = parse(cli)?;
    let cfg = BusConfig::from_env().ok_or_else(|| {
        RunError::Usage("no bus in the environment: start it with capstep launch".into())
    })?;
    let bus = Bus::open(&cfg, "viz")?;
    let clients = Arc::new(FromClients {
        queue: ArrayQueue::new(CLIENT_QUEUE),
        lost: AtomicU64::new(0),
    });
    let server = WebSocketServer::new()
        .name("capstep")
        // Clients may publish (the Teleop panel's Twist on /cmd_vel, the only topic taken).
        .capabilities([Capability::ClientPublish])
        .supported_encodings(ENCODINGS)
        .listener(clients.clone())
        .bind(host.clone(), port)
        .message_backlog_size(CLIENT_BACKLOG)
        .start_blocking()
        .map_err(|e| RunError::Server {
            host: host.clone(),
            port,
            why: e.to_string(),
        })?;
    tracing::info!("viz: serving on ws://{host}:{}", server.port());
    let base = TimeBase {
        unix_ns_at_zero: capstep_bus::unix_ns_at_monotonic_zero(),
    };
    let node = VizNode::new(
        Server {
            channels: Vec::new(),
            clients,
        },
        base,
        options,
        &params,
    )?;
    let node = capstep_bus::run_node(&bus, &cfg, node, DriverOptions::default())?;
    // The clients are told the server is going (a graceful close), not left hanging.
    let _ = server.stop();
    for r in node.report() {
        match serde_json::to_string(&r) {
            Ok(line) => println!("{line}"),
            Err(e) => tracing::error!("viz: report: {e}"),
        }
    }
    Ok(())
}

/// The viz process's command line: `[--port P] [--host H] [--max-rate-hz R] [--params FILE]`.
pub fn main_from_args(args: &[String]) -> ExitCode {
    capstep_bus::exit_status("viz", run(args), |e| {
        matches!(e, RunError::Usage(_) | RunError::Params(_))
    })
}
