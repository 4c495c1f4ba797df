//! Mock nodes: each publishes the topics of one service of the stack at the topic table's rates,
//! with scripted values, so that the other services can be tested without it. A launch profile
//! chooses, per service, the real node or its mock.

use std::process::ExitCode;
use std::time::Duration;

use capstep_bus::{Bus, BusConfig, BusError, Periodic, Publisher, TICK_NS};
use capstep_msg::topics;
use capstep_msg::{
    FootWrench, Imu, JointState, JointTargets, PatternPlan, ServoCommand, ServoStatus,
    StateEstimate,
};

/// The services a mock can stand in for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MockService {
    /// Sensors: joints, IMU, F/T at 1 kHz.
    CanIo,
    /// State estimate at 1 kHz.
    Estimator,
    /// Plans at 200 Hz.
    PatternGen,
    /// Joint targets at 1 kHz.
    Wbik,
    /// Drive commands and status at 1 kHz.
    Servo,
}

impl MockService {
    /// Every mockable service with its name.
    pub const ALL: [(&'static str, MockService); 5] = [
        ("can-io", MockService::CanIo),
        ("estimator", MockService::Estimator),
        ("pattern-gen", MockService::PatternGen),
        ("wbik", MockService::Wbik),
        ("servo", MockService::Servo),
    ];

    /// From its name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(_, s)| *s == self)
            .map_or("?", |(n, _)| n)
    }

    fn period_ticks(self) -> u64 {
        match self {
            MockService::PatternGen => 5,
            _ => 1,
        }
    }
}

/// Number of joints the mocks report.
pub const MOCK_JOINTS: u32 = 12;

/// The publishers of one mock: only its own topics.
enum Publishers {
    CanIo(Box<(Publisher<JointState>, Publisher<Imu>, Publisher<FootWrench>)>),
    Estimator(Publisher<StateEstimate>),
    PatternGen(Publisher<PatternPlan>),
    Wbik(Publisher<JointTargets>),
    Servo(Box<(Publisher<ServoCommand>, Publisher<ServoStatus>)>),
}

impl Publishers {
    fn new(service: MockService, bus: &Bus) -> Result<Self, BusError> {
        Ok(match service {
            MockService::CanIo => Publishers::CanIo(Box::new((
                bus.publisher(&topics::SENSORS_JOINTS)?,
                bus.publisher(&topics::SENSORS_IMU)?,
                bus.publisher(&topics::SENSORS_FT)?,
            ))),
            MockService::Estimator => {
                Publishers::Estimator(bus.publisher(&topics::STATE_ESTIMATE)?)
            }
            MockService::PatternGen => {
                Publishers::PatternGen(bus.publisher(&topics::PLAN_PATTERN)?)
            }
            MockService::Wbik => Publishers::Wbik(bus.publisher(&topics::IK_JOINTS)?),
            MockService::Servo => Publishers::Servo(Box::new((
                bus.publisher(&topics::SERVO_COMMAND)?,
                bus.publisher(&topics::SERVO_STATUS)?,
            ))),
        })
    }

