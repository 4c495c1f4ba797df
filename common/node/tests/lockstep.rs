//! The lockstep driver: the entry checks of the bus (non-finite and range checks, freshness,
//! sequence gaps), per-publisher numbering and publisher limits, data-flow order within a tick,
//! periods and the lifecycle.

use capstep_msg::topics::{IK_JOINTS, PLAN_PATTERN, SENSORS_IMU, SERVO_COMMAND};
use capstep_msg::{Imu, JointTargets, PatternPlan};
use capstep_node::lockstep::{Lockstep, LockstepError};
use capstep_node::{Context, Input, Node, Output, StepError};

capstep_node::ports! {
    struct EchoIn {
        imu: Input<Imu>,
    }
}
capstep_node::ports! {
    struct EchoOut {
        targets: Output<JointTargets>,
    }
}

/// Publishes, per step, one target whose first position is the gyro x of each IMU sample it got.
#[derive(Default)]
struct Echo {
    period: u64,
    activated_at: Option<u64>,
    seen: Vec<(u64, f64)>,
    deactivated: bool,
}

impl Node for Echo {
    type Inputs = EchoIn;
    type Outputs = EchoOut;
    fn name(&self) -> &'static str {
        "echo"
    }
    fn ports(&self) -> (EchoIn, EchoOut) {
        (
            EchoIn {
                imu: Input::new(&SENSORS_IMU).max_age(3),
            },
            EchoOut {
                targets: Output::new(&IK_JOINTS),
            },
        )
    }
    fn period_ticks(&self) -> u64 {
        self.period.max(1)
    }
    fn activate(&mut self, tick: u64) {
        self.activated_at = Some(tick);
    }
    fn step(&mut self, ctx: &Context<'_>, i: &EchoIn, o: &mut EchoOut) -> Result<(), StepError> {
        for m in i.imu.samples() {
            self.seen.push((ctx.tick, m.gyro[0]));
            let mut t = JointTargets {
                count: 1,
                ..JointTargets::default()
            };
            t.position[0] = m.gyro[0];
            o.targets.push(t);
        }
        Ok(())
    }
    fn deactivate(&mut self, _: &EchoIn) {
        self.deactivated = true;
    }
}

fn imu(gyro_x: f64) -> Imu {
    Imu {
        gyro: [gyro_x, 0.0, 0.0],
        ..Imu::default()
    }
}

#[test]
fn invalid_stale_and_missing_samples_are_refused_and_counted_as_on_the_bus() {
    let mut ls = Lockstep::new(false);
    let echo = ls.add(Echo::default()).expect("echo");
    let p = ls.publisher(&SENSORS_IMU).expect("publisher");
    let mut out = ls.subscriber(&IK_JOINTS, None).expect("subscriber");
    ls.publish(&p, 0, imu(1.0));
    ls.publish(&p, 0, imu(f64::NAN));
    ls.step(0);
    // Stamped for tick 1, seen at tick 5: 4 ticks old, over the limit of 3.
    ls.publish(&p, 1, imu(2.0));
    ls.step(5);
    ls.publish(&p, 6, imu(3.0));
    ls.step(6);
    let seen = &ls.node(&echo).seen;
    assert_eq!(seen, &[(0, 1.0), (6, 3.0)]);
    let got: Vec<f64> = std::iter::from_fn(|| ls.receive(&mut out, 6))
        .map(|t| t.position[0])
        .collect();
    assert_eq!(got, [1.0, 3.0], "what the node published");
}

#[test]
fn a_full_queue_loses_its_oldest_samples_and_the_gap_is_counted() {
    let mut ls = Lockstep::new(false);
    let p = ls.publisher(&SENSORS_IMU).expect("publisher");
    let mut sub = ls.subscriber(&SENSORS_IMU, None).expect("subscriber");
    ls.publish(&p, 0, imu(-1.0));
    assert!(ls.receive(&mut sub, 0).is_some());
    let n = SENSORS_IMU.spec.buffer + 3;
    for k in 0..n {
        ls.publish(&p, 0, imu(k as f64));
    }
    let got: Vec<f64> = std::iter::from_fn(|| ls.receive(&mut sub, 0))
        .map(|m| m.gyro[0])
        .collect();
    assert_eq!(got.len(), SENSORS_IMU.spec.buffer);
    assert_eq!(got[0], 3.0, "the three oldest were dropped");
    assert_eq!(sub.stats().missing, 3);
    assert_eq!(sub.stats().accepted, SENSORS_IMU.spec.buffer as u64 + 1);
}

#[test]
fn each_publisher_numbers_its_own_samples_and_the_table_limits_publishers() {
    let mut ls = Lockstep::new(false);
    let a = ls.publisher(&PLAN_PATTERN).expect("first");
    let b = ls.publisher(&PLAN_PATTERN).expect("second");
    assert!(matches!(
        ls.publisher(&PLAN_PATTERN),
        Err(LockstepError::TooManyPublishers {
            topic: "plan/pattern",
            max: 2
        })
    ));
    let s1 = ls.publish(&a, 0, PatternPlan::default()).header.seq;
    let s2 = ls.publish(&a, 1, PatternPlan::default()).header.seq;
    let s3 = ls.publish(&b, 1, PatternPlan::default()).header.seq;
    assert_eq!((s1, s2, s3), (1, 2, 1));
    // One writer for the drives' commands.
    ls.publisher(&SERVO_COMMAND).expect("the one writer");
    let e = ls.publisher(&SERVO_COMMAND).expect_err("a second writer");
    assert_eq!(
        e.to_string(),
        "topic servo/command: already has its 1 publisher(s)"
    );
}

