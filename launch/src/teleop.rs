//! `capstep teleop DIR`: drives a running group from the terminal with velocity commands on
//! `plan/walk`.
//!
//! The keys change the command by steps of a sixth of its `[drive]` limit and hold it there:
//! `w`/`s` (or up/down) forward and back, `a`/`d` sideways, `q`/`e` (or left/right) turning,
//! space or `x` stop, `Ctrl-C`, `Ctrl-D` or the end of the input quit with a stop. The command is
//! repeated well within `drive.command_timeout_s`, so pattern-gen holds it while this process
//! runs and stops the robot when it dies. When no key has come for `--quiet` seconds the command
//! drops to a stop: a terminal left alone does not drive the robot on. The current command, and
//! the one pattern-gen follows, stay on screen.
//!
//! The pure part ([`Teleop`], [`KeyReader`]) is separate from the terminal and the bus ([`run`]).

use std::io::{Read, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use capstep_bus::{Bus, BusConfig, BusError};
use capstep_common::footstep::{VelocityCommand, Walk};
use capstep_common::params::{DriveParams, WalkingParams};
use capstep_msg::topics::{PLAN_PATTERN, PLAN_WALK};
use capstep_msg::{WALK_IDS_TELEOP, next_walk_id, walk_message};

/// Steps a limit is divided into: six key presses from standing to the largest speed.
pub const KEY_STEPS: f64 = 6.0;
/// How often the command is repeated, as a share of `drive.command_timeout_s`.
const REPEAT_SHARE: f64 = 0.25;
/// How often the loop looks at the keys, the bus and the clock.
const POLL: Duration = Duration::from_millis(20);

/// What a key asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// Faster forward (or slower backward).
    Forward,
    /// Faster backward.
    Back,
    /// Faster to the left.
    Left,
    /// Faster to the right.
    Right,
    /// Faster counter-clockwise.
    TurnLeft,
    /// Faster clockwise.
    TurnRight,
    /// Every speed to zero.
    Stop,
    /// Stop and leave.
    Quit,
}

/// Turns the terminal's bytes into keys: letters, and the arrows' escape sequences
/// (`ESC [ A` .. `ESC [ D`). Other bytes are ignored.
#[derive(Debug, Default)]
pub struct KeyReader {
    /// Bytes of an escape sequence read so far.
    escape: Vec<u8>,
}

impl KeyReader {
    /// The key `byte` completes, if any.
    pub fn push(&mut self, byte: u8) -> Option<Key> {
        if !self.escape.is_empty() {
            self.escape.push(byte);
            return match self.escape.as_slice() {
                [0x1b, b'['] | [0x1b, b'O'] => None,
                [0x1b, b'[' | b'O', last] => {
                    let key = match last {
                        b'A' => Some(Key::Forward),
                        b'B' => Some(Key::Back),
                        b'C' => Some(Key::TurnRight),
                        b'D' => Some(Key::TurnLeft),
                        _ => None,
                    };
                    self.escape.clear();
                    key
                }
                _ => {
                    // Not a sequence this reads: the byte after the escape is a key of its own.
                    self.escape.clear();
                    self.push(byte)
                }
            };
        }
        match byte {
            0x1b => {
                self.escape.push(byte);
                None
            }
            b'w' | b'W' => Some(Key::Forward),
            b's' | b'S' => Some(Key::Back),
            b'a' | b'A' => Some(Key::Left),
            b'd' | b'D' => Some(Key::Right),
            b'q' | b'Q' => Some(Key::TurnLeft),
            b'e' | b'E' => Some(Key::TurnRight),
            b' ' | b'x' | b'X' => Some(Key::Stop),
            // Ctrl-C and Ctrl-D, which a raw terminal delivers as bytes.
            0x03 | 0x04 => Some(Key::Quit),
            _ => None,
        }
    }
}

/// The command a teleop session holds, and when it last heard a key.
#[derive(Debug, Clone)]
pub struct Teleop {
    drive: DriveParams,
    /// Key steps of each axis (forward, leftward, counter-clockwise), within +-[`KEY_STEPS`].
    notches: [i32; 3],
    quiet: Duration,
    last_key: Instant,
}

/// What [`Teleop::poll`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Poll {
    /// Nothing changed.
    Same,
    /// The terminal was quiet too long: the command dropped to a stop.
    Quiet,
}

