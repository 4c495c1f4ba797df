//! The servo's supervision at 1 kHz: follow the joint targets while the plan they come from is
//! valid and they are fresh, hold the last command safely otherwise, and resume when fresh inputs
//! return. It never waits for its inputs: each tick decides from what has arrived.
//!
//! Lifecycle: `Inactive` (nothing to follow yet: no drive command) -> `Following` -> `Holding`
//! (plan past its horizon, plan not yet valid, or IK targets stale) -> `Following` ...

use serde::Serialize;

/// Joint targets older than this many ticks are stale: the servo holds at most 2 ticks after the
/// first tick whose targets are missing.
pub const MAX_TARGET_AGE_TICKS: u64 = 2;
/// Plans kept while they are not valid yet.
pub const PENDING_PLANS: usize = 8;

/// What the servo does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ServoState {
    /// No valid input yet; drives are not commanded.
    Inactive,
    /// Commanding the IK targets.
    Following,
    /// Holding the last command: a plan or target is missing or out of date.
    Holding,
}

impl ServoState {
    /// The code carried in `ServoStatus.state`.
    pub fn code(self) -> u8 {
        match self {
            ServoState::Inactive => 0,
            ServoState::Following => 1,
            ServoState::Holding => 2,
        }
    }
}

/// Why the servo holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum HoldReason {
    /// No plan covers this tick (none yet, not valid yet, or past its horizon).
    PlanNotValid,
    /// The joint targets are older than [`MAX_TARGET_AGE_TICKS`].
    TargetsStale,
}

impl HoldReason {
    /// The code carried in `ServoStatus.reason` (0: not holding).
    pub fn code(reason: Option<HoldReason>) -> u8 {
        match reason {
            None => 0,
            Some(HoldReason::PlanNotValid) => 1,
            Some(HoldReason::TargetsStale) => 2,
        }
    }
}

/// The validity window of the last plan received, in bus ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanWindow {
    /// Tick whose state it was computed from.
    pub computed_at: u64,
    /// First tick it may be used (logical execution time).
    pub valid_from: u64,
    /// Last tick it covers (its horizon).
    pub valid_until: u64,
}

impl PlanWindow {
    /// Whether `tick` lies in the window.
    pub fn covers(&self, tick: u64) -> bool {
        tick >= self.valid_from && tick <= self.valid_until
    }
}

/// The servo's decision for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoDecision<const J: usize> {
    /// State after this tick.
    pub state: ServoState,
    /// Joint positions to command (the last command while holding) \[rad\].
    pub command: [f64; J],
    /// Ticks since the plan in use was computed (0 without a plan).
    pub plan_age_ticks: u64,
    /// Why it is not following (None while following).
    pub reason: Option<HoldReason>,
}

/// The servo's state machine, for `J` joints.
#[derive(Debug, Clone)]
pub struct ServoSupervisor<const J: usize> {
    state: ServoState,
    plan: Option<PlanWindow>,
    /// Newer plans not valid yet: the current one stays in use until one of them is (logical
    /// execution time). A servo that was held up may find several at once.
    pending: [Option<PlanWindow>; PENDING_PLANS],
    targets: Option<(u64, [f64; J])>,
    last_command: [f64; J],
    transitions: u64,
}

impl<const J: usize> Default for ServoSupervisor<J> {
    fn default() -> Self {
        Self {
            state: ServoState::Inactive,
            plan: None,
            pending: [None; PENDING_PLANS],
            targets: None,
            last_command: [0.0; J],
            transitions: 0,
        }
    }
}

impl<const J: usize> ServoSupervisor<J> {
    /// A supervisor in `Inactive`.
    pub fn new() -> Self {
        Self::default()
    }

    /// A plan arrived. It replaces the plan in use from its `valid_from` tick on; until then the
    /// previous plan stays in use.
    pub fn on_plan(&mut self, plan: PlanWindow) {
        // A free slot, else the oldest pending plan gives way.
        let slot = match self.pending.iter().position(Option::is_none) {
            Some(i) => i,
            None => (0..PENDING_PLANS)
                .min_by_key(|&i| self.pending[i].map_or(0, |p| p.computed_at))
                .unwrap_or(0),
        };
        self.pending[slot] = Some(plan);
    }

