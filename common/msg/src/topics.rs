//! The topic table: the only list of topics. Processes, the recorder, the replay tool and the tests
//! all read it; nothing names a topic by a string of its own.

use std::fmt::Debug;
use std::marker::PhantomData;

use iceoryx2::prelude::ZeroCopySend;

use crate::cdr::Ros2Message;
use crate::types::*;

/// Rate and queue settings of one topic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopicSpec {
    /// Service name on the bus and channel topic in MCAP, e.g. `sensors/joints`.
    pub name: &'static str,
    /// ROS 2 type of the payload (MCAP schema name).
    pub ros_name: &'static str,
    /// Nominal publish rate \[Hz\] (0 for topics published on demand).
    pub rate_hz: f64,
    /// Samples an ordinary subscriber buffers; on overflow its oldest is dropped.
    pub buffer: usize,
    /// Samples the recorder buffers (the service's largest buffer).
    pub recorder_buffer: usize,
    /// Samples a subscriber that connects late still receives.
    pub history: usize,
    /// Publishers allowed at once: one for the drives' commands, whose writer must be unique; two
    /// elsewhere (a node and a replay or an operator).
    pub max_publishers: usize,
    /// Subscribers allowed at once.
    pub max_subscribers: usize,
}

/// A topic with its payload type.
#[derive(Debug)]
pub struct Topic<T> {
    /// Rate and queues.
    pub spec: TopicSpec,
    _payload: PhantomData<fn() -> T>,
}

impl<T: Ros2Message> Topic<T> {
    const fn new(
        name: &'static str,
        rate_hz: f64,
        buffer: usize,
        history: usize,
        max_publishers: usize,
    ) -> Self {
        Self {
            spec: TopicSpec {
                name,
                ros_name: T::ROS_NAME,
                rate_hz,
                buffer,
                // One second of samples at 1 kHz: the recorder drains in bursts.
                recorder_buffer: 1024,
                history,
                max_publishers,
                max_subscribers: 16,
            },
            _payload: PhantomData,
        }
    }
}

/// What a payload type must be to travel on a topic.
pub trait TopicMessage:
    Ros2Message + Stamped + InRange + ZeroCopySend + Copy + Debug + Default + Send + 'static
{
}
impl<T> TopicMessage for T where
    T: Ros2Message + Stamped + InRange + ZeroCopySend + Copy + Debug + Default + Send + 'static
{
}

/// Code to run once per topic, with the topic's payload type (the recorder subscribes to all
/// topics this way).
pub trait TopicVisitor {
    /// Called for each topic of the table.
    fn visit<T: TopicMessage>(&mut self, topic: &Topic<T>);
}

