//! The node registry: the one table of capstep's nodes. The CLI (`capstep node NAME`), the
//! launcher's profiles, `capstep replay --node` and `capstep run`'s process group all read it;
//! adding a node is one entry here (and its crate).

use std::process::ExitCode;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::replay::{ReplayError, ReplayReport};

/// What happens when a process exits by itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// An exit stops the group; a failed exit fails the launch.
    Never,
    /// A failed exit restarts the process (up to [`crate::supervisor::launcher::MAX_RESTARTS`] times).
    OnFailure,
    /// Any exit restarts the process (up to [`crate::supervisor::launcher::MAX_RESTARTS`] times).
    Always,
}

/// A node's replay: its re-run on a log, compared with what the log recorded.
pub type ReplayFn = fn(&[u8]) -> Result<ReplayReport, ReplayError>;

/// One node of the stack.
#[derive(Debug)]
pub struct NodeEntry {
    /// The word after `capstep node`, and its name on the bus.
    pub name: &'static str,
    /// What it does.
    pub about: &'static str,
    /// Its command-line arguments.
    pub args: &'static str,
    /// Runs it as a process (under the process driver) with its arguments.
    pub main: fn(&[String]) -> ExitCode,
    /// Re-runs it on the inputs it recorded consuming and compares its outputs (`capstep replay
    /// --node`), for a node whose outputs depend on its recorded inputs only.
    pub replay: Option<ReplayFn>,
    /// In a generated process group: the real-time priority (SCHED_FIFO, 0: normal).
    pub priority: u8,
    /// In a generated process group: the shutdown rank (lower stops first).
    pub stop_order: u32,
    /// The launcher starts the next process only once this one reports it is set up.
    pub wait_ready: bool,
    /// In a generated process group: what happens when it exits.
    pub restart: RestartPolicy,
    /// In a generated process group: whether the group stops when it ends for good.
    pub essential: bool,
}

/// Every node, in the order `capstep node` lists them.
pub static NODES: &[NodeEntry] = &[
    NodeEntry {
        name: "can-io",
        about: "drive commands to CAN frames, device frames to typed samples, at 1 kHz",
        args: "[--socketcan]",
        main: capstep_can_io::main_from_args,
        replay: Some(crate::replay::replay_can_io),
        priority: 80,
        stop_order: 1,
        wait_ready: false,
        // Restarted: the drives latch the last command (their watchdog damps them after
        // watchdog_ms), and the servo re-enables tripped ones.
        restart: RestartPolicy::Always,
        essential: true,
    },
    NodeEntry {
        name: "estimator",
        about: "base orientation, CoM, contact and capture point at 1 kHz",
        args: "[--params FILE.toml]",
        main: capstep_estimator::main_from_args,
        replay: Some(crate::replay::replay_estimator),
        priority: 75,
        stop_order: 2,
        wait_ready: false,
        // Restarted: pattern-gen plans from its own plan while no estimate is fresh.
        restart: RestartPolicy::Always,
        essential: true,
    },
    NodeEntry {
        name: "pattern-gen",
        about: "capture-point control and the footstep-adjusting MPC at 200 Hz",
        args: "[--params FILE.toml] [--steps N] [--step-length M] [--step-width M] [--first-swing left|right] [--start-delay S] [--walk-origin-tick T] [--stall-ms X --stall-every N]",
        main: capstep_pattern_gen::main_from_args,
        replay: Some(crate::replay::replay_pattern_gen),
        priority: 60,
        stop_order: 3,
        wait_ready: false,
        // Restarted: with its walk's time on the bus clock (`--walk-origin-tick`), a new life
        // takes the walk up where the clock has it, from the robot it measures.
        restart: RestartPolicy::Always,
        essential: true,
    },
    NodeEntry {
        name: "wbik",
        about: "whole-body IK and the damping stabilizer at 1 kHz",
        args: "[--params FILE.toml]",
        main: capstep_wbik::main_from_args,
        replay: Some(crate::replay::replay_wbik),
        priority: 75,
        stop_order: 4,
        wait_ready: false,
        // Restarted: the servo holds within two ticks of missing targets.
        restart: RestartPolicy::Always,
        essential: true,
    },
    NodeEntry {
        name: "servo",
        about: "follows the joint targets while a plan is valid, holds safely otherwise, at 1 kHz",
        args: "",
        main: capstep_servo::main_from_args,
        replay: Some(crate::replay::replay_servo),
        priority: 85,
        stop_order: 0,
        wait_ready: false,
        // Restarted: it holds the posture measured at its start, then follows; tripped drives
        // are re-enabled by its sequence.
        restart: RestartPolicy::Always,
        essential: true,
    },
    NodeEntry {
        name: "sim",
        about: "the simulated robot on the virtual CAN bus, with the scenario's pushes and debris",
        args: "--scenario FILE.toml",
        main: capstep_sim::shell::sim_main,
        replay: None,
        // The simulator stands for the robot's physics and drives, which never wait: it runs
        // above every controller process.
        priority: 90,
        stop_order: 8,
        wait_ready: true,
        restart: RestartPolicy::Never,
        essential: true,
    },
    NodeEntry {
        name: "script",
        about: "the scenario's scripted servo commands (no walking controller)",
        args: "--scenario FILE.toml",
        main: capstep_sim::shell::script_main,
        replay: None,
        priority: 85,
        stop_order: 0,
        wait_ready: false,
        restart: RestartPolicy::Never,
        essential: true,
    },
    NodeEntry {
        name: "recorder",
        about: "every topic of the table to MCAP",
        args: "--out FILE.mcap [--meta KEY=VALUE | KEY=@FILE]...",
        main: capstep_recorder::main_from_args,
        replay: Some(crate::replay::replay_recorder),
        priority: 0,
        stop_order: 9,
        wait_ready: true,
        // Control does not depend on it: restarted into a new segment, given up without
        // stopping the group.
        restart: RestartPolicy::Always,
        essential: false,
    },
    NodeEntry {
        name: "viz",
        about: "the topics, the robot's transforms and the paper's markers, live over the Foxglove WebSocket protocol",
        args: "[--port P] [--host H] [--max-rate-hz R]",
        main: capstep_viz::main_from_args,
        replay: None,
        priority: 0,
        stop_order: 9,
        wait_ready: false,
        // Control does not depend on it: restarted (a viewer reconnects), given up without
        // stopping the group.
        restart: RestartPolicy::Always,
        essential: false,
    },
    NodeEntry {
        name: "mock",
        about: "publishes a service's topics at their rates, to isolate the others in tests",
        args: "--service NAME",
        main: capstep_mock::main_from_args,
        replay: None,
        priority: 0,
        stop_order: 5,
        wait_ready: false,
        restart: RestartPolicy::Never,
        essential: true,
    },
];

