//! Emulated CPU contention: a SCHED_FIFO 99 thread on every CPU that spins for a share of the time
//! in bursts, as a hypervisor that takes the CPUs away would (no loop of the group, whatever its
//! priority, runs during a burst). `CAPSTEP_STEAL=F` makes every launch run one for its whole
//! length and count F in its steal ([`crate::supervisor::launcher::LaunchReport::steal`]), so that a machine
//! without steal shows what a loaded one does, the real-time tests' judgement included.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The environment variable of [`Contention::from_env`]: the share of every CPU taken, 0 to
/// [`MAX_SHARE`].
pub const ENV_STEAL: &str = "CAPSTEP_STEAL";
/// The largest share taken: above it the machine would hardly run the launcher itself.
pub const MAX_SHARE: f64 = 0.9;
/// The bursts of [`ENV_STEAL`]: 1.5 to 4.5 ms, the stalls of a shared virtual machine.
pub const VM_BURSTS: Bursts = Bursts {
    shortest: Duration::from_micros(1500),
    longest: Duration::from_micros(4500),
};

/// How long the bursts last: drawn evenly between the two (a fixed length would beat with the
/// 1 ms ticks).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bursts {
    /// The shortest burst.
    pub shortest: Duration,
    /// The longest burst.
    pub longest: Duration,
}

/// Contention that could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ContentionError {
    /// The share is not a number in (0, [`MAX_SHARE`]].
    #[error("{what}: {value} is not a share of the CPU in (0, {MAX_SHARE}]")]
    Share {
        /// Where the share came from.
        what: String,
        /// What was given.
        value: String,
    },
    /// A thread could not take its CPU at SCHED_FIFO 99: it would not take the CPU from a
    /// real-time group, and the steal counted for it would be false.
    #[error("emulated steal needs SCHED_FIFO 99 and CPU affinity: {0}")]
    NotGranted(String),
    /// The bursts are empty or the wrong way round.
    #[error(
        "bursts of {shortest:?} to {longest:?}: the shortest must be above 0 and not above the longest"
    )]
    Bursts {
        /// The shortest burst.
        shortest: Duration,
        /// The longest burst.
        longest: Duration,
    },
}

/// Running contention; it ends when dropped.
#[derive(Debug)]
pub struct Contention {
    share: f64,
    stop: Arc<AtomicBool>,
    /// CPU time the threads spent [ns].
    spent_ns: Arc<AtomicU64>,
    threads: Vec<JoinHandle<()>>,
}

impl Contention {
    /// Takes `share` of every CPU in `bursts`, once every thread is pinned to its CPU at
    /// SCHED_FIFO 99.
    ///
    /// # Errors
    /// [`ContentionError`]: the share or the bursts are out of range, or a thread could not be
    /// pinned or raised (then none runs).
    pub fn start(share: f64, bursts: Bursts) -> Result<Self, ContentionError> {
        if !(share > 0.0 && share <= MAX_SHARE) {
            return Err(ContentionError::Share {
                what: "the share".into(),
                value: share.to_string(),
            });
        }
        if bursts.shortest.is_zero() || bursts.shortest > bursts.longest {
            return Err(ContentionError::Bursts {
                shortest: bursts.shortest,
                longest: bursts.longest,
            });
        }
        let stop = Arc::new(AtomicBool::new(false));
        let spent_ns = Arc::new(AtomicU64::new(0));
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let threads = (0..cores)
            .map(|cpu| {
                let (stop, spent, ready) = (stop.clone(), spent_ns.clone(), ready_tx.clone());
                std::thread::spawn(move || {
                    let set_up = take_cpu(cpu);
                    let ok = set_up.is_ok();
                    let _ = ready.send(set_up);
                    if ok {
                        burn(cpu, share, bursts, &stop, &spent);
                    }
                })
            })
            .collect();
        let contention = Contention {
            share,
            stop,
            spent_ns,
            threads,
        };
        // Dropped on an error: the threads that did start stop.
        for _ in 0..cores {
            match ready.recv() {
                Ok(Ok(())) => {}
                Ok(Err(why)) => return Err(ContentionError::NotGranted(why)),
                Err(_) => return Err(ContentionError::NotGranted("a thread ended".into())),
            }
        }
        Ok(contention)
    }