macro_rules! topic_table {
    ( $d:tt $( $(#[$m:meta])* $konst:ident : $ty:ident = $name:literal, $rate:expr, buffer $buf:expr, history $hist:expr, publishers $pubs:expr ; )* ) => {
        $( $(#[$m])* pub const $konst: Topic<$ty> = Topic::new($name, $rate, $buf, $hist, $pubs); )*

        /// Every topic's settings, in table order.
        pub const ALL: &[TopicSpec] = &[ $( $konst.spec, )* ];

        /// Calls `v` for every topic, with its payload type.
        pub fn visit_all(v: &mut impl TopicVisitor) {
            $( v.visit(&$konst); )*
        }

        /// Expands the macro `m` with the table as `NAME: Type, ...` (the constant of each
        /// topic in [`topics`](crate::topics) and its payload type), for code that needs a field
        /// or an item per topic.
        #[macro_export]
        macro_rules! with_topics {
            ($d m:ident) => {
                $d m! { $( $konst : $crate::$ty ),* }
            };
        }
    };
}

topic_table! {
    $
    /// Joint encoders and drive feedback (can-io).
    SENSORS_JOINTS: JointState = "sensors/joints", 1000.0, buffer 8, history 0, publishers 2;
    /// Pelvis IMU (can-io).
    SENSORS_IMU: Imu = "sensors/imu", 1000.0, buffer 8, history 0, publishers 2;
    /// Ankle F/T sensors (can-io).
    SENSORS_FT: FootWrench = "sensors/ft", 1000.0, buffer 8, history 0, publishers 2;
    /// Estimated state (estimator).
    STATE_ESTIMATE: StateEstimate = "state/estimate", 1000.0, buffer 8, history 0, publishers 2;
    /// Walk requests (the scenario's operator, `capstep teleop`, viz's `/cmd_vel`) and the walk
    /// pattern-gen plans (it announces it on start, when it takes a request, and every second);
    /// the last one reaches a late subscriber. Up to six writers: those four, a restarted
    /// pattern-gen beside the one it replaces, and a second teleop.
    PLAN_WALK: WalkCommand = "plan/walk", 0.0, buffer 4, history 1, publishers 6;
    /// The pattern generator's plan (pattern-gen, 200 Hz); the last one reaches a late subscriber.
    PLAN_PATTERN: PatternPlan = "plan/pattern", 200.0, buffer 4, history 1, publishers 2;
    /// Joint targets (wbik).
    IK_JOINTS: JointTargets = "ik/joints", 1000.0, buffer 8, history 0, publishers 2;
    /// Drive commands (servo).
    SERVO_COMMAND: ServoCommand = "servo/command", 1000.0, buffer 8, history 0, publishers 1;
    /// Servo state and timing (servo).
    SERVO_STATUS: ServoStatus = "servo/status", 1000.0, buffer 8, history 0, publishers 2;
    /// Every CAN frame of a tick, both directions (can-io).
    CAN_FRAMES: CanFrames = "can/frames", 1000.0, buffer 8, history 0, publishers 2;
    /// Bus health and error counters (can-io).
    CAN_STATUS: CanStatus = "can/status", 1000.0, buffer 8, history 0, publishers 2;
    /// Ground truth of the simulated robot, pushes and obstacles (sim).
    SIM_TRUTH: SimTruth = "sim/truth", 1000.0, buffer 8, history 0, publishers 2;
    /// Diagnostics of every process (warnings and errors), beside the data in the log.
    LOG: LogRecord = "log", 0.0, buffer 32, history 0, publishers 16;
    /// What each step of each node consumed and produced (every driver), for replays.
    NODE_STEPS: NodeStep = "node/steps", 1000.0, buffer 32, history 0, publishers 16;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_settings_sane() {
        for (i, a) in ALL.iter().enumerate() {
            for b in &ALL[i + 1..] {
                assert_ne!(a.name, b.name);
            }
            assert!(a.buffer >= 1 && a.buffer <= a.recorder_buffer, "{a:?}");
            assert!(a.history <= a.buffer);
            assert!(a.rate_hz >= 0.0 && a.rate_hz <= 1000.0);
            assert!(a.ros_name.starts_with("capstep_msgs/msg/"));
            assert!(a.max_publishers >= 1);
        }
        // One writer for the drives' commands.
        assert_eq!(SERVO_COMMAND.spec.max_publishers, 1);
    }

    #[test]
    fn the_visitor_sees_every_topic_with_its_type() {
        struct Names(Vec<(&'static str, String)>);
        impl TopicVisitor for Names {
            fn visit<T: TopicMessage>(&mut self, topic: &Topic<T>) {
                self.0.push((topic.spec.name, T::schema()));
            }
        }
        let mut v = Names(Vec::new());
        visit_all(&mut v);
        assert_eq!(v.0.len(), ALL.len());
        for ((name, schema), spec) in v.0.iter().zip(ALL) {
            assert_eq!(*name, spec.name);
            assert!(
                schema.starts_with("capstep_msgs/Header header\n"),
                "{name}: {schema}"
            );
        }
    }
}