impl Teleop {
    /// A session standing still, within `drive`'s limits, that stops after `quiet` without keys.
    pub fn new(drive: DriveParams, quiet: Duration, now: Instant) -> Self {
        Self {
            drive,
            notches: [0; 3],
            quiet,
            last_key: now,
        }
    }

    /// The command now: each axis' steps times a sixth of its limit that way, so that a speed
    /// is a whole number of steps and steps back return to exactly zero.
    pub fn command(&self) -> VelocityCommand {
        let d = &self.drive;
        let at =
            |n: i32, neg: f64, pos: f64| f64::from(n) / KEY_STEPS * if n >= 0 { pos } else { neg };
        VelocityCommand {
            vx_mps: at(self.notches[0], d.backward_max_mps, d.forward_max_mps),
            vy_mps: at(self.notches[1], d.lateral_max_mps, d.lateral_max_mps),
            yaw_rate_rps: at(self.notches[2], d.yaw_rate_max_rps, d.yaw_rate_max_rps),
        }
    }

    /// Applies `key` pressed at `now`: one step along its axis, up to the limit. Returns whether
    /// the command changed.
    pub fn key(&mut self, key: Key, now: Instant) -> bool {
        self.last_key = now;
        let before = self.notches;
        let most = KEY_STEPS as i32;
        let mut step = |axis: usize, by: i32| {
            self.notches[axis] = (self.notches[axis] + by).clamp(-most, most);
        };
        match key {
            Key::Forward => step(0, 1),
            Key::Back => step(0, -1),
            Key::Left => step(1, 1),
            Key::Right => step(1, -1),
            Key::TurnLeft => step(2, 1),
            Key::TurnRight => step(2, -1),
            Key::Stop | Key::Quit => self.notches = [0; 3],
        }
        self.notches != before
    }

    /// Looks at the clock: a command held longer than the quiet time since the last key drops
    /// to a stop.
    pub fn poll(&mut self, now: Instant) -> Poll {
        if self.notches != [0; 3] && now.duration_since(self.last_key) >= self.quiet {
            self.notches = [0; 3];
            return Poll::Quiet;
        }
        Poll::Same
    }
}

/// Why teleop stopped.
#[derive(Debug, thiserror::Error)]
pub enum TeleopError {
    /// The group's bus.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The walking parameters.
    #[error("{0}")]
    Params(String),
    /// The terminal.
    #[error("the terminal: {0}")]
    Terminal(String),
}

/// What a session sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TeleopReport {
    /// Messages sent on `plan/walk`.
    pub sent: u64,
    /// Times the quiet time stopped the robot.
    pub quiet_stops: u64,
    /// Whether it ended because the group did.
    pub group_ended: bool,
}

/// The options of [`run`].
#[derive(Debug, Clone)]
pub struct TeleopOptions {
    /// The walking parameters' file; `None`: the group's own (`DIR/walking-params.toml`) if
    /// there is one, else the defaults.
    pub params: Option<std::path::PathBuf>,
    /// How long without keys before the command drops to a stop.
    pub quiet: Duration,
}

/// The terminal in raw mode (keys arrive one by one, unechoed) while this lives; the mode it had
/// is restored after.
struct RawTerminal {
    saved: rustix::termios::Termios,
}

impl RawTerminal {
    /// Raw mode on standard input if it is a terminal; `None` for a pipe or a file.
    fn new() -> Result<Option<Self>, TeleopError> {
        let stdin = std::io::stdin();
        if !rustix::termios::isatty(&stdin) {
            return Ok(None);
        }
        let saved =
            rustix::termios::tcgetattr(&stdin).map_err(|e| TeleopError::Terminal(e.to_string()))?;
        let mut raw = saved.clone();
        raw.make_raw();
        // Output keeps its newline translation: the status lines below stay readable.
        raw.output_modes = saved.output_modes;
        rustix::termios::tcsetattr(&stdin, rustix::termios::OptionalActions::Now, &raw)
            .map_err(|e| TeleopError::Terminal(e.to_string()))?;
        Ok(Some(Self { saved }))
    }
}

impl Drop for RawTerminal {
    fn drop(&mut self) {
        let _ = rustix::termios::tcsetattr(
            std::io::stdin(),
            rustix::termios::OptionalActions::Now,
            &self.saved,
        );
    }
}

fn params_for(dir: &Path, opts: &TeleopOptions) -> Result<WalkingParams, TeleopError> {
    let group_file = dir.join("walking-params.toml");
    let path = match &opts.params {
        Some(p) => p.clone(),
        None if group_file.exists() => group_file,
        None => return Ok(WalkingParams::paper()),
    };
    capstep_bus::walking_params_file(&path.display().to_string())
        .map_err(|e| TeleopError::Params(e.to_string()))
}