    /// Joint targets for `tick` arrived. Non-finite targets are refused (false).
    pub fn on_targets(&mut self, tick: u64, targets: [f64; J]) -> bool {
        if !targets.iter().all(|v| v.is_finite()) {
            return false;
        }
        self.targets = Some((tick, targets));
        true
    }

    /// Decides tick `tick`.
    pub fn step(&mut self, tick: u64) -> ServoDecision<J> {
        // The newest plan that is valid by now replaces the one in use; older ones are dropped,
        // newer ones wait for their tick.
        let due = self
            .pending
            .iter()
            .flatten()
            .filter(|p| p.valid_from <= tick)
            .max_by_key(|p| p.computed_at)
            .copied();
        if let Some(due) = due {
            if self.plan.is_none_or(|c| due.computed_at >= c.computed_at) {
                self.plan = Some(due);
            }
            for slot in &mut self.pending {
                if slot.is_some_and(|p| p.computed_at <= due.computed_at) {
                    *slot = None;
                }
            }
        }
        let plan_ok = self.plan.is_some_and(|p| p.covers(tick));
        let fresh = self
            .targets
            .filter(|(t, _)| tick.saturating_sub(*t) <= MAX_TARGET_AGE_TICKS)
            .map(|(_, q)| q);
        let reason = match (plan_ok, fresh) {
            (false, _) => Some(HoldReason::PlanNotValid),
            (true, None) => Some(HoldReason::TargetsStale),
            (true, Some(_)) => None,
        };
        let next = match (reason, self.state) {
            (None, _) => ServoState::Following,
            (_, ServoState::Inactive) => ServoState::Inactive,
            _ => ServoState::Holding,
        };
        if next != self.state {
            self.transitions += 1;
            self.state = next;
        }
        if let (ServoState::Following, Some(q)) = (next, fresh) {
            self.last_command = q;
        }
        ServoDecision {
            state: next,
            command: self.last_command,
            plan_age_ticks: self.plan.map_or(0, |p| tick.saturating_sub(p.computed_at)),
            reason,
        }
    }

    /// State changes so far.
    pub fn transitions(&self) -> u64 {
        self.transitions
    }
}

/// Position, velocity and torque limits of one joint (the robot model's).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimit {
    /// Lowest position \[rad\].
    pub lower: f64,
    /// Highest position \[rad\].
    pub upper: f64,
    /// Largest speed [rad/s].
    pub velocity: f64,
    /// Largest torque [N m].
    pub effort: f64,
}

/// Share of a joint's torque limit from which its drive counts as saturated.
pub const SATURATED_SHARE: f64 = 0.95;

/// The speed at which a servo at power-on takes the drives from the posture they hold to its
/// first targets \[rad/s\] ([`CommandShaper::start_softly`]). In a walk-in-place process group
/// under `CAPSTEP_STEAL=0.5` the controller came up as late as 0.46 s after the bus's epoch; the
/// robot had sagged in its damped drives meanwhile, and at the knee's 6 rad/s the rise to the
/// targets threw it off the ground. At this speed a 0.1 rad sag takes 0.2 s; a robot already
/// in the targets' posture (a start on time: the first targets within a tick's step of it) is
/// not held back at all.
pub const SOFT_START_SPEED_RADPS: f64 = 0.5;
/// The longest a soft start lasts \[s\]: a joint whose targets already move (a controller that
/// came up after the walk began) is not held to [`SOFT_START_SPEED_RADPS`] for longer.
pub const SOFT_START_MAX_S: f64 = 0.5;

/// Shapes what the servo sends to the drives: each joint's command moves towards the decided one by
/// at most its speed limit per tick (so a command never jumps: not when following starts from the
/// posture held at power-on, nor when following resumes after a hold, where the targets have moved
/// on) and stays within the joint's range. A joint whose drive reports its torque at the limit
/// (from [`SATURATED_SHARE`] of it) gets no command further in that direction: a position loop's
/// torque grows with the command's lead over the joint, so a command that ran on would only wind
/// up, and the joint would jump when its load eased. The drives clamp their torque themselves;
/// this keeps the servo from asking for more. No velocity feed-forward: the drives damp towards
/// zero speed (with the 1 kHz difference of the targets as feed-forward the simulated robot's gait
/// chatters).
#[derive(Debug, Clone)]
pub struct CommandShaper<const J: usize> {
    limits: Vec<JointLimit>,
    dt: f64,
    last: Option<[f64; J]>,
    /// Per joint, catching up at [`SOFT_START_SPEED_RADPS`] (until it has first met its target).
    catching_up: [bool; J],
    /// Shaped ticks left of the soft start ([`SOFT_START_MAX_S`]).
    soft_ticks_left: u64,
    /// Joint-ticks at which a limit changed the command.
    pub limited: u64,
}

