//! capstep's bus: typed publish/subscribe over iceoryx2 shared memory for the topics of
//! [`capstep_msg::topics`], with one isolated iceoryx2 configuration per launch or test.
//!
//! - [`BusConfig`] names a private iceoryx2 world (a file prefix in `/dev/shm` and a root
//!   directory for the service descriptions). A launch creates one and hands it to its children
//!   through the environment ([`BusConfig::to_env`] / [`BusConfig::from_env`]); every test makes its
//!   own, so tests run in parallel without seeing each other, and [`BusConfig::remove_files`] leaves
//!   nothing behind.
//! - [`Bus`] is one iceoryx2 node. Creating it removes the resources of nodes whose process died
//!   (a restart after `kill -9` works).
//! - [`Publisher`] stamps each sample's sequence number; [`Subscriber`] rejects non-finite and
//!   out-of-range samples (the type's [`capstep_msg::InRange`]) and counts them and the gaps.
//! - [`Periodic`] runs a loop on absolute deadlines and counts the periods it missed.

pub mod diagnostics;
mod driver;

pub use driver::{
    BusTransport, DriverOptions, ENV_WAKE, MonotonicClock, TRIGGER_WAIT_NS, run_node,
    wake_on_triggers_from_env,
};

use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use capstep_msg::Header;
use capstep_msg::topics::{Topic, TopicMessage, TopicSpec};
pub use capstep_node::{Gate, ReceiveStats, TICK_NS};
use iceoryx2::config::Config;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::prelude::*;
use iceoryx2_bb_system_types::file_name::FileName;
use iceoryx2_bb_system_types::path::Path as IoxPath;

/// Environment variable carrying the bus prefix from the launcher to its processes.
pub const ENV_PREFIX: &str = "CAPSTEP_BUS_PREFIX";
/// Environment variable carrying the bus root directory.
pub const ENV_ROOT: &str = "CAPSTEP_BUS_ROOT";
/// Environment variable carrying the bus epoch: the monotonic time of tick 0 \[ns\].
pub const ENV_EPOCH: &str = "CAPSTEP_BUS_EPOCH_NS";
/// The file in a group's output directory that names its bus ([`BusConfig::write_env_file`]).
pub const ENV_FILE: &str = "bus.env";
/// Environment variable naming the file a node creates once it is set up (the launcher waits for
/// it before starting the next process, when the profile asks).
pub const ENV_READY_FILE: &str = "CAPSTEP_READY_FILE";

/// The exit status of process `name` for what its run gave, a failure said in one line: 0; 2 when
/// `usage` says the failure is a bad command line, file or environment; 1 otherwise.
pub fn exit_status<E: std::fmt::Display>(
    name: &str,
    result: Result<(), E>,
    usage: impl Fn(&E) -> bool,
) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{name}: {e}");
            if usage(&e) {
                std::process::ExitCode::from(2)
            } else {
                std::process::ExitCode::FAILURE
            }
        }
    }
}

/// The shell of a node whose only option is `[--params FILE.toml]`: reads the walking parameters
/// (the defaults without the option), opens the bus named by the environment as `name` and runs
/// `run` on it. Failures are one line on stderr: exit 2 for a bad command line, parameter file or
/// environment, 1 when the run fails.
pub fn run_with_walking_params<E: std::fmt::Display>(
    name: &str,
    args: &[String],
    run: impl FnOnce(&Bus, &BusConfig, &capstep_config::params::WalkingParams) -> Result<(), E>,
) -> std::process::ExitCode {
    use std::process::ExitCode;
    let walking = match args {
        [] => capstep_config::params::WalkingParams::paper(),
        [flag, file] if flag == "--params" => match walking_params_file(file) {
            Ok(p) => p,
            Err(e) => {
                tracing::error!("{name}: {e}");
                return ExitCode::from(2);
            }
        },
        _ => {
            tracing::error!("{name}: usage: {name} [--params FILE.toml]");
            return ExitCode::from(2);
        }
    };
    let Some(cfg) = BusConfig::from_env() else {
        tracing::error!("{name}: no bus in the environment: start it with capstep launch");
        return ExitCode::from(2);
    };
    let bus = match Bus::open(&cfg, name) {
        Ok(b) => b,
        Err(e) => {
            tracing::error!("{name}: {e}");
            return ExitCode::FAILURE;
        }
    };
    exit_status(name, run(&bus, &cfg, &walking), |_| false)
}

/// Why a walking-parameter file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ParamFileError {
    /// It cannot be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// What the system said.
        source: std::io::Error,
    },
    /// A key is unknown or a value out of its range (the message names the key and the range).
    #[error("{path}: {source}")]
    Param {
        /// The file.
        path: String,
        /// What is wrong.
        source: capstep_config::params::ParamError,
    },
}

