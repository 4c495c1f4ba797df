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

/// Publishers whose numbering a gate follows apart on a topic many nodes publish (the topic
/// table allows at most 16 publishers).
const NAMED_PUBLISHERS: usize = 16;

/// The checks of one subscription.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Gate {
    last_seq: Option<u64>,
    /// Per named publisher ([`capstep_msg::Stamped::publisher_name`]): a key of its name (0: a
    /// free slot) and its last sequence number.
    named: [(u64, Option<u64>); NAMED_PUBLISHERS],
    /// The oldest tick age accepted \[ticks\], when freshness is checked.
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
        let mut gap = 0;
        if let Some(last) = self.last_seq_of(msg.publisher_name()) {
            if let Some(l) = *last
                && seq > l + 1
            {
                gap = seq - l - 1;
            }
            *last = Some(seq);
        }
        self.stats.missing += gap;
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

    /// The last sequence number seen of the publisher named `name` (of any, unnamed), to compare
    /// and update. None past [`NAMED_PUBLISHERS`] names: their gaps are not counted.
    fn last_seq_of(&mut self, name: Option<&[u8; 32]>) -> Option<&mut Option<u64>> {
        let Some(name) = name else {
            return Some(&mut self.last_seq);
        };
        // FNV-1a, never 0 (a free slot).
        let key = name
            .iter()
            .fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
                (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
            })
            .max(1);
        let i = self.named.iter().position(|&(k, _)| k == key || k == 0)?;
        self.named[i].0 = key;
        Some(&mut self.named[i].1)
    }

    /// What the gate saw so far.
    pub fn stats(&self) -> ReceiveStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use capstep_msg::{Header, JointState, NodeStep, name_bytes};

    fn step(node: &str, seq: u64) -> NodeStep {
        NodeStep {
            header: Header {
                seq,
                ..Header::default()
            },
            node: name_bytes(node),
            ..NodeStep::default()
        }
    }

    #[test]
    fn gaps_are_counted_per_named_publisher_and_per_topic_otherwise() {
        // Two nodes' step records interleaved, each numbered on its own: no gap, until one of
        // the estimator's is lost.
        let mut g = Gate::default();
        for (node, seq) in [
            ("servo", 7),
            ("estimator", 1),
            ("servo", 8),
            ("estimator", 2),
        ] {
            assert!(g.admit(&step(node, seq), 0));
        }
        assert_eq!(g.stats().missing, 0);
        assert!(g.admit(&step("estimator", 4), 0));
        assert!(g.admit(&step("servo", 9), 0));
        assert_eq!(g.stats().missing, 1);
        // A restarted node numbers from 1 again: not a gap.
        assert!(g.admit(&step("servo", 1), 0));
        assert_eq!(g.stats().missing, 1);
        // One publisher's topic: a jump is a gap, whatever came first.
        let mut g = Gate::default();
        for seq in [40, 41, 44] {
            let mut m = JointState::default();
            m.header.seq = seq;
            assert!(g.admit(&m, 0));
        }
        assert_eq!(g.stats().missing, 2);
    }
}