    /// Publishes the scripted samples of `tick`.
    fn publish(&mut self, tick: u64, missed: u64) -> Result<(), BusError> {
        let t = tick as f64 * 1e-3;
        let s = (2.0 * std::f64::consts::PI * 0.5 * t).sin();
        match self {
            Publishers::CanIo(ports) => {
                let (joints, imu, ft) = &mut **ports;
                let mut j = JointState {
                    count: MOCK_JOINTS,
                    ..JointState::default()
                };
                for i in 0..MOCK_JOINTS as usize {
                    j.position[i] = 0.1 * s * (i as f64 + 1.0);
                    j.fresh[i] = true;
                    j.drive_state[i] = 1;
                }
                joints.publish(tick, j)?;
                imu.publish(
                    tick,
                    Imu {
                        accel: [0.0, 0.0, 9.81],
                        ..Imu::default()
                    },
                )?;
                let half = 83.0 * 9.81 / 2.0;
                ft.publish(
                    tick,
                    FootWrench {
                        left: [0.0, 0.0, half, 0.0, 0.0, 0.0],
                        right: [0.0, 0.0, half, 0.0, 0.0, 0.0],
                        ..FootWrench::default()
                    },
                )?;
            }
            Publishers::Estimator(est) => {
                est.publish(
                    tick,
                    StateEstimate {
                        base_orientation: [1.0, 0.0, 0.0, 0.0],
                        com_pos: [0.0, 0.02 * s, 0.77],
                        contact: [true, true],
                        feet: [[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]],
                        ..StateEstimate::default()
                    },
                )?;
            }
            Publishers::PatternGen(plan) => {
                let mut p = PatternPlan {
                    valid_from_tick: tick + 5,
                    t0: t,
                    first: 0.1,
                    ts: 0.1,
                    h_over_g: 0.77 / 9.81,
                    n: 15,
                    contact: [true, true],
                    ..PatternPlan::default()
                };
                p.state0[1][0] = 0.02 * s;
                plan.publish(tick, p)?;
            }
            Publishers::Wbik(ik) => {
                ik.publish(
                    tick,
                    JointTargets {
                        count: MOCK_JOINTS,
                        ..JointTargets::default()
                    },
                )?;
            }
            Publishers::Servo(ports) => {
                let (cmd, status) = &mut **ports;
                cmd.publish(
                    tick,
                    ServoCommand {
                        count: MOCK_JOINTS,
                        mode: 1,
                        ..ServoCommand::default()
                    },
                )?;
                status.publish(
                    tick,
                    ServoStatus {
                        state: 1,
                        missed_ticks: missed,
                        ..ServoStatus::default()
                    },
                )?;
            }
        }
        Ok(())
    }
}

/// Runs `service`'s mock on `bus` until the process is asked to stop, or for `max_ticks` ticks.
/// Returns the number of periods published.
pub fn run(
    service: MockService,
    bus: &Bus,
    config: &BusConfig,
    max_ticks: Option<u64>,
) -> Result<u64, BusError> {
    let period = Duration::from_nanos(TICK_NS * service.period_ticks());
    let mut lp = Periodic::aligned(config.epoch_ns(), period);
    let mut pubs = Publishers::new(service, bus)?;
    let start = config.tick_now();
    let mut published = 0;
    while bus.wait(Duration::ZERO) {
        let tick = lp.wait() * service.period_ticks();
        if max_ticks.is_some_and(|m| tick.saturating_sub(start) >= m) {
            break;
        }
        pubs.publish(tick, lp.missed())?;
        published += 1;
    }
    Ok(published)
}

/// The mock's command line: `--service NAME [--ticks N]`, on the bus named by the environment.
pub fn main_from_args(args: &[String]) -> ExitCode {
    let usage = "usage: mock --service can-io|estimator|pattern-gen|wbik|servo [--ticks N]";
    let mut service = None;
    let mut ticks = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match (a.as_str(), it.next()) {
            ("--service", Some(s)) => service = MockService::from_name(s),
            ("--ticks", Some(n)) => ticks = n.parse().ok(),
            _ => {
                tracing::error!("mock: {usage}");
                return ExitCode::from(2);
            }
        }
    }
    let Some(service) = service else {
        tracing::error!("mock: {usage}");
        return ExitCode::from(2);
    };
    let Some(cfg) = BusConfig::from_env() else {
        tracing::error!("mock: no bus in the environment: start it with capstep launch");
        return ExitCode::from(2);
    };
    let result = Bus::open(&cfg, &format!("mock-{}", service.name()))
        .and_then(|bus| run(service, &bus, &cfg, ticks));
    match result {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("mock {}: {e}", service.name());
            ExitCode::FAILURE
        }
    }
}