/// Why SCHED_FIFO was not applied.
#[derive(Debug, thiserror::Error)]
#[error("SCHED_FIFO {priority}: {message}")]
pub struct RealtimeError {
    /// The priority asked for.
    pub priority: u8,
    /// What the system said.
    pub message: String,
}

/// The walking parameters of a process's `--params FILE.toml`: a walking-parameter file whose
/// missing keys keep the values of `common/config/walking.toml`. The error names the file and,
/// for a bad value, the key and its allowed range.
pub fn walking_params_file(
    path: &str,
) -> Result<capstep_config::params::WalkingParams, ParamFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| ParamFileError::Read {
        path: path.to_string(),
        source,
    })?;
    capstep_config::params::WalkingParams::with_overrides_str(&text).map_err(|source| {
        ParamFileError::Param {
            path: path.to_string(),
            source,
        }
    })
}

/// Tells the launcher that this process is set up (its ports exist), if it asked. Best effort: a
/// failure to write is reported through `tracing` and the launcher's wait runs into its timeout.
pub fn signal_ready() {
    if let Ok(path) = std::env::var(ENV_READY_FILE)
        && let Err(e) = std::fs::write(&path, b"ready\n")
    {
        tracing::warn!("capstep: ready file {path}: {e}");
    }
}

/// Environment variable with the number of times the launcher restarted the process before this
/// start (absent or 0 at the first start).
pub const ENV_RESTARTS: &str = "CAPSTEP_RESTARTS";

/// How many times the launcher restarted this process before ([`ENV_RESTARTS`]; 0 outside a
/// launch).
pub fn restarts_from_env() -> u32 {
    std::env::var(ENV_RESTARTS)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// Environment variable carrying a process's real-time priority from its launch profile.
pub const ENV_RT_PRIORITY: &str = "CAPSTEP_RT_PRIORITY";

/// What [`realtime_setup`] could apply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeReport {
    /// Memory locked (no page faults on the hot path).
    pub memory_locked: bool,
    /// SCHED_FIFO at this priority, if it was granted.
    pub fifo_priority: Option<u8>,
}

/// Best-effort real-time setup of the calling thread for priority `priority` (1..=99; 0 does
/// nothing): lock the process's memory and switch the thread to SCHED_FIFO. What the system does
/// not permit is reported through `tracing` and skipped, so nothing needs privileges to run.
pub fn realtime_setup(priority: u8) -> RealtimeReport {
    let mut report = RealtimeReport {
        memory_locked: false,
        fifo_priority: None,
    };
    if priority == 0 {
        return report;
    }
    use rustix::mm::{MlockAllFlags, mlockall};
    // Pages are locked as they are touched (ONFAULT) rather than all at once: populating every
    // mapping of the one executable (the simulator's library included) and of the bus held a
    // restarted process up for about 250 ms before its first step.
    match mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE | MlockAllFlags::ONFAULT) {
        Ok(()) => report.memory_locked = true,
        Err(e) => tracing::warn!("capstep: memory not locked: {e}"),
    }
    match set_thread_fifo(priority) {
        Ok(()) => report.fifo_priority = Some(priority),
        Err(e) => tracing::warn!("capstep: not granted: {e}"),
    }
    report
}

/// Switches the calling thread to SCHED_FIFO at `priority` (1..=99).
///
/// # Errors
/// [`RealtimeError`]: the system does not permit it.
pub fn set_thread_fifo(priority: u8) -> Result<(), RealtimeError> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    };
    let err = |message: String| RealtimeError { priority, message };
    let value =
        ThreadPriorityValue::try_from(priority.clamp(1, 99)).map_err(|e| err(e.to_string()))?;
    thread_priority::set_thread_priority_and_policy(
        thread_priority::thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| err(format!("{e:?}")))
}

/// [`realtime_setup`] with the priority the launcher passed, if any.
pub fn realtime_setup_from_env() -> RealtimeReport {
    let priority = std::env::var(ENV_RT_PRIORITY)
        .ok()
        .and_then(|p| p.parse().ok())
        .unwrap_or(0);
    realtime_setup(priority)
}

/// Where iceoryx2's shared-memory files live.
pub const SHM_DIR: &str = "/dev/shm";