    /// The contention [`ENV_STEAL`] asks for, with [`VM_BURSTS`]; None when it is unset or 0.
    ///
    /// # Errors
    /// [`ContentionError::Share`]: the variable is not a share in [0, [`MAX_SHARE`]].
    pub fn from_env() -> Result<Option<Self>, ContentionError> {
        let Ok(value) = std::env::var(ENV_STEAL) else {
            return Ok(None);
        };
        match value.trim().parse::<f64>() {
            Ok(0.0) => Ok(None),
            Ok(s) if s > 0.0 && s <= MAX_SHARE => Self::start(s, VM_BURSTS).map(Some),
            _ => Err(ContentionError::Share {
                what: ENV_STEAL.into(),
                value,
            }),
        }
    }

    /// The share of every CPU taken.
    pub fn share(&self) -> f64 {
        self.share
    }

    /// The CPU time the threads have spent so far (up to a burst behind).
    pub fn cpu_time(&self) -> Duration {
        Duration::from_nanos(self.spent_ns.load(Ordering::Relaxed))
    }
}

impl Drop for Contention {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Pins the calling thread to `cpu` at SCHED_FIFO 99.
fn take_cpu(cpu: usize) -> Result<(), String> {
    let mut set = rustix::thread::CpuSet::new();
    set.set(cpu);
    rustix::thread::sched_setaffinity(None, &set).map_err(|e| format!("CPU {cpu}: {e}"))?;
    capstep_bus::set_thread_fifo(99).map_err(|e| format!("CPU {cpu}: {e}"))
}

/// One CPU's thread: a burst, then a sleep that makes the burst `share` of the time.
fn burn(cpu: usize, share: f64, bursts: Bursts, stop: &AtomicBool, spent_ns: &AtomicU64) {
    let span = (bursts.longest - bursts.shortest).as_nanos() as u64 + 1;
    // A cheap generator seeded per CPU, so that the CPUs' bursts do not line up.
    let mut x = 0x9e37_79b9_u64 + cpu as u64;
    let mut last_ns = 0;
    while !stop.load(Ordering::Relaxed) {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let busy = bursts.shortest + Duration::from_nanos(x % span);
        let t = Instant::now();
        while t.elapsed() < busy {
            std::hint::spin_loop();
        }
        std::thread::sleep(busy.mul_f64((1.0 - share) / share));
        let cpu_time = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
        let ns = cpu_time.tv_sec as u64 * 1_000_000_000 + cpu_time.tv_nsec as u64;
        spent_ns.fetch_add(ns.saturating_sub(last_ns), Ordering::Relaxed);
        last_ns = ns;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_and_bursts_out_of_range_are_refused() {
        for s in [0.0, -0.1, 0.95, f64::NAN] {
            assert!(
                matches!(
                    Contention::start(s, VM_BURSTS),
                    Err(ContentionError::Share { .. })
                ),
                "{s}"
            );
        }
        let backwards = Bursts {
            shortest: Duration::from_millis(5),
            longest: Duration::from_millis(1),
        };
        assert!(matches!(
            Contention::start(0.2, backwards),
            Err(ContentionError::Bursts { .. })
        ));
    }

    #[test]
    fn the_threads_take_their_share_and_stop_when_dropped() {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
        let t0 = Instant::now();
        let c = match Contention::start(0.3, VM_BURSTS) {
            Ok(c) => c,
            Err(ContentionError::NotGranted(why)) => {
                // Refused on a machine without real-time scheduling, as it must be.
                eprintln!("SKIPPED: no SCHED_FIFO here ({why}); the refusal is what was checked");
                return;
            }
            Err(e) => panic!("{e}"),
        };
        std::thread::sleep(Duration::from_millis(900));
        let taken = c.cpu_time().as_secs_f64() / (t0.elapsed().as_secs_f64() * cores);
        // At SCHED_FIFO 99 the bursts run as asked; the sleeps may run late by a little (the
        // share then comes out lower), never early.
        assert!((0.22..0.33).contains(&taken), "took {taken:.3} of the CPUs");
        let stopped = {
            let spent = c.spent_ns.clone();
            drop(c);
            spent
        };
        let after = stopped.load(Ordering::Relaxed);
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(
            stopped.load(Ordering::Relaxed),
            after,
            "no burst after the drop"
        );
    }
}
