//! The robot's CAN channels (`buses.toml`): which node is on which channel, which message travels
//! where, and the load of each channel computed from the DBC's frame sizes and cycle times.

use crate::dbc::{Dbc, Message};
use capstep_config::params::{ParamError, deserialize_table, parse_toml_table};

/// Highest load a channel may carry: above it arbitration delays grow and a retransmission no
/// longer fits the 1 ms cycle.
pub const MAX_LOAD: f64 = 0.8;
/// The node that is on every channel (the can-io service).
pub const MASTER: &str = "CANIO";

/// One channel of `buses.toml`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelConfig {
    /// Interface name (`can0`).
    pub name: String,
    /// Arbitration bit rate [bit/s].
    pub nominal_bitrate: u32,
    /// CAN FD data-phase bit rate [bit/s], 0 for classic CAN.
    pub data_bitrate: u32,
    /// DBC nodes on this channel (the master is on all).
    pub nodes: Vec<String>,
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    channel: Vec<ChannelConfig>,
}

/// The load of one channel.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelLoad {
    /// Interface name.
    pub name: String,
    /// Share of the bus time taken by the frames at their cycle times (worst-case stuffing).
    pub load: f64,
    /// Frames per second.
    pub frames_per_s: f64,
}

/// Why a channel layout is refused.
#[derive(Debug, thiserror::Error)]
pub enum LayoutError {
    /// A key is malformed or out of range.
    #[error("buses.toml: {0}")]
    Config(#[from] ParamError),
    /// A channel would carry more than [`MAX_LOAD`].
    #[error(
        "buses.toml: channel {channel} would be loaded {:.1} % ({frames_per_s:.0} frames/s), more than the {:.0} % allowed",
        load * 100.0,
        MAX_LOAD * 100.0
    )]
    Overloaded {
        /// Channel name.
        channel: String,
        /// Its load.
        load: f64,
        /// Its frames per second.
        frames_per_s: f64,
    },
}

/// Time one frame of `len` data bytes occupies the bus \[s\], with worst-case bit stuffing, an
/// 11-bit identifier and the 3-bit interframe space. `data_bitrate` 0 means classic CAN;
/// otherwise CAN FD with bit-rate switching from the BRS bit to the CRC delimiter.
pub fn frame_time_s(len: usize, nominal_bitrate: u32, data_bitrate: u32) -> f64 {
    let n = 8 * len as u32;
    if data_bitrate == 0 {
        // SOF..CRC (34 + n bits are subject to stuffing) + CRC delimiter, ACK, EOF, IFS.
        let bits = 47 + n + (34 + n - 1) / 4;
        return f64::from(bits) / f64::from(nominal_bitrate);
    }
    // Arbitration phase: SOF, id, RRS, IDE, FDF, res, BRS (17 bits, up to 4 stuff bits); after
    // the data phase: CRC delimiter, ACK, ACK delimiter, EOF and IFS (13 bits).
    let nominal = 17 + 4 + 13;
    let crc = if len <= 16 { 17 } else { 21 };
    // Data phase: ESI, DLC, data with dynamic stuffing, stuff count, CRC with fixed stuff bits.
    let data = 5 + n + (5 + n - 1) / 4 + 4 + crc + (4 + crc).div_ceil(4);
    f64::from(nominal) / f64::from(nominal_bitrate) + f64::from(data) / f64::from(data_bitrate)
}

/// The checked channel layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Channels in file order.
    pub channels: Vec<ChannelConfig>,
    /// For each DBC message (DBC order), the channels it travels on.
    pub routes: Vec<Vec<usize>>,
    /// The load of each channel.
    pub loads: Vec<ChannelLoad>,
}

fn range(key: String, value: f64, allowed: &str) -> LayoutError {
    // The key names a list element and the node, so it is built here rather than static.
    LayoutError::Config(ParamError::Parse {
        key,
        message: format!("{value} is out of range: allowed is {allowed}"),
    })
}

impl Layout {
    /// Reads and checks a layout against the DBC: bit rates, every node on exactly one channel,
    /// every message routed, every channel at most [`MAX_LOAD`].
    ///
    /// # Errors
    /// [`LayoutError`] naming the key or the channel.
    pub fn parse(text: &str, dbc: &Dbc<'_>) -> Result<Self, LayoutError> {
        let file: File = deserialize_table(parse_toml_table(text)?)?;
        let channels = file.channel;
        if channels.is_empty() {
            return Err(range("channel".into(), 0.0, "at least one [[channel]]"));
        }
        for (i, c) in channels.iter().enumerate() {
            if !(10_000..=1_000_000).contains(&c.nominal_bitrate) {
                return Err(range(
                    format!("channel[{i}].nominal_bitrate"),
                    f64::from(c.nominal_bitrate),
                    "10000..=1000000 bit/s",
                ));
            }
            if c.data_bitrate != 0 && !(c.nominal_bitrate..=8_000_000).contains(&c.data_bitrate) {
                return Err(range(
                    format!("channel[{i}].data_bitrate"),
                    f64::from(c.data_bitrate),
                    "0 (classic CAN) or nominal_bitrate..=8000000 bit/s",
                ));
            }
            for n in &c.nodes {
                if !dbc.nodes.contains(&n.as_str()) || n == MASTER {
                    return Err(range(
                        format!("channel[{i}].nodes ({n})"),
                        0.0,
                        "a node of robot.dbc other than CANIO",
                    ));
                }
            }
        }
        for n in dbc.nodes.iter().filter(|&&n| n != MASTER) {
            let on = channels
                .iter()
                .filter(|c| c.nodes.iter().any(|x| x == n))
                .count();
            if on != 1 {
                return Err(range(
                    format!("channel.nodes ({n})"),
                    on as f64,
                    "every DBC node on exactly one channel",
                ));
            }
        }
        let routes: Vec<Vec<usize>> = dbc.messages.iter().map(|m| route(m, &channels)).collect();
        for (m, r) in dbc.messages.iter().zip(&routes) {
            if r.is_empty() {
                return Err(range(
                    format!("channel.nodes ({})", m.name),
                    0.0,
                    "a channel for every message's sender or receivers",
                ));
            }
        }
        let mut loads: Vec<ChannelLoad> = channels
            .iter()
            .map(|c| ChannelLoad {
                name: c.name.clone(),
                load: 0.0,
                frames_per_s: 0.0,
            })
            .collect();
        for (m, r) in dbc.messages.iter().zip(&routes) {
            if m.cycle_ms == 0 {
                continue;
            }
            let rate = 1000.0 / f64::from(m.cycle_ms);
            for &c in r {
                let ch = &channels[c];
                loads[c].frames_per_s += rate;
                loads[c].load += rate * frame_time_s(m.size, ch.nominal_bitrate, ch.data_bitrate);
            }
        }
        if let Some(l) = loads.iter().find(|l| l.load > MAX_LOAD) {
            return Err(LayoutError::Overloaded {
                channel: l.name.clone(),
                load: l.load,
                frames_per_s: l.frames_per_s,
            });
        }
        Ok(Self {
            channels,
            routes,
            loads,
        })
    }