/// Why a bus operation failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The configuration is malformed (prefix or root not usable as iceoryx2 names).
    #[error("bus configuration: {0}")]
    Config(String),
    /// The iceoryx2 node could not be created.
    #[error("bus node {name}: {message}")]
    Node {
        /// Node name.
        name: String,
        /// What iceoryx2 said.
        message: String,
    },
    /// A topic's service could not be opened or created (for example a payload type that does not
    /// match the one the service was created with).
    #[error("topic {topic}: {message}")]
    Service {
        /// Topic name.
        topic: &'static str,
        /// What iceoryx2 said.
        message: String,
    },
    /// A publisher or subscriber could not be created.
    #[error("topic {topic}: port: {message}")]
    Port {
        /// Topic name.
        topic: &'static str,
        /// What iceoryx2 said.
        message: String,
    },
    /// Sending or receiving failed.
    #[error("topic {topic}: {message}")]
    Transfer {
        /// Topic name.
        topic: &'static str,
        /// What iceoryx2 said.
        message: String,
    },
    /// A channel outside the topic table (a virtual CAN bus) failed.
    #[error("channel {name}: {message}")]
    Channel {
        /// Channel name.
        name: String,
        /// What iceoryx2 said.
        message: String,
    },
    /// Files of the bus could not be removed.
    #[error("removing bus files: {0}")]
    Cleanup(String),
}

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// A private iceoryx2 world: the prefix of its shared-memory files and its root directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusConfig {
    prefix: String,
    root: PathBuf,
    epoch_ns: u64,
}

