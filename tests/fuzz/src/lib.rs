//! Fuzzing on the stable toolchain. Each target feeds generated and mutated inputs to a parser of
//! data from outside a process (CAN frames into can-io, CDR samples, TOML files, MCAP logs) and
//! counts the panics; a target that panics has found a defect, which then becomes a regression
//! test. Inputs start from valid examples (the shipped files, encoded samples, a recorded log)
//! and are mutated as coverage-blind fuzzers do: bit flips, interesting values, insertions,
//! deletions, duplications, splices and truncations, from a seeded generator, so that a run is
//! repeatable.

use std::panic::{AssertUnwindSafe, catch_unwind};

mod targets;

pub use targets::TARGETS;

/// A fuzz target: its seeds and what it does with one input.
pub struct Target {
    /// Its name on the command line.
    pub name: &'static str,
    /// What it exercises.
    pub about: &'static str,
    /// Valid example inputs to mutate.
    pub seeds: fn() -> Vec<Vec<u8>>,
    /// Runs one input (any result but a panic is fine).
    pub run: fn(&[u8]),
}

/// The outcome of a run of one target.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Report {
    /// Target.
    pub target: &'static str,
    /// Inputs run.
    pub inputs: u64,
    /// Inputs that panicked.
    pub crashes: u64,
    /// The first crashing input and its panic message.
    pub first_crash: Option<(Vec<u8>, String)>,
}

/// xorshift64*: small, fast and repeatable from its seed.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from `seed` (any value).
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// A number below `n` (0 for `n` = 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }
}

const INTERESTING: [u8; 10] = [0, 1, 0x7f, 0x80, 0xff, b'=', b'"', b'[', b'\n', b'.'];
/// Longest input generated \[bytes\]: memory stays bounded.
const MAX_INPUT: usize = 1 << 16;

/// One mutated input from `seeds`.
pub fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut v = seeds
        .get(rng.below(seeds.len()))
        .cloned()
        .unwrap_or_default();
    for _ in 0..1 + rng.below(8) {
        let n = v.len();
        match rng.below(9) {
            0 if n > 0 => {
                let i = rng.below(n);
                v[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                v[i] = INTERESTING[rng.below(INTERESTING.len())];
            }
            2 if n > 0 => {
                let i = rng.below(n);
                v[i] = rng.next_u64() as u8;
            }
            3 => {
                let i = rng.below(n + 1);
                let k = 1 + rng.below(16);
                let bytes: Vec<u8> = (0..k).map(|_| rng.next_u64() as u8).collect();
                v.splice(i..i, bytes);
            }
            4 if n > 0 => {
                let i = rng.below(n);
                let k = 1 + rng.below((n - i).min(64));
                v.drain(i..i + k);
            }
            5 if n > 0 => {
                let i = rng.below(n);
                let k = 1 + rng.below((n - i).min(64));
                let copy = v[i..i + k].to_vec();
                let at = rng.below(n + 1);
                v.splice(at..at, copy);
            }
            6 => {
                // Splice with another seed.
                let other = &seeds[rng.below(seeds.len())];
                let cut = rng.below(n + 1);
                let from = rng.below(other.len() + 1);
                v.truncate(cut);
                v.extend_from_slice(&other[from..]);
            }
            7 => v.truncate(rng.below(n + 1)),
            _ if n >= 8 => {
                // An integer field set to an extreme.
                let i = rng.below(n - 7);
                let x = [0u64, u64::MAX, u64::MAX / 2 + 1, 1 << 32, 255][rng.below(5)];
                v[i..i + 8].copy_from_slice(&x.to_le_bytes());
            }
            _ => {}
        }
        v.truncate(MAX_INPUT);
    }
    v
}

/// Runs `target` on `inputs` inputs from `seed`: the seeds themselves first, then mutations. A
/// panic is caught and counted (the process's panic hook still reports it; the command silences
/// it).
pub fn fuzz(target: &Target, inputs: u64, seed: u64) -> Report {
    let seeds = (target.seeds)();
    let mut rng = Rng::new(seed);
    let mut report = Report {
        target: target.name,
        inputs: 0,
        crashes: 0,
        first_crash: None,
    };
    for k in 0..inputs {
        let input = match seeds.get(k as usize) {
            Some(s) => s.clone(),
            None => mutate(&mut rng, &seeds),
        };
        report.inputs += 1;
        if let Err(payload) = catch_unwind(AssertUnwindSafe(|| (target.run)(&input))) {
            report.crashes += 1;
            if report.first_crash.is_none() {
                let msg = payload
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                report.first_crash = Some((input, msg));
            }
        }
    }
    report
}

/// [`fuzz`] on `jobs` threads: thread `j` runs its share of the `inputs` from seed `seed + j`,
/// so a run is the union of `jobs` single-threaded runs, each repeatable on its own. The report
/// sums them and keeps the first crash of the lowest seed.
pub fn fuzz_jobs(target: &Target, inputs: u64, seed: u64, jobs: u64) -> Report {
    let jobs = jobs.clamp(1, inputs.max(1));
    let reports: Vec<Report> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..jobs)
            .map(|j| {
                let share = inputs / jobs + u64::from(j < inputs % jobs);
                s.spawn(move || fuzz(target, share, seed.wrapping_add(j)))
            })
            .collect();
        // `fuzz` catches every panic of the target, so a job thread cannot panic.
        handles.into_iter().filter_map(|h| h.join().ok()).collect()
    });
    let mut total = Report {
        target: target.name,
        inputs: 0,
        crashes: 0,
        first_crash: None,
    };
    for r in reports {
        total.inputs += r.inputs;
        total.crashes += r.crashes;
        if total.first_crash.is_none() {
            total.first_crash = r.first_crash;
        }
    }
    total
}

/// The target named `name`.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}