/// The entry named `name`.
pub fn find(name: &str) -> Option<&'static NodeEntry> {
    NODES.iter().find(|n| n.name == name)
}

/// The names of the nodes, `|`-separated (for usage lines and errors).
pub fn names() -> String {
    NODES.iter().map(|n| n.name).collect::<Vec<_>>().join("|")
}

/// The names of the nodes `capstep replay --node` can re-run.
pub fn replayable() -> Vec<&'static str> {
    NODES
        .iter()
        .filter(|n| n.replay.is_some())
        .map(|n| n.name)
        .collect()
}

/// Re-runs `node` on the log `log` (`capstep replay --node`).
///
/// # Errors
/// [`ReplayError`]: the node is not one the registry can replay, or the log lacks what it needs.
pub fn replay_node(node: &str, log: &[u8]) -> Result<ReplayReport, ReplayError> {
    match find(node).and_then(|n| n.replay) {
        Some(replay) => replay(log),
        None => Err(ReplayError::UnknownNode {
            name: node.to_string(),
            replayable: replayable().join(", "),
        }),
    }
}

/// A node of the registry, as a profile names it.
#[derive(Clone, Copy)]
pub struct NodeName(&'static NodeEntry);

impl NodeName {
    /// The node named `name`, if there is one.
    pub fn of(name: &str) -> Option<Self> {
        find(name).map(Self)
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        self.0.name
    }

    /// Its entry.
    pub fn entry(self) -> &'static NodeEntry {
        self.0
    }
}

impl std::fmt::Debug for NodeName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.0.name)
    }
}

impl PartialEq for NodeName {
    fn eq(&self, other: &Self) -> bool {
        self.0.name == other.0.name
    }
}

impl Eq for NodeName {}

impl Serialize for NodeName {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.0.name)
    }
}

impl<'de> Deserialize<'de> for NodeName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::of(&s).ok_or_else(|| {
            serde::de::Error::custom(format!("unknown node {s:?}, expected one of {}", names()))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_profiles_name_nodes_by_them() {
        for (i, a) in NODES.iter().enumerate() {
            assert!(
                NODES[i + 1..].iter().all(|b| b.name != a.name),
                "{}",
                a.name
            );
        }
        #[derive(Deserialize)]
        struct P {
            node: NodeName,
        }
        let p: P = toml::from_str("node = \"pattern-gen\"").expect("known");
        assert_eq!(p.node.name(), "pattern-gen");
        let e = toml::from_str::<P>("node = \"pattern\"")
            .err()
            .expect("unknown")
            .to_string();
        assert!(e.contains("unknown node \"pattern\""), "{e}");
        assert!(e.contains("can-io|estimator"), "{e}");
        assert_eq!(
            replayable(),
            [
                "can-io",
                "estimator",
                "pattern-gen",
                "wbik",
                "servo",
                "recorder"
            ]
        );
    }
}