impl BusConfig {
    /// A configuration no other process or test uses: `tag`, the process id and a counter.
    pub fn isolated(tag: &str) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        // Short: iceoryx2 builds socket paths from the root and the prefix, and a Unix socket
        // path has at most 107 bytes.
        let tag: String = tag
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .take(12)
            .collect();
        // The root's name is not predictable (another user cannot prepare it beforehand), and
        // `create_private_root` makes it with no access for others.
        let unguessable = {
            use std::hash::{BuildHasher, Hasher};
            let mut h = std::collections::hash_map::RandomState::new().build_hasher();
            h.write_u64(monotonic_ns());
            h.finish() as u32
        };
        Self {
            prefix: format!("capstep_{tag}_{pid}_{n}_"),
            // In memory (tmpfs), as the shared memory is: iceoryx2 fsyncs each file it writes
            // into the root (a port, a service), which on a disk costs milliseconds each, while
            // the recorder fills the disk's journal, and held a restarted process up by most of
            // its 100 ms.
            root: Path::new(SHM_DIR).join(format!("cs-{tag}-{pid}-{n}-{unguessable:08x}")),
            epoch_ns: monotonic_ns(),
        }
    }

    /// The configuration a launcher passed in the environment, if any.
    pub fn from_env() -> Option<Self> {
        Self::from_lookup(|k| std::env::var(k).ok())
    }

    /// The configuration described by the variables of [`BusConfig::to_env`], looked up by `var`.
    pub fn from_lookup(var: impl Fn(&str) -> Option<String>) -> Option<Self> {
        let prefix = var(ENV_PREFIX)?;
        let root = var(ENV_ROOT)?;
        let epoch_ns = var(ENV_EPOCH)?.parse().ok()?;
        Some(Self {
            prefix,
            root: PathBuf::from(root),
            epoch_ns,
        })
    }

    /// The variables that make a child process join this bus.
    pub fn to_env(&self) -> [(&'static str, String); 3] {
        [
            (ENV_PREFIX, self.prefix.clone()),
            (ENV_ROOT, self.root.display().to_string()),
            (ENV_EPOCH, self.epoch_ns.to_string()),
        ]
    }

    /// Writes [`BusConfig::to_env`] as `DIR/bus.env` ([`ENV_FILE`]), one `export NAME=VALUE` per
    /// line: what another process of the user (`capstep teleop DIR`, or a shell that sources it)
    /// joins a running group with.
    ///
    /// # Errors
    /// [`BusError::Config`]: the file cannot be written.
    pub fn write_env_file(&self, dir: &std::path::Path) -> Result<PathBuf, BusError> {
        let text: String = self
            .to_env()
            .iter()
            .map(|(k, v)| format!("export {k}={v}\n"))
            .collect();
        let path = dir.join(ENV_FILE);
        // Written aside and renamed: a reader finds no file or the whole of it.
        let aside = dir.join(format!(".{ENV_FILE}.{}", std::process::id()));
        std::fs::write(&aside, text)
            .and_then(|()| std::fs::rename(&aside, &path))
            .map_err(|e| BusError::Config(format!("{}: {e}", path.display())))?;
        Ok(path)
    }

    /// The bus of the group whose output directory is `dir` ([`BusConfig::write_env_file`]), if
    /// it still runs: its root directory exists.
    ///
    /// # Errors
    /// [`BusError::Config`]: no such file, a variable is missing, or the group has ended.
    pub fn read_env_file(dir: &std::path::Path) -> Result<Self, BusError> {
        let path = dir.join(ENV_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| {
            BusError::Config(format!(
                "{}: {e} (is a group running there?)",
                path.display()
            ))
        })?;
        let vars: std::collections::HashMap<&str, &str> = text
            .lines()
            .filter_map(|l| l.trim().strip_prefix("export ")?.split_once('='))
            .collect();
        let cfg = Self::from_lookup(|k| vars.get(k).map(|v| v.to_string())).ok_or_else(|| {
            BusError::Config(format!(
                "{}: needs {ENV_PREFIX}, {ENV_ROOT} and {ENV_EPOCH} (an integer)",
                path.display()
            ))
        })?;
        if !cfg.root.is_dir() {
            return Err(BusError::Config(format!(
                "{}: the group has ended (its bus {} is gone)",
                path.display(),
                cfg.root.display()
            )));
        }
        Ok(cfg)
    }

    /// Monotonic time of tick 0 \[ns\]: every process of the bus counts ticks from it.
    pub fn epoch_ns(&self) -> u64 {
        self.epoch_ns
    }

    /// The bus tick now.
    pub fn tick_now(&self) -> u64 {
        monotonic_ns().saturating_sub(self.epoch_ns) / TICK_NS
    }

    /// The same bus with tick `tick` at monotonic time `at_ns`: a replay uses it to let the ticks
    /// of a log run on as bus time.
    pub fn with_tick_at(mut self, tick: u64, at_ns: u64) -> Self {
        self.epoch_ns = at_ns.saturating_sub(tick.saturating_mul(TICK_NS));
        self
    }

    /// File prefix in `/dev/shm`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Root directory of the service and node descriptions.
    pub fn root(&self) -> &std::path::Path {
        &self.root
    }

    /// The iceoryx2 configuration.
    pub fn iceoryx(&self) -> Result<Config, BusError> {
        let mut cfg = Config::default();
        cfg.global.prefix = FileName::new(self.prefix.as_bytes())
            .map_err(|e| BusError::Config(format!("prefix {:?}: {e:?}", self.prefix)))?;
        // iceoryx2 wants the root as a directory path with a trailing separator.
        let root = format!("{}/", self.root.display());
        cfg.global.set_root_path(
            &IoxPath::new(root.as_bytes())
                .map_err(|e| BusError::Config(format!("root {root:?}: {e:?}")))?,
        );
        cfg.global.node.cleanup_dead_nodes_on_creation = true;
        cfg.global.node.cleanup_dead_nodes_on_destruction = true;
        Ok(cfg)
    }

    /// Writes this bus's iceoryx2 configuration as `DIR/config/iceoryx2.toml`, where the `iox2`
    /// tool (iceoryx2-cli of the same version) looks when run in `DIR`: `cd DIR && iox2 service
    /// list` then lists this bus's services.
    pub fn write_iox2_config(&self, dir: &std::path::Path) -> Result<PathBuf, BusError> {
        let text =
            toml::to_string(&self.iceoryx()?).map_err(|e| BusError::Config(e.to_string()))?;
        let path = dir.join("config").join("iceoryx2.toml");
        std::fs::create_dir_all(dir.join("config"))
            .and_then(|_| std::fs::write(&path, text))
            .map_err(|e| BusError::Config(format!("{}: {e}", path.display())))?;
        Ok(path)
    }

    /// Files of this bus now in `/dev/shm`.
    pub fn shm_files(&self) -> Vec<PathBuf> {
        let Ok(dir) = std::fs::read_dir(SHM_DIR) else {
            return Vec::new();
        };
        dir.filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with(&self.prefix))
            .map(|e| e.path())
            .collect()
    }

    /// Creates the bus's root directory, readable and writable by this user only (0700); fails if
    /// it exists already (it must be this launch's own).
    ///
    /// # Errors
    /// [`BusError::Config`]: the directory exists or cannot be made.
    pub fn create_private_root(&self) -> Result<(), BusError> {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new()
            .mode(0o700)
            .create(&self.root)
            .map_err(|e| BusError::Config(format!("bus root {}: {e}", self.root.display())))
    }

    /// Takes group and world access away from this bus's shared-memory files. iceoryx2 0.10
    /// creates its global management segment (a node counter) readable and writable by everyone;
    /// the processes of a launch all run as one user and need no more than the owner's access.
    ///
    /// # Errors
    /// [`BusError::Config`]: a file's mode cannot be changed.
    pub fn restrict_shm_files(&self) -> Result<(), BusError> {
        use std::os::unix::fs::PermissionsExt;
        for f in self.shm_files() {
            let meta = match std::fs::metadata(&f) {
                Ok(m) => m,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => return Err(BusError::Config(format!("{}: {e}", f.display()))),
            };
            let mode = meta.permissions().mode();
            if mode & 0o077 != 0 {
                std::fs::set_permissions(&f, std::fs::Permissions::from_mode(mode & 0o700))
                    .map_err(|e| BusError::Config(format!("{}: {e}", f.display())))?;
            }
        }
        Ok(())
    }

    /// Whether a process of this bus still runs (an iceoryx2 node of it is alive).
    ///
    /// # Errors
    /// [`BusError::Config`]: the nodes cannot be listed.
    pub fn has_live_nodes(&self) -> Result<bool, BusError> {
        let cfg = self.iceoryx()?;
        let mut alive = false;
        Node::<ipc::Service>::list(&cfg, |state| {
            alive |= matches!(state, NodeState::Alive(_));
            if alive {
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        })
        .map_err(|e| BusError::Config(format!("listing the bus's nodes: {e:?}")))?;
        Ok(alive)
    }

    /// Removes everything this bus left in `/dev/shm` and its root directory. Call it when no
    /// process of the bus runs any more; returns how many shared-memory files were removed.
    pub fn remove_files(&self) -> Result<usize, BusError> {
        let files = self.shm_files();
        for f in &files {
            match std::fs::remove_file(f) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(BusError::Cleanup(format!("{}: {e}", f.display()))),
            }
        }
        match std::fs::remove_dir_all(&self.root) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(BusError::Cleanup(format!("{}: {e}", self.root.display()))),
        }
        Ok(files.len())
    }
}

