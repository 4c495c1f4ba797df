//! Mock nodes: each publishes the topics of one service of the stack at the topic table's rates,
//! with scripted values, so that the other services can be tested without it. A launch profile
//! chooses, per service, the real node or its mock.

use std::process::ExitCode;

use capstep_bus::{Bus, BusConfig, BusError, DriverOptions};
use capstep_msg::topics;
use capstep_msg::{
    FootWrench, Imu, JointState, JointTargets, PatternPlan, ServoCommand, ServoStatus,
    StateEstimate,
};
use capstep_node::{Context, Node, Output, Port, PortReader, PortVisitor, Ports, StepError};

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

capstep_node::ports! {
    /// can-io's topics.
    pub struct SensorPorts {
        /// Joints.
        joints: Output<JointState>,
        /// IMU.
        imu: Output<Imu>,
        /// F/T.
        ft: Output<FootWrench>,
    }
}

capstep_node::ports! {
    /// The servo's topics.
    pub struct ServoPorts {
        /// Drive commands.
        command: Output<ServoCommand>,
        /// Status.
        status: Output<ServoStatus>,
    }
}

/// The outputs of one mock: only its service's topics (a mock never takes another service's
/// publisher).
#[derive(Debug)]
pub enum MockOutputs {
    /// can-io's.
    CanIo(SensorPorts),
    /// The estimator's.
    Estimator(Output<StateEstimate>),
    /// pattern-gen's.
    PatternGen(Output<PatternPlan>),
    /// wbik's.
    Wbik(Output<JointTargets>),
    /// The servo's.
    Servo(ServoPorts),
}

impl Ports for MockOutputs {
    fn visit<V: PortVisitor>(&mut self, v: &mut V) {
        match self {
            MockOutputs::CanIo(p) => p.visit(v),
            MockOutputs::Estimator(p) => p.accept(v),
            MockOutputs::PatternGen(p) => p.accept(v),
            MockOutputs::Wbik(p) => p.accept(v),
            MockOutputs::Servo(p) => p.visit(v),
        }
    }
    fn read<V: PortReader>(&self, v: &mut V) {
        match self {
            MockOutputs::CanIo(p) => p.read(v),
            MockOutputs::Estimator(p) => p.show(v),
            MockOutputs::PatternGen(p) => p.show(v),
            MockOutputs::Wbik(p) => p.show(v),
            MockOutputs::Servo(p) => p.read(v),
        }
    }
}

/// A mock: scripted samples of its service's topics, every period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MockNode {
    service: MockService,
    published: u64,
}

impl MockNode {
    /// The mock of `service`.
    pub fn new(service: MockService) -> Self {
        Self {
            service,
            published: 0,
        }
    }

    /// Periods published so far.
    pub fn published(&self) -> u64 {
        self.published
    }
}

impl Node for MockNode {
    type Inputs = ();
    type Outputs = MockOutputs;

    fn name(&self) -> &'static str {
        match self.service {
            MockService::CanIo => "mock-can-io",
            MockService::Estimator => "mock-estimator",
            MockService::PatternGen => "mock-pattern-gen",
            MockService::Wbik => "mock-wbik",
            MockService::Servo => "mock-servo",
        }
    }

    fn ports(&self) -> ((), MockOutputs) {
        let out = match self.service {
            MockService::CanIo => MockOutputs::CanIo(SensorPorts {
                joints: Output::new(&topics::SENSORS_JOINTS),
                imu: Output::new(&topics::SENSORS_IMU),
                ft: Output::new(&topics::SENSORS_FT),
            }),
            MockService::Estimator => MockOutputs::Estimator(Output::new(&topics::STATE_ESTIMATE)),
            MockService::PatternGen => MockOutputs::PatternGen(Output::new(&topics::PLAN_PATTERN)),
            MockService::Wbik => MockOutputs::Wbik(Output::new(&topics::IK_JOINTS)),
            MockService::Servo => MockOutputs::Servo(ServoPorts {
                command: Output::new(&topics::SERVO_COMMAND),
                status: Output::new(&topics::SERVO_STATUS),
            }),
        };
        ((), out)
    }

    fn period_ticks(&self) -> u64 {
        self.service.period_ticks()
    }

    fn step(&mut self, ctx: &Context<'_>, _: &(), out: &mut MockOutputs) -> Result<(), StepError> {
        let tick = ctx.tick;
        let t = tick as f64 * 1e-3;
        let s = (2.0 * std::f64::consts::PI * 0.5 * t).sin();
        self.published += 1;
        match out {
            MockOutputs::CanIo(p) => {
                let mut j = JointState {
                    count: MOCK_JOINTS,
                    ..JointState::default()
                };
                for i in 0..MOCK_JOINTS as usize {
                    j.position[i] = 0.1 * s * (i as f64 + 1.0);
                    j.fresh[i] = true;
                    j.drive_state[i] = 1;
                }
                p.joints.push(j);
                p.imu.push(Imu {
                    accel: [0.0, 0.0, 9.81],
                    ..Imu::default()
                });
                let half = 83.0 * 9.81 / 2.0;
                p.ft.push(FootWrench {
                    left: [0.0, 0.0, half, 0.0, 0.0, 0.0],
                    right: [0.0, 0.0, half, 0.0, 0.0, 0.0],
                    ..FootWrench::default()
                });
            }
            MockOutputs::Estimator(p) => p.push(StateEstimate {
                base_orientation: [1.0, 0.0, 0.0, 0.0],
                com_pos: [0.0, 0.02 * s, 0.77],
                base_pos: [0.0, 0.02 * s, 0.79],
                contact: [true, true],
                feet: [[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]],
                ..StateEstimate::default()
            }),
            MockOutputs::PatternGen(p) => {
                let mut plan = PatternPlan {
                    valid_from_tick: tick + 5,
                    t0: t,
                    first: 0.1,
                    ts: 0.1,
                    h_over_g: 0.77 / 9.81,
                    n: 15,
                    contact: [true, true],
                    ..PatternPlan::default()
                };
                plan.state0[1][0] = 0.02 * s;
                p.push(plan);
            }
            MockOutputs::Wbik(p) => p.push(JointTargets {
                count: MOCK_JOINTS,
                ..JointTargets::default()
            }),
            MockOutputs::Servo(p) => {
                p.command.push(ServoCommand {
                    count: MOCK_JOINTS,
                    mode: 1,
                    ..ServoCommand::default()
                });
                p.status.push(ServoStatus {
                    state: 1,
                    missed_ticks: ctx.missed_periods,
                    ..ServoStatus::default()
                });
            }
        }
        Ok(())
    }
}

/// Runs `service`'s mock on `bus` under the process driver until the process is asked to stop,
/// or for `max_ticks` ticks. Returns the number of periods published.
///
/// # Errors
/// [`BusError`]: a publisher could not be made or a sample not published.
pub fn run(
    service: MockService,
    bus: &Bus,
    config: &BusConfig,
    max_ticks: Option<u64>,
) -> Result<u64, BusError> {
    let options = DriverOptions {
        max_ticks,
        ..DriverOptions::default()
    };
    Ok(capstep_bus::run_node(bus, config, MockNode::new(service), options)?.published())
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