    /// The shipped layout ([`crate::BUSES_TOML`]) for the shipped DBC.
    ///
    /// # Errors
    /// Only if the shipped files disagree, which the crate's tests rule out.
    pub fn robot(dbc: &Dbc<'_>) -> Result<Self, LayoutError> {
        Self::parse(crate::BUSES_TOML, dbc)
    }
}

fn route(m: &Message<'_>, channels: &[ChannelConfig]) -> Vec<usize> {
    let on = |c: &ChannelConfig, node: &str| c.nodes.iter().any(|n| n == node);
    channels
        .iter()
        .enumerate()
        .filter(|(_, c)| {
            if m.sender == MASTER {
                m.signals
                    .iter()
                    .flat_map(|s| &s.receivers)
                    .any(|r| on(c, r))
            } else {
                on(c, m.sender)
            }
        })
        .map(|(i, _)| i)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dbc() -> Dbc<'static> {
        Dbc::parse(crate::ROBOT_DBC).expect("robot.dbc")
    }

    #[test]
    fn frame_times_match_the_bit_counts() {
        // Classic 8-byte frame, worst-case stuffing: 135 bits.
        assert!((frame_time_s(8, 1_000_000, 0) - 135e-6).abs() < 1e-12);
        // FD with BRS 1/5 Mbit/s: 34 nominal bits + 113 data bits.
        assert!((frame_time_s(8, 1_000_000, 5_000_000) - (34e-6 + 113.0 / 5e6)).abs() < 1e-12);
        assert!(frame_time_s(16, 1_000_000, 5_000_000) < frame_time_s(8, 1_000_000, 0));
    }

    #[test]
    fn the_robot_layout_fits_and_routes_every_message() {
        let d = dbc();
        let layout = Layout::robot(&d).expect("layout");
        assert_eq!(layout.channels.len(), 3);
        for l in &layout.loads {
            assert!(l.load > 0.2 && l.load <= MAX_LOAD, "{l:?}");
        }
        // The sync frame reaches every channel, a knee's command only the right leg's.
        let sync = d
            .messages
            .iter()
            .position(|m| m.name == "SYNC")
            .expect("SYNC");
        assert_eq!(layout.routes[sync], vec![0, 1, 2]);
        let knee = d
            .messages
            .iter()
            .position(|m| m.name == "JOINT_CMD_R_KNEE")
            .expect("knee");
        assert_eq!(layout.routes[knee], vec![0]);
    }

    #[test]
    fn overloaded_and_malformed_layouts_are_refused() {
        let d = dbc();
        // Classic CAN cannot carry a leg at 1 kHz.
        let classic = crate::BUSES_TOML.replace("data_bitrate = 5000000", "data_bitrate = 0");
        let e = Layout::parse(&classic, &d).expect_err("overloaded");
        assert!(
            e.to_string().contains("channel can0") && e.to_string().contains("80 %"),
            "{e}"
        );
        let LayoutError::Overloaded { load, .. } = e else {
            panic!("overloaded")
        };
        // 12 drive frames, the sync and the status share: well over the bus.
        assert!(load > 1.7 && load < 1.9, "classic CAN load {load}");
        // Everything on one channel.
        let one = "[[channel]]\nname = \"can0\"\nnominal_bitrate = 1000000\ndata_bitrate = 5000000\nnodes = [";
        let all: Vec<String> = d
            .nodes
            .iter()
            .filter(|&&n| n != MASTER)
            .map(|n| format!("\"{n}\""))
            .collect();
        let e = Layout::parse(&format!("{one}{}]\n", all.join(", ")), &d).expect_err("one channel");
        assert!(matches!(e, LayoutError::Overloaded { .. }), "{e}");
        let e = Layout::parse(&crate::BUSES_TOML.replacen("1000000", "2000000", 1), &d)
            .expect_err("bitrate");
        assert!(e.to_string().contains("channel[0].nominal_bitrate"), "{e}");
        let e =
            Layout::parse(&crate::BUSES_TOML.replacen("\"IMU\", ", "", 1), &d).expect_err("IMU");
        assert!(e.to_string().contains("IMU"), "{e}");
    }
}