/// Removes the bus's files when dropped, also while unwinding from a panic. Owned by whoever
/// created the bus (the launcher, a test); declare it before the [`Bus`] values so that it is
/// dropped after them.
#[derive(Debug)]
pub struct BusFilesGuard(BusConfig);

impl BusFilesGuard {
    /// Takes charge of removing the files of `config`.
    pub fn new(config: &BusConfig) -> Self {
        Self(config.clone())
    }
}

impl Drop for BusFilesGuard {
    fn drop(&mut self) {
        // Nothing to report to in a destructor; a failure leaves files that the next start of a
        // bus with another prefix does not see.
        let _ = self.0.remove_files();
    }
}

/// The system's monotonic clock (CLOCK_MONOTONIC) \[ns\], the stamp of every sample: one epoch for
/// all processes of the machine, so stamps of different processes compare.
pub fn monotonic_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64
}

/// The Unix time at which [`monotonic_ns`] read zero \[ns\], from the realtime clock now: what turns
/// a stamp into wall time for viewers (a log's time base).
pub fn unix_ns_at_monotonic_zero() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Realtime);
    let unix = (t.tv_sec as u64) * 1_000_000_000 + t.tv_nsec as u64;
    unix.saturating_sub(monotonic_ns())
}

/// Whether this process was asked to stop (SIGINT or SIGTERM), as seen by any of the bus's waits.
static TERMINATION_REQUESTED: AtomicBool = AtomicBool::new(false);