fn show(out: &mut impl Write, raw: bool, what: &str, c: &VelocityCommand, followed: &[f64; 3]) {
    let line = format!(
        "{what:>6}: vx {:+.3} m/s  vy {:+.3} m/s  yaw rate {:+.3} rad/s   (pattern-gen follows {:+.3} {:+.3} {:+.3})",
        c.vx_mps, c.vy_mps, c.yaw_rate_rps, followed[0], followed[1], followed[2]
    );
    // On a terminal the line is rewritten in place; into a pipe each is a line of its own.
    let _ = if raw {
        write!(out, "\r\x1b[K{line}")
    } else {
        writeln!(out, "{line}")
    };
    let _ = out.flush();
}

/// Drives the group whose output directory is `dir` (`DIR/bus.env`) from standard input until a
/// quit key, the end of the input, `stop`, or the end of the group.
///
/// # Errors
/// [`TeleopError`]: no group runs there, its parameters are bad, or the bus or the terminal
/// failed.
pub fn run(
    dir: &Path,
    opts: &TeleopOptions,
    stop: &AtomicBool,
) -> Result<TeleopReport, TeleopError> {
    let cfg = BusConfig::read_env_file(dir)?;
    let params = params_for(dir, opts)?;
    let bus = Bus::open(&cfg, "teleop")?;
    let mut walk = bus.publisher(&PLAN_WALK)?;
    let mut plans = bus.subscriber(&PLAN_PATTERN)?;
    let raw = RawTerminal::new()?;
    let on_terminal = raw.is_some();
    let (keys_tx, keys) = mpsc::channel::<Option<u8>>();
    // Standard input blocks; its reader ends with the process.
    std::thread::spawn(move || {
        let mut stdin = std::io::stdin().lock();
        let mut byte = [0u8; 1];
        loop {
            match stdin.read(&mut byte) {
                Ok(1) => {
                    if keys_tx.send(Some(byte[0])).is_err() {
                        return;
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                _ => {
                    let _ = keys_tx.send(None);
                    return;
                }
            }
        }
    });
    let mut out = std::io::stdout();
    let _ = writeln!(
        out,
        "capstep teleop: w/s forward/back, a/d sideways, q/e turn (arrows too), space stop, Ctrl-C quit; stops after {:.0} s without keys\r",
        opts.quiet.as_secs_f64()
    );
    let repeat = Duration::from_secs_f64(params.drive.command_timeout_s * REPEAT_SHARE);
    let mut teleop = Teleop::new(params.drive, opts.quiet, Instant::now());
    let mut reader = KeyReader::default();
    let mut report = TeleopReport::default();
    let mut last_id = 0u64;
    let mut last_sent: Option<Instant> = None;
    let mut followed = [0.0; 3];
    let mut last_bus_check = Instant::now();
    let mut send = |c: &VelocityCommand, report: &mut TeleopReport| -> Result<(), TeleopError> {
        let tick = cfg.tick_now();
        last_id = next_walk_id(WALK_IDS_TELEOP, tick, last_id);
        walk.publish(tick, walk_message(last_id, &Walk::Velocity(*c)))?;
        report.sent += 1;
        Ok(())
    };
    let mut quit = false;
    let mut planning = false;
    while !quit {
        let now = Instant::now();
        let mut changed = false;
        while let Ok(b) = keys.try_recv() {
            let key = match b {
                Some(b) => reader.push(b),
                None => Some(Key::Quit),
            };
            if let Some(k) = key {
                changed |= teleop.key(k, now);
                quit |= k == Key::Quit;
            }
        }
        if stop.load(Ordering::Relaxed) && !quit {
            changed |= teleop.key(Key::Quit, now);
            quit = true;
        }
        let quiet = teleop.poll(now) == Poll::Quiet;
        if quiet {
            report.quiet_stops += 1;
            tracing::info!("teleop: no key for {:?}: stopping", opts.quiet);
        }
        let mut ready = false;
        while let Some(p) = plans.receive()? {
            followed = p.velocity_command;
            if !planning {
                planning = true;
                ready = true;
                let _ = writeln!(out, "pattern-gen is planning: the keys drive the robot\r");
            }
        }
        let c = teleop.command();
        // Nothing is sent before pattern-gen plans (a request would wait unread), and a key
        // pressed before is sent then (nothing was sent yet); a stop is sent once: pattern-gen
        // needs no reminder to stand.
        let due = !c.is_stop() && last_sent.is_none_or(|t| now.duration_since(t) >= repeat);
        if planning && (changed || quiet || quit || due) {
            send(&c, &mut report)?;
            last_sent = Some(now);
        }
        let what = if ready && c.is_stop() {
            "ready"
        } else if quiet {
            "quiet"
        } else if c.is_stop() {
            "stop"
        } else {
            "drive"
        };
        // A key pressed before pattern-gen planned is sent, and shown, once it does.
        if changed || quiet || quit || ready {
            show(&mut out, on_terminal, what, &c, &followed);
        }
        if now.duration_since(last_bus_check) >= Duration::from_secs(1) {
            last_bus_check = now;
            if !cfg.root().is_dir() {
                report.group_ended = true;
                break;
            }
        }
        std::thread::sleep(POLL);
    }
    drop(raw);
    let _ = writeln!(out);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive() -> DriveParams {
        WalkingParams::paper().drive
    }

    fn keys(bytes: &[u8]) -> Vec<Key> {
        let mut r = KeyReader::default();
        bytes.iter().filter_map(|b| r.push(*b)).collect()
    }

    #[test]
    fn letters_and_arrows_are_keys_and_other_bytes_are_not() {
        assert_eq!(
            keys(b"wsadqe x\x03"),
            [
                Key::Forward,
                Key::Back,
                Key::Left,
                Key::Right,
                Key::TurnLeft,
                Key::TurnRight,
                Key::Stop,
                Key::Stop,
                Key::Quit
            ]
        );
        assert_eq!(
            keys(b"\x1b[A\x1b[B\x1b[C\x1b[D\x1bOA"),
            [
                Key::Forward,
                Key::Back,
                Key::TurnRight,
                Key::TurnLeft,
                Key::Forward
            ]
        );
        // An unknown escape sequence and stray bytes give nothing, and do not eat what follows.
        assert_eq!(keys(b"\x1b[Zz9\x1bxw"), [Key::Stop, Key::Forward]);
        assert_eq!(keys(b"\x1b "), [Key::Stop]);
    }

    #[test]
    fn keys_step_each_axis_to_its_limit_and_back_to_exactly_zero() {
        let d = drive();
        let t = Instant::now();
        let mut tp = Teleop::new(d, Duration::from_secs(5), t);
        for _ in 0..10 {
            tp.key(Key::Forward, t);
            tp.key(Key::Left, t);
            tp.key(Key::TurnRight, t);
        }
        let c = tp.command();
        assert_eq!(c.vx_mps, d.forward_max_mps);
        assert_eq!(c.vy_mps, d.lateral_max_mps);
        assert_eq!(c.yaw_rate_rps, -d.yaw_rate_max_rps);
        for _ in 0..6 {
            tp.key(Key::Back, t);
        }
        assert_eq!(tp.command().vx_mps, 0.0);
        tp.key(Key::Back, t);
        assert_eq!(tp.command().vx_mps, -d.backward_max_mps / KEY_STEPS);
        for _ in 0..10 {
            tp.key(Key::Back, t);
        }
        assert_eq!(tp.command().vx_mps, -d.backward_max_mps);
        let mut params = WalkingParams::paper();
        params.drive = d;
        capstep_common::walk::check_velocity(&tp.command(), &params).expect("within the limits");
        assert!(tp.key(Key::Stop, t));
        assert!(tp.command().is_stop());
        assert!(!tp.key(Key::Stop, t), "a second stop changes nothing");
    }

    #[test]
    fn a_quiet_terminal_stops_the_command_once() {
        let t = Instant::now();
        let quiet = Duration::from_secs(3);
        let mut tp = Teleop::new(drive(), quiet, t);
        assert_eq!(
            tp.poll(t + 2 * quiet),
            Poll::Same,
            "standing: nothing to stop"
        );
        tp.key(Key::Forward, t);
        assert_eq!(tp.poll(t + quiet / 2), Poll::Same);
        tp.key(Key::Forward, t + quiet / 2);
        assert_eq!(tp.poll(t + quiet), Poll::Same, "the last key counts");
        assert_eq!(tp.poll(t + quiet / 2 + quiet), Poll::Quiet);
        assert!(tp.command().is_stop());
        assert_eq!(tp.poll(t + 3 * quiet), Poll::Same);
    }
}
