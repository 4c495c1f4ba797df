//! The entry checks every sample passes before a node sees it, whatever carries it (the iceoryx2
//! bus between processes, the in-process queues of the lockstep driver): non-finite values, the
//! message type's range checks ([`capstep_msg::InRange`]), the freshness limit of the input port,
//! and the sequence numbers, whose gaps are counted.

use capstep_msg::topics::TopicMessage;

/// What a subscriber saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReceiveStats {
    /// Valid samples handed out.
    pub accepted: u64,
    /// Samples refused because a value was NaN or infinite.
    pub rejected_non_finite: u64,
    /// Samples refused by the message type's range checks.
    pub rejected_out_of_range: u64,
    /// Samples missing according to the sequence numbers (dropped on overflow or never sent).
    pub missing: u64,
    /// Samples refused because their tick was older than the subscriber's freshness limit.
    pub rejected_stale: u64,
}

/// The checks of one subscription.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Gate {
    last_seq: Option<u64>,
    /// The oldest tick age accepted [ticks], when freshness is checked.
    pub max_age_ticks: Option<u64>,
    stats: ReceiveStats,
}

impl Gate {
    /// A gate that refuses samples more than `max_age_ticks` behind the reader's tick.
    pub fn new(max_age_ticks: Option<u64>) -> Self {
        Self {
            max_age_ticks,
            ..Self::default()
        }
    }

    /// Whether `msg` may be handed to the node at bus tick `now_tick`; the refusal and any gap in
    /// the sequence numbers before it are counted. A publisher that restarted numbers from 1
    /// again, which is not a gap.
    pub fn admit<T: TopicMessage>(&mut self, msg: &T, now_tick: u64) -> bool {
        let seq = msg.header().seq;
        if let Some(last) = self.last_seq
            && seq > last + 1
        {
            self.stats.missing += seq - last - 1;
        }
        self.last_seq = Some(seq);
        if !msg.finite() {
            self.stats.rejected_non_finite += 1;
            return false;
        }
        if msg.out_of_range().is_some() {
            self.stats.rejected_out_of_range += 1;
            return false;
        }
        if let Some(max) = self.max_age_ticks
            && now_tick.saturating_sub(msg.header().tick) > max
        {
            self.stats.rejected_stale += 1;
            return false;
        }
        self.stats.accepted += 1;
        true
    }

    /// What the gate saw so far.
    pub fn stats(&self) -> ReceiveStats {
        self.stats
    }
}