#[test]
fn nodes_step_in_data_flow_order_on_their_periods_and_live_through_their_lifecycle() {
    let mut ls = Lockstep::new(false);
    let p = ls.publisher(&SENSORS_IMU).expect("publisher");
    let fast = ls.add(Echo::default()).expect("fast");
    let slow = ls
        .add(Echo {
            period: 5,
            ..Echo::default()
        })
        .expect("slow");
    for tick in 1..=10 {
        ls.publish(&p, tick, imu(tick as f64));
        ls.step(tick);
    }
    // The sample of a tick reaches the node in that tick.
    assert_eq!(ls.node(&fast).seen.len(), 10);
    assert!(ls.node(&fast).seen.iter().all(|&(t, g)| t as f64 == g));
    assert_eq!(ls.node(&fast).activated_at, Some(1));
    // The slow one steps at 5 and 10 and gets what queued up meanwhile (its freshness limit of 3
    // ticks refuses the oldest).
    let slow_seen: Vec<(u64, f64)> = ls.node(&slow).seen.clone();
    assert_eq!(
        slow_seen,
        [
            (5, 2.0),
            (5, 3.0),
            (5, 4.0),
            (5, 5.0),
            (10, 7.0),
            (10, 8.0),
            (10, 9.0),
            (10, 10.0)
        ]
    );
    assert_eq!(ls.node(&slow).activated_at, Some(5));
    assert!(!ls.node(&fast).deactivated);
    ls.finish();
    assert!(ls.node(&fast).deactivated && ls.node(&slow).deactivated);
}

/// A device both toy nodes share: what the master asked in a tick, and what the answerer said.
#[derive(Default)]
struct Wire {
    asked: Option<u64>,
    answered: Option<u64>,
}

capstep_node::ports! {
    struct MasterOut {
        imu: Output<Imu>,
    }
}

/// Asks at the start of its read phase and publishes the answer (gyro x = the tick answered,
/// or -1 when the phase ended without one).
struct Master(std::rc::Rc<std::cell::RefCell<Wire>>);

impl Node for Master {
    type Inputs = ();
    type Outputs = MasterOut;
    fn name(&self) -> &'static str {
        "master"
    }
    fn ports(&self) -> ((), MasterOut) {
        (
            (),
            MasterOut {
                imu: Output::new(&SENSORS_IMU),
            },
        )
    }
    fn senses(&self) -> bool {
        true
    }
    fn sense(
        &mut self,
        ctx: &Context<'_>,
        last: bool,
        o: &mut MasterOut,
    ) -> Result<capstep_node::Sensed, StepError> {
        let mut w = self.0.borrow_mut();
        if w.asked != Some(ctx.tick) {
            w.asked = Some(ctx.tick);
            return Ok(capstep_node::Sensed::Waiting);
        }
        match w.answered.take() {
            Some(t) => o.imu.push(imu(t as f64)),
            None if last => o.imu.push(imu(-1.0)),
            None => return Ok(capstep_node::Sensed::Waiting),
        }
        Ok(capstep_node::Sensed::Done)
    }
    fn step(&mut self, _: &Context<'_>, _: &(), _: &mut MasterOut) -> Result<(), StepError> {
        Ok(())
    }
}

/// Answers what was asked, except at the ticks it is told to stay silent.
struct Answerer(std::rc::Rc<std::cell::RefCell<Wire>>, u64);

impl Node for Answerer {
    type Inputs = ();
    type Outputs = ();
    fn name(&self) -> &'static str {
        "answerer"
    }
    fn ports(&self) -> ((), ()) {
        ((), ())
    }
    fn senses(&self) -> bool {
        true
    }
    fn sense(
        &mut self,
        ctx: &Context<'_>,
        last: bool,
        _: &mut (),
    ) -> Result<capstep_node::Sensed, StepError> {
        let mut w = self.0.borrow_mut();
        if w.asked == Some(ctx.tick) {
            if !ctx.tick.is_multiple_of(self.1) {
                w.answered = Some(ctx.tick);
            }
            return Ok(capstep_node::Sensed::Done);
        }
        Ok(if last {
            capstep_node::Sensed::Done
        } else {
            capstep_node::Sensed::Waiting
        })
    }
    fn step(&mut self, _: &Context<'_>, _: &(), _: &mut ()) -> Result<(), StepError> {
        Ok(())
    }
}

#[test]
fn read_phases_run_round_after_round_before_the_steps_in_either_order() {
    for master_first in [true, false] {
        let wire = std::rc::Rc::new(std::cell::RefCell::new(Wire::default()));
        let mut ls = Lockstep::new(false);
        // Silent every third tick: the master then ends its phase without an answer.
        if master_first {
            ls.add(Master(wire.clone())).expect("master");
            ls.add(Answerer(wire.clone(), 3)).expect("answerer");
        } else {
            ls.add(Answerer(wire.clone(), 3)).expect("answerer");
            ls.add(Master(wire.clone())).expect("master");
        }
        // A node that steps after them sees the master's sample of the same tick.
        let echo = ls.add(Echo::default()).expect("echo");
        for tick in 1..=6 {
            ls.step(tick);
        }
        let seen: Vec<(u64, f64)> = ls.node(&echo).seen.clone();
        assert_eq!(
            seen,
            [(1, 1.0), (2, 2.0), (3, -1.0), (4, 4.0), (5, 5.0), (6, -1.0)],
            "master first: {master_first}"
        );
    }
}