/// One participant of the bus (an iceoryx2 node).
pub struct Bus {
    node: Node<ipc::Service>,
    name: String,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bus")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl Bus {
    /// Joins the bus of `config` as node `name`; resources of dead nodes are cleaned first.
    pub fn open(config: &BusConfig, name: &str) -> Result<Self, BusError> {
        let cfg = config.iceoryx()?;
        let node_err = |message: String| BusError::Node {
            name: name.to_string(),
            message,
        };
        let node_name: NodeName = name.try_into().map_err(|e| node_err(format!("{e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&cfg)
            .create::<ipc::Service>()
            .map_err(|e| node_err(format!("{e:?}")))?;
        Ok(Self {
            node,
            name: name.to_string(),
        })
    }

    /// Node name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Sleeps for `timeout`; false once the process was asked to stop (SIGINT or SIGTERM, which
    /// iceoryx2 catches), so that a loop can end and close its files. It stays false from then
    /// on, also when the request was seen by a wait set ([`Channel::wait_any`]): iceoryx2 hands
    /// a caught signal to the first one who asks.
    pub fn wait(&self, timeout: Duration) -> bool {
        if TERMINATION_REQUESTED.load(Ordering::Relaxed) {
            return false;
        }
        let running = self.node.wait(timeout).is_ok();
        if !running {
            TERMINATION_REQUESTED.store(true, Ordering::Relaxed);
        }
        running
    }

    fn service<T: TopicMessage>(
        &self,
        spec: &TopicSpec,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        BusError,
    > {
        let err = |message: String| BusError::Service {
            topic: spec.name,
            message,
        };
        let name: ServiceName = spec.name.try_into().map_err(|e| err(format!("{e:?}")))?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .history_size(spec.history)
            .subscriber_max_buffer_size(spec.recorder_buffer)
            .max_publishers(spec.max_publishers)
            .max_subscribers(spec.max_subscribers)
            .open_or_create()
            .map_err(|e| err(format!("{e:?}")))
    }

    /// The event service on which `spec`'s publishers announce their samples.
    fn events(
        &self,
        spec: &TopicSpec,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, BusError> {
        let err = |message: String| BusError::Service {
            topic: spec.name,
            message,
        };
        let name: ServiceName = format!("{}#event", spec.name)
            .as_str()
            .try_into()
            .map_err(|e| err(format!("{e:?}")))?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(spec.max_publishers)
            .max_listeners(spec.max_subscribers)
            .open_or_create()
            .map_err(|e| err(format!("{e:?}")))
    }

    /// Wakes on the samples published on the topic `spec` (a node's trigger input).
    pub fn listener(&self, spec: &TopicSpec) -> Result<TopicListener, BusError> {
        let inner = self
            .events(spec)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::Port {
                topic: spec.name,
                message: format!("{e:?}"),
            })?;
        Ok(TopicListener {
            inner,
            topic: spec.name,
        })
    }

    /// A publisher on `topic`.
    pub fn publisher<T: TopicMessage>(&self, topic: &Topic<T>) -> Result<Publisher<T>, BusError> {
        let spec = topic.spec;
        let service = self.service::<T>(&spec)?;
        let inner = service
            .publisher_builder()
            .create()
            .map_err(|e| BusError::Port {
                topic: spec.name,
                message: match e {
                    PublisherCreateError::ExceedsMaxSupportedPublishers => format!(
                        "already has its {} publisher{} (another process writes it)",
                        spec.max_publishers,
                        if spec.max_publishers == 1 { "" } else { "s" }
                    ),
                    e => format!("{e:?}"),
                },
            })?;
        let notifier = self
            .events(&spec)?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::Port {
                topic: spec.name,
                message: format!("{e:?}"),
            })?;
        Ok(Publisher {
            inner,
            service,
            notifier,
            spec,
            seq: 0,
        })
    }

    /// A subscriber on `topic` with the topic's ordinary buffer.
    pub fn subscriber<T: TopicMessage>(&self, topic: &Topic<T>) -> Result<Subscriber<T>, BusError> {
        self.subscriber_with_buffer(topic, topic.spec.buffer)
    }

    /// A subscriber that buffers as much as the service allows (the recorder's).
    pub fn recording_subscriber<T: TopicMessage>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Subscriber<T>, BusError> {
        self.subscriber_with_buffer(topic, topic.spec.recorder_buffer)
    }

    /// A subscriber that buffers `buffer` samples (at most the service's recorder buffer).
    ///
    /// # Errors
    /// [`BusError`]: the service or the port cannot be made.
    pub fn subscriber_with_buffer<T: TopicMessage>(
        &self,
        topic: &Topic<T>,
        buffer: usize,
    ) -> Result<Subscriber<T>, BusError> {
        let spec = topic.spec;
        let service = self.service::<T>(&spec)?;
        let inner = service
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| BusError::Port {
                topic: spec.name,
                message: format!("{e:?}"),
            })?;
        Ok(Subscriber {
            inner,
            spec,
            gate: Gate::default(),
            epoch_ns: 0,
        })
    }
}

/// A many-to-many channel outside the topic table, such as a virtual CAN bus: every port sends and
/// receives, and sees what every port sends (its own samples included; the payload says who sent
/// it). A full receive queue drops its oldest sample.
pub struct Channel<T: ZeroCopySend + Copy + Debug + 'static> {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>,
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>,
    /// Every send is also announced on the channel's event service, so that a port can sleep in a
    /// wait set until something arrives.
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    name: String,
}

impl<T: ZeroCopySend + Copy + Debug + 'static> std::fmt::Debug for Channel<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Channel")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl<T: ZeroCopySend + Copy + Debug + 'static> Channel<T> {
    fn err(&self, e: impl Debug) -> BusError {
        BusError::Channel {
            name: self.name.clone(),
            message: format!("{e:?}"),
        }
    }

    /// Sends one sample to every port of the channel and wakes the ports waiting on it. Never
    /// blocks.
    pub fn send(&mut self, value: T) -> Result<(), BusError> {
        let sample = self.publisher.loan_uninit().map_err(|e| self.err(e))?;
        sample
            .write_payload(value)
            .send()
            .map_err(|e| self.err(e))?;
        self.notifier.notify().map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Sleeps until a sample was sent on any of `channels` (by any port, its own included) or
    /// `timeout` passed: an iceoryx2 wait set over their event listeners. Returns whether one
    /// was; false also when the process is asked to stop.
    pub fn wait_any(channels: &[&Self], timeout: Duration) -> Result<bool, BusError> {
        let Some(first) = channels.first() else {
            std::thread::sleep(timeout);
            return Ok(false);
        };
        let waitset = WaitSetBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| first.err(e))?;
        let guards = channels
            .iter()
            .map(|c| {
                waitset
                    .attach_notification(&c.listener)
                    .map_err(|e| c.err(e))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut woken = false;
        let result = waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    for (c, g) in channels.iter().zip(&guards) {
                        if id.has_event_from(g) {
                            // Consume the wake-ups, or the wait set would fire again at once.
                            let _ = c.listener.try_wait(|_| {});
                            woken = true;
                        }
                    }
                    CallbackProgression::Continue
                },
                timeout,
            )
            .map_err(|e| first.err(e))?;
        if result == iceoryx2::waitset::WaitSetRunResult::TerminationRequest {
            // Taken from iceoryx2's signal state by this wait: kept for the loop's `Bus::wait`.
            TERMINATION_REQUESTED.store(true, Ordering::Relaxed);
            return Ok(false);
        }
        Ok(woken)
    }