impl<const J: usize> CommandShaper<J> {
    /// For joints with `limits` (the first `limits.len()` of `J`), ticks of `dt` \[s\].
    pub fn new(limits: Vec<JointLimit>, dt: f64) -> Self {
        Self {
            limits,
            dt,
            last: None,
            catching_up: [false; J],
            soft_ticks_left: 0,
            limited: 0,
        }
    }

    /// At power-on (not when taking over a walking robot, whose targets have moved on and must be
    /// caught up with at once): from now on each joint's command moves at most at
    /// [`SOFT_START_SPEED_RADPS`] until it has met its target, for at most [`SOFT_START_MAX_S`],
    /// then within the joint's own limits (a later re-enable of the drives, on a robot under
    /// control, catches up at those).
    pub fn start_softly(&mut self) {
        self.catching_up = [true; J];
        self.soft_ticks_left = (SOFT_START_MAX_S / self.dt).round() as u64;
    }

    /// Starts from `q` (the posture the drives hold now) without shaping.
    pub fn reset(&mut self, q: &[f64; J]) {
        self.last = Some(*q);
    }

    /// The command towards `target`, with the drives' measured torques where known (`None` for a
    /// joint whose drive did not report this tick).
    pub fn shape(&mut self, target: &[f64; J], torque: &[Option<f64>; J]) -> [f64; J] {
        let mut pos = *target;
        if self.last.is_some() {
            if self.soft_ticks_left == 0 {
                self.catching_up = [false; J];
            } else {
                self.soft_ticks_left -= 1;
            }
        }
        for (k, l) in self.limits.iter().enumerate().take(J) {
            let mut q = target[k].clamp(l.lower, l.upper);
            if let Some(last) = &self.last {
                let speed = if self.catching_up[k] {
                    l.velocity.min(SOFT_START_SPEED_RADPS)
                } else {
                    l.velocity
                };
                let step = speed * self.dt;
                let free = q;
                q = q.clamp(last[k] - step, last[k] + step);
                if q == free {
                    self.catching_up[k] = false;
                }
                match torque[k] {
                    Some(t) if t >= SATURATED_SHARE * l.effort => q = q.min(last[k]),
                    Some(t) if t <= -SATURATED_SHARE * l.effort => q = q.max(last[k]),
                    _ => {}
                }
            }
            if q != target[k] {
                self.limited += 1;
            }
            pos[k] = q;
        }
        self.last = Some(pos);
        pos
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(at: u64) -> PlanWindow {
        PlanWindow {
            computed_at: at,
            valid_from: at + 5,
            valid_until: at + 1500,
        }
    }

    #[test]
    fn follows_holds_past_the_horizon_and_resumes() {
        let mut s = ServoSupervisor::<2>::new();
        assert_eq!(s.step(0).state, ServoState::Inactive);
        s.on_plan(plan(0));
        s.on_targets(3, [0.1, 0.2]);
        // The plan is not valid before tick 5: still inactive, no command.
        assert_eq!(s.step(3).state, ServoState::Inactive);
        s.on_targets(5, [0.1, 0.2]);
        let d = s.step(5);
        assert_eq!(d.state, ServoState::Following);
        assert_eq!(d.command, [0.1, 0.2]);
        // Targets keep coming but the plan's horizon ends at 1500: hold the last command.
        for t in 6..=1500 {
            s.on_targets(t, [0.3, 0.4]);
            assert_eq!(s.step(t).state, ServoState::Following);
        }
        s.on_targets(1501, [9.0, 9.0]);
        let d = s.step(1501);
        assert_eq!(d.state, ServoState::Holding);
        assert_eq!(d.reason, Some(HoldReason::PlanNotValid));
        assert_eq!(
            d.command,
            [0.3, 0.4],
            "holds, does not follow targets of an expired plan"
        );
        assert_eq!(d.plan_age_ticks, 1501);
        // A new plan brings it back.
        s.on_plan(plan(1600));
        s.on_targets(1605, [0.5, 0.6]);
        let d = s.step(1605);
        assert_eq!(d.state, ServoState::Following);
        assert_eq!(d.command, [0.5, 0.6]);
        assert_eq!(s.transitions(), 3);
    }

    #[test]
    fn the_previous_plan_is_used_until_the_next_is_valid() {
        let mut s = ServoSupervisor::<1>::new();
        s.on_plan(plan(0));
        for t in 5..100 {
            s.on_targets(t, [1.0]);
            if t % 5 == 0 {
                // A plan every 5 ticks, valid 5 ticks after it was computed.
                s.on_plan(plan(t));
            }
            let d = s.step(t);
            assert_eq!(d.state, ServoState::Following, "tick {t}");
            assert!(
                d.plan_age_ticks >= 5 && d.plan_age_ticks < 10,
                "tick {t}: {}",
                d.plan_age_ticks
            );
        }
    }

    #[test]
    fn plans_that_arrive_early_wait_for_their_tick() {
        // A servo held up for a few ticks finds plans computed after the tick it now runs.
        let mut s = ServoSupervisor::<1>::new();
        s.on_plan(plan(0));
        s.on_targets(5, [1.0]);
        assert_eq!(s.step(5).state, ServoState::Following);
        for k in 1..=4 {
            s.on_plan(plan(5 * k));
        }
        s.on_targets(6, [1.0]);
        let d = s.step(6);
        assert_eq!(d.state, ServoState::Following);
        assert_eq!(
            d.plan_age_ticks, 6,
            "plan(5) is due at 10, so plan(0) is still in use"
        );
        s.on_targets(16, [1.0]);
        assert_eq!(
            s.step(16).plan_age_ticks,
            6,
            "plan(10) in use at 16, plan(15) waits"
        );
        s.on_targets(20, [1.0]);
        assert_eq!(s.step(20).plan_age_ticks, 5, "plan(15) at 20");
    }

    #[test]
    fn stale_or_bad_targets_hold() {
        let mut s = ServoSupervisor::<1>::new();
        s.on_plan(plan(0));
        s.on_targets(10, [1.0]);
        assert_eq!(s.step(10).state, ServoState::Following);
        // The targets of tick 11 are the first missing: it holds within 2 ticks of it.
        assert_eq!(s.step(12).state, ServoState::Following);
        let d = s.step(13);
        assert_eq!(d.state, ServoState::Holding);
        assert_eq!(d.reason, Some(HoldReason::TargetsStale));
        assert!(!s.on_targets(20, [f64::NAN]));
        assert_eq!(s.step(20).command, [1.0]);
        assert_eq!(s.step(20).state, ServoState::Holding);
    }

    #[test]
    fn the_shaper_keeps_range_and_speed_and_never_jumps() {
        let limit = JointLimit {
            lower: -1.0,
            upper: 0.5,
            velocity: 2.0,
            effort: 100.0,
        };
        let unknown = [None; 2];
        let mut s = CommandShaper::<2>::new(vec![limit, limit], 1e-3);
        // Without a start, the first command is only clamped to the range.
        assert_eq!(s.shape(&[0.8, -0.2], &unknown), [0.5, -0.2]);
        // From a held posture, a far target is approached at 2 rad/s.
        s.reset(&[0.0, 0.0]);
        let q = s.shape(&[0.3, -0.0005], &unknown);
        assert!((q[0] - 0.002).abs() < 1e-12, "{q:?}");
        assert_eq!(q[1], -0.0005, "within the step: as asked");
        let mut last = q;
        for _ in 0..200 {
            let q = s.shape(&[0.3, -0.0005], &unknown);
            assert!((q[0] - last[0]).abs() <= 0.002 + 1e-12);
            last = q;
        }
        assert_eq!(last, [0.3, -0.0005], "reached within 0.15 s");
        assert!(s.limited >= 150);
    }

    #[test]
    fn a_saturated_joint_gets_no_command_further_into_saturation() {
        let limit = JointLimit {
            lower: -1.0,
            upper: 1.0,
            velocity: 2.0,
            effort: 100.0,
        };
        let mut s = CommandShaper::<3>::new(vec![limit; 3], 1e-3);
        s.reset(&[0.1, 0.1, 0.1]);
        // Joint 0 pushes at its positive limit: its command may come back, not go on. Joint 1
        // at the negative limit: the mirror. Joint 2 below the saturated share: free.
        let torque = [Some(99.0), Some(-96.0), Some(90.0)];
        let q = s.shape(&[0.2, 0.0, 0.2], &torque);
        assert_eq!(
            [q[0], q[1]],
            [0.1, 0.1],
            "held against the saturated direction"
        );
        assert!((q[2] - 0.102).abs() < 1e-12, "{q:?}");
        let q = s.shape(&[0.0, 0.2, 0.0], &torque);
        assert!((q[0] - 0.098).abs() < 1e-12, "eases off: {q:?}");
        assert!((q[1] - 0.102).abs() < 1e-12, "eases off: {q:?}");
        assert!((q[2] - 0.1).abs() < 1e-12, "{q:?}");
        // Unknown torque (no fresh report): speed and range only.
        let q = s.shape(&[0.2, 0.2, 0.0], &[None; 3]);
        assert!((q[0] - 0.1).abs() < 1e-12, "{q:?}");
        assert!((q[1] - 0.104).abs() < 1e-12, "{q:?}");
    }

    #[test]
    fn a_soft_start_raises_a_sagged_posture_slowly_once_then_the_joints_limits_hold() {
        let limit = JointLimit {
            lower: -2.0,
            upper: 2.0,
            velocity: 6.0,
            effort: 100.0,
        };
        let unknown = [None; 2];
        let mut s = CommandShaper::<2>::new(vec![limit, limit], 1e-3);
        s.start_softly();
        // The knee sagged 0.1 rad from the targets: approached at 0.5 rad/s, not at 6.
        s.reset(&[1.17, 0.0]);
        let mut last = [1.17, 0.0];
        let mut ticks = 0;
        while last != [1.07, 0.0] {
            let q = s.shape(&[1.07, 0.0], &unknown);
            assert!((q[0] - last[0]).abs() <= SOFT_START_SPEED_RADPS * 1e-3 + 1e-12);
            last = q;
            ticks += 1;
            assert!(ticks < 1000, "never caught up: {q:?}");
        }
        // 0.1 rad at 0.5 rad/s (a last tick for what rounding leaves of the sum of steps).
        assert!((200..=201).contains(&ticks), "{ticks}");
        // Caught up: the joints' own speed from then on, and after a later reset too.
        let q = s.shape(&[1.2, 0.0], &unknown);
        assert!((q[0] - 1.076).abs() < 1e-12, "{q:?}");
        s.reset(&[0.0, 0.0]);
        let q = s.shape(&[1.0, 0.0], &unknown);
        assert!((q[0] - 0.006).abs() < 1e-12, "{q:?}");

        // Each joint on its own: one already met is free while another still catches up; and
        // targets that run away (a walk already under way) are chased softly for 0.5 s only.
        let mut s = CommandShaper::<2>::new(vec![limit, limit], 1e-3);
        s.start_softly();
        s.reset(&[0.0, 0.0]);
        let q = s.shape(&[0.0, 1.0], &unknown);
        assert_eq!(q, [0.0, 0.0005]);
        let q = s.shape(&[1.0, 1.0], &unknown);
        assert!(
            (q[0] - 0.006).abs() < 1e-12 && (q[1] - 0.001).abs() < 1e-12,
            "{q:?}"
        );
        let mut target = 1.0;
        let mut q = q;
        for _ in 2..500 {
            target += 0.002;
            q = s.shape(&[target, target], &unknown);
        }
        assert!(q[1] < 0.26, "still soft in its first 0.5 s: {q:?}");
        let before = q[1];
        let q = s.shape(&[target + 0.002, target + 0.002], &unknown);
        assert!(
            (q[1] - before - 0.006).abs() < 1e-9,
            "free after 0.5 s: {q:?}"
        );

        // A start on time (the targets within a step of the posture) is not held back at all.
        let mut s = CommandShaper::<2>::new(vec![limit, limit], 1e-3);
        s.start_softly();
        s.reset(&[1.07, 0.0]);
        assert_eq!(s.shape(&[1.0702, 0.0], &unknown), [1.0702, 0.0]);
        let q = s.shape(&[1.2, 0.0], &unknown);
        assert!((q[0] - 1.0762).abs() < 1e-12, "{q:?}");
    }
}