    /// The next sample, if any.
    pub fn receive(&mut self) -> Result<Option<T>, BusError> {
        let sample = self.subscriber.receive().map_err(|e| self.err(e))?;
        Ok(sample.map(|s| *s))
    }

    /// Channel name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

impl Bus {
    /// Joins the many-to-many channel `name` (created by the first port) with a receive queue of
    /// `buffer` samples; at most `max_ports` ports may be connected at once.
    pub fn channel<T: ZeroCopySend + Copy + Debug + 'static>(
        &self,
        name: &str,
        buffer: usize,
        max_ports: usize,
    ) -> Result<Channel<T>, BusError> {
        let err = |e: &dyn Debug| BusError::Channel {
            name: name.to_string(),
            message: format!("{e:?}"),
        };
        let service_name: ServiceName = name.try_into().map_err(|e| err(&e))?;
        let service = self
            .node
            .service_builder(&service_name)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .history_size(0)
            .subscriber_max_buffer_size(buffer)
            .max_publishers(max_ports)
            .max_subscribers(max_ports)
            .open_or_create()
            .map_err(|e| err(&e))?;
        let publisher = service.publisher_builder().create().map_err(|e| err(&e))?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| err(&e))?;
        let event_name: ServiceName = format!("{name}#event")
            .as_str()
            .try_into()
            .map_err(|e| err(&e))?;
        let events = self
            .node
            .service_builder(&event_name)
            .event()
            .max_notifiers(max_ports)
            .max_listeners(max_ports)
            .open_or_create()
            .map_err(|e| err(&e))?;
        let notifier = events.notifier_builder().create().map_err(|e| err(&e))?;
        let listener = events.listener_builder().create().map_err(|e| err(&e))?;
        Ok(Channel {
            publisher,
            subscriber,
            notifier,
            listener,
            name: name.to_string(),
        })
    }
}

/// Wakes when a sample is published on one topic.
pub struct TopicListener {
    pub(crate) inner: iceoryx2::port::listener::Listener<ipc::Service>,
    topic: &'static str,
}

impl std::fmt::Debug for TopicListener {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TopicListener")
            .field("topic", &self.topic)
            .finish_non_exhaustive()
    }
}

impl TopicListener {
    /// Sleeps until a sample was published on the topic since the last wait, or `timeout`
    /// passed; returns whether one was. Announcements already pending return at once.
    pub fn wait(&self, timeout: Duration) -> Result<bool, BusError> {
        match self.inner.timed_wait(|_| {}, timeout) {
            Ok(n) => Ok(n > 0),
            // A signal (the launcher's SIGTERM, say): the caller's loop sees it in `Bus::wait`.
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(BusError::Transfer {
                topic: self.topic,
                message: format!("{e:?}"),
            }),
        }
    }

    /// Forgets the announcements pending now; returns whether there were any.
    pub fn drain(&self) -> Result<bool, BusError> {
        let n = self
            .inner
            .try_wait(|_| {})
            .map_err(|e| BusError::Transfer {
                topic: self.topic,
                message: format!("{e:?}"),
            })?;
        Ok(n > 0)
    }
}

/// Publishes one topic; stamps the header of every sample.
pub struct Publisher<T: TopicMessage> {
    inner: iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>,
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    /// Every sample is also announced on the topic's event service, so that a node whose input
    /// it triggers wakes at once ([`TopicListener`]); with no listener connected it costs nothing.
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    spec: TopicSpec,
    seq: u64,
}

impl<T: TopicMessage> std::fmt::Debug for Publisher<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Publisher")
            .field("topic", &self.spec.name)
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

impl<T: TopicMessage> Publisher<T> {
    /// Sends `msg` for bus tick `tick`, filling its header (tick, monotonic stamp, next sequence
    /// number). Never blocks: a full subscriber loses its oldest sample.
    pub fn publish(&mut self, tick: u64, mut msg: T) -> Result<Header, BusError> {
        self.seq += 1;
        let header = Header {
            tick,
            stamp_ns: monotonic_ns(),
            seq: self.seq,
        };
        *msg.header_mut() = header;
        self.publish_as_is(msg)?;
        Ok(header)
    }

    /// Sends `msg` with its header as it is (replay of recorded samples).
    pub fn publish_as_is(&mut self, msg: T) -> Result<(), BusError> {
        let err = |message: String| BusError::Transfer {
            topic: self.spec.name,
            message,
        };
        let sample = self
            .inner
            .loan_uninit()
            .map_err(|e| err(format!("{e:?}")))?;
        sample
            .write_payload(msg)
            .send()
            .map_err(|e| err(format!("{e:?}")))?;
        self.notifier.notify().map_err(|e| err(format!("{e:?}")))?;
        Ok(())
    }

    /// The topic.
    pub fn spec(&self) -> &TopicSpec {
        &self.spec
    }

    /// Subscribers connected to the topic now.
    pub fn subscriber_count(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }
}

/// Receives one topic; copies samples out, refusing non-finite and out-of-range ones.
pub struct Subscriber<T: TopicMessage> {
    inner: iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>,
    spec: TopicSpec,
    gate: Gate,
    /// Bus epoch, when freshness is checked.
    epoch_ns: u64,
}

impl<T: TopicMessage> std::fmt::Debug for Subscriber<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Subscriber")
            .field("topic", &self.spec.name)
            .field("stats", &self.gate.stats())
            .finish_non_exhaustive()
    }
}

impl<T: TopicMessage> Subscriber<T> {
    /// The next valid sample, if any. Invalid samples are skipped and counted.
    pub fn receive(&mut self) -> Result<Option<T>, BusError> {
        loop {
            let Some(msg) = self.receive_unchecked()? else {
                return Ok(None);
            };
            let now = if self.gate.max_age_ticks.is_some() {
                monotonic_ns().saturating_sub(self.epoch_ns) / TICK_NS
            } else {
                0
            };
            if self.gate.admit(&msg, now) {
                return Ok(Some(msg));
            }
        }
    }

    /// The next sample as it arrived, unchecked (for a driver that passes it through a node
    /// port's own gate).
    pub fn receive_unchecked(&mut self) -> Result<Option<T>, BusError> {
        let sample = self.inner.receive().map_err(|e| BusError::Transfer {
            topic: self.spec.name,
            message: format!("{e:?}"),
        })?;
        Ok(sample.map(|s| *s))
    }

    /// From now on refuse (and count) samples whose tick is more than `ticks` behind the bus
    /// tick of `config`: a value that old must not be acted on.
    pub fn max_age(mut self, config: &BusConfig, ticks: u64) -> Self {
        self.gate.max_age_ticks = Some(ticks);
        self.epoch_ns = config.epoch_ns();
        self
    }

    /// Drains the queue and returns the newest valid sample.
    pub fn latest(&mut self) -> Result<Option<T>, BusError> {
        let mut last = None;
        while let Some(m) = self.receive()? {
            last = Some(m);
        }
        Ok(last)
    }

    /// What it saw so far.
    pub fn stats(&self) -> ReceiveStats {
        self.gate.stats()
    }

    /// The topic.
    pub fn spec(&self) -> &TopicSpec {
        &self.spec
    }
}

/// A loop on absolute deadlines of the system's monotonic clock: period k ends at
/// `epoch + k * period`, whatever the work took, so loops of different processes that share an
/// epoch keep their phase to each other.
#[derive(Debug, Clone)]
pub struct Periodic {
    epoch_ns: u64,
    period_ns: u64,
    next: u64,
    missed: u64,
}

impl Periodic {
    /// A loop whose first period ends one `period` from now.
    pub fn new(period: Duration) -> Self {
        Self::aligned(monotonic_ns(), period)
    }

    /// A loop on the grid `epoch_ns + k * period`, starting with the next deadline after now.
    pub fn aligned(epoch_ns: u64, period: Duration) -> Self {
        let period_ns = (period.as_nanos() as u64).max(1);
        let now = monotonic_ns();
        let next = now.saturating_sub(epoch_ns) / period_ns + 1;
        Self {
            epoch_ns,
            period_ns,
            next,
            missed: 0,
        }
    }

    /// Sleeps until the end of the current period and returns the index k of the period that
    /// ends (its deadline is `epoch + k * period`). If the caller was so late that whole periods
    /// passed, they are skipped and counted in [`Periodic::missed`].
    pub fn wait(&mut self) -> u64 {
        let deadline = self.epoch_ns + self.next * self.period_ns;
        let now = monotonic_ns();
        if now < deadline {
            let ts = rustix::time::Timespec {
                tv_sec: (deadline / 1_000_000_000) as _,
                tv_nsec: (deadline % 1_000_000_000) as _,
            };
            // Interrupted sleeps are retried against the same absolute deadline.
            while rustix::thread::clock_nanosleep_absolute(rustix::thread::ClockId::Monotonic, &ts)
                .is_err()
            {}
        } else {
            let skip = (now - deadline) / self.period_ns;
            self.missed += skip;
            self.next += skip;
        }
        let k = self.next;
        self.next += 1;
        k
    }

    /// The deadline of period `k` on the monotonic clock \[ns\].
    pub fn deadline_ns(&self, k: u64) -> u64 {
        self.epoch_ns + k * self.period_ns
    }

    /// Periods skipped because the loop was late.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// Period.
    pub fn period(&self) -> Duration {
        Duration::from_nanos(self.period_ns)
    }
}
