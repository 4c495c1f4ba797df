//! The subset of the DBC format the robot's bus description uses (nodes, messages, little-endian
//! signals with factor/offset/range, comments, the `GenMsgCycleTime` attribute), and the encoder
//! and decoder driven by it: the DBC file is the only description of the frames.

use crate::Frame;

/// Why a DBC text cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("DBC line {line}: {what}")]
pub struct DbcError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub what: String,
}

/// Why a frame cannot be encoded or decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodecError {
    /// No message of the DBC has this identifier.
    #[error("unknown CAN id 0x{0:03x}")]
    UnknownId(u32),
    /// The frame's length is not the message's.
    #[error("{message}: {len} data bytes, the DBC says {expected}")]
    WrongLength {
        /// Message name.
        message: &'static str,
        /// Bytes received.
        len: usize,
        /// Bytes the message has.
        expected: usize,
    },
    /// A value is not finite or outside the signal's range.
    #[error("{message}.{signal} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// Message name.
        message: &'static str,
        /// Signal name.
        signal: &'static str,
        /// The value.
        value: f64,
        /// Lower bound from the DBC.
        min: f64,
        /// Upper bound from the DBC.
        max: f64,
    },
    /// The wrong number of values for the message.
    #[error("{message}: {got} values for {expected} signals")]
    SignalCount {
        /// Message name.
        message: &'static str,
        /// Values given.
        got: usize,
        /// Signals of the message.
        expected: usize,
    },
}

/// One signal of a message (names borrow from the DBC text).
#[derive(Debug, Clone, PartialEq)]
pub struct Signal<'a> {
    /// Name.
    pub name: &'a str,
    /// Position of the least significant bit (little-endian numbering).
    pub start: u32,
    /// Width in bits.
    pub len: u32,
    /// Two's complement.
    pub signed: bool,
    /// Physical = raw * factor + offset.
    pub factor: f64,
    /// Physical = raw * factor + offset.
    pub offset: f64,
    /// Physical range.
    pub min: f64,
    /// Physical range.
    pub max: f64,
    /// Unit.
    pub unit: &'a str,
    /// Receiving nodes.
    pub receivers: Vec<&'a str>,
}

/// One message of the DBC.
#[derive(Debug, Clone, PartialEq)]
pub struct Message<'a> {
    /// 11-bit identifier.
    pub id: u32,
    /// Name.
    pub name: &'a str,
    /// Data bytes.
    pub size: usize,
    /// Sending node.
    pub sender: &'a str,
    /// Cycle time \[ms\] (`GenMsgCycleTime`; 0 for event-driven).
    pub cycle_ms: u32,
    /// Signals in DBC order.
    pub signals: Vec<Signal<'a>>,
}

/// A parsed DBC. Its names borrow from the text: the robot's is compiled in
/// ([`crate::ROBOT_DBC`]), so its frames are encoded and decoded by a `Dbc<'static>`, whose errors
/// name messages and signals without copying them.
#[derive(Debug, Clone, PartialEq)]
pub struct Dbc<'a> {
    /// Node names (`BU_`).
    pub nodes: Vec<&'a str>,
    /// Messages in DBC order.
    pub messages: Vec<Message<'a>>,
}

fn parse_signal(rest: &str, line: usize) -> Result<Signal<'_>, DbcError> {
    let err = |what: &str| DbcError {
        line,
        what: format!("{what} in signal `{}`", rest.trim()),
    };
    // NAME : start|len@order sign (factor,offset) [min|max] "unit" receivers
    let (name, spec) = rest.split_once(':').ok_or_else(|| err("no ':'"))?;
    let name = name.trim();
    if name.contains(' ') {
        return Err(err("multiplexed signals are not supported"));
    }
    let spec = spec.trim();
    let (layout, spec) = spec.split_once(' ').ok_or_else(|| err("no layout"))?;
    let (start, layout) = layout.split_once('|').ok_or_else(|| err("no '|'"))?;
    let (len, order) = layout.split_once('@').ok_or_else(|| err("no '@'"))?;
    let start: u32 = start.parse().map_err(|_| err("bad start bit"))?;
    let len: u32 = len.parse().map_err(|_| err("bad length"))?;
    let signed = match order {
        "1+" => false,
        "1-" => true,
        "0+" | "0-" => return Err(err("big-endian signals are not supported")),
        _ => return Err(err("bad byte order/sign")),
    };
    if len == 0 || len > 64 || start + len > 8 * crate::MAX_DATA as u32 {
        return Err(err("bit range outside a frame"));
    }
    let spec = spec.trim();
    let (scale, spec) = spec
        .strip_prefix('(')
        .and_then(|s| s.split_once(')'))
        .ok_or_else(|| err("no (factor,offset)"))?;
    let (factor, offset) = scale
        .split_once(',')
        .ok_or_else(|| err("bad (factor,offset)"))?;
    let factor: f64 = factor.trim().parse().map_err(|_| err("bad factor"))?;
    let offset: f64 = offset.trim().parse().map_err(|_| err("bad offset"))?;
    if factor == 0.0 || !factor.is_finite() || !offset.is_finite() {
        return Err(err("factor must be finite and non-zero"));
    }
    let (range, spec) = spec
        .trim()
        .strip_prefix('[')
        .and_then(|s| s.split_once(']'))
        .ok_or_else(|| err("no [min|max]"))?;
    let (min, max) = range.split_once('|').ok_or_else(|| err("bad [min|max]"))?;
    let min: f64 = min.trim().parse().map_err(|_| err("bad min"))?;
    let max: f64 = max.trim().parse().map_err(|_| err("bad max"))?;
    let (unit, receivers) = spec
        .trim()
        .strip_prefix('"')
        .and_then(|s| s.split_once('"'))
        .ok_or_else(|| err("no unit"))?;
    Ok(Signal {
        name,
        start,
        len,
        signed,
        factor,
        offset,
        min,
        max,
        unit,
        receivers: receivers
            .split(',')
            .map(str::trim)
            .filter(|r| !r.is_empty())
            .collect(),
    })
}

impl<'a> Dbc<'a> {
    /// Parses DBC text; names borrow from it.
    ///
    /// # Errors
    /// [`DbcError`] with the line of the first construct it cannot use.
    pub fn parse(text: &'a str) -> Result<Self, DbcError> {
        let mut nodes = Vec::new();
        let mut messages: Vec<Message> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let l = raw.trim();
            let err = |what: String| DbcError { line, what };
            if let Some(rest) = l.strip_prefix("BU_:") {
                nodes = rest.split_whitespace().collect();
            } else if let Some(rest) = l.strip_prefix("BO_ ") {
                let mut words = rest.split_whitespace();
                let id: u32 = words
                    .next()
                    .and_then(|w| w.parse().ok())
                    .ok_or_else(|| err("BO_ needs a numeric id".into()))?;
                let name = words
                    .next()
                    .and_then(|w| w.strip_suffix(':'))
                    .ok_or_else(|| err("BO_ needs `NAME:`".into()))?;
                let size: usize = words
                    .next()
                    .and_then(|w| w.parse().ok())
                    .ok_or_else(|| err("BO_ needs a size".into()))?;
                let sender = words
                    .next()
                    .ok_or_else(|| err("BO_ needs a sender".into()))?;
                if id > 0x7ff {
                    return Err(err(format!("{name}: only 11-bit ids are used, got {id}")));
                }
                if size > crate::MAX_DATA {
                    return Err(err(format!(
                        "{name}: {size} bytes; a frame carries at most {} bytes",
                        crate::MAX_DATA
                    )));
                }
                if messages.iter().any(|m| m.id == id || m.name == name) {
                    return Err(err(format!("{name}: id {id} or name defined twice")));
                }
                messages.push(Message {
                    id,
                    name,
                    size,
                    sender,
                    cycle_ms: 0,
                    signals: Vec::new(),
                });
            } else if let Some(rest) = l.strip_prefix("SG_ ") {
                let signal = parse_signal(rest, line)?;
                let m = messages
                    .last_mut()
                    .ok_or_else(|| err("SG_ before any BO_".into()))?;
                if (signal.start + signal.len) as usize > m.size * 8 {
                    return Err(err(format!(
                        "{}.{} does not fit in {} bytes",
                        m.name, signal.name, m.size
                    )));
                }
                m.signals.push(signal);
            } else if let Some(rest) = l.strip_prefix("BA_ \"GenMsgCycleTime\" BO_ ") {
                let mut words = rest.trim_end_matches(';').split_whitespace();
                let id: u32 = words
                    .next()
                    .and_then(|w| w.parse().ok())
                    .ok_or_else(|| err("cycle time needs an id".into()))?;
                let ms: u32 = words
                    .next()
                    .and_then(|w| w.parse().ok())
                    .ok_or_else(|| err("cycle time needs a value".into()))?;
                let m = messages
                    .iter_mut()
                    .find(|m| m.id == id)
                    .ok_or_else(|| err(format!("cycle time for unknown id {id}")))?;
                m.cycle_ms = ms;
            }
        }
        for m in &messages {
            if !nodes.contains(&m.sender) {
                return Err(DbcError {
                    line: 0,
                    what: format!("{}: sender {} is not a node (BU_)", m.name, m.sender),
                });
            }
        }
        Ok(Self { nodes, messages })
    }

    /// The message with identifier `id`.
    pub fn by_id(&self, id: u32) -> Option<&Message<'a>> {
        self.messages.iter().find(|m| m.id == id)
    }

    /// The message called `name`.
    pub fn by_name(&self, name: &str) -> Option<&Message<'a>> {
        self.messages.iter().find(|m| m.name == name)
    }
}

impl Signal<'_> {
    fn raw_bounds(&self) -> (i64, i64) {
        if self.signed {
            (-(1i64 << (self.len - 1)), (1i64 << (self.len - 1)) - 1)
        } else if self.len == 64 {
            (0, i64::MAX)
        } else {
            (0, (1i64 << self.len) - 1)
        }
    }

    /// The signal's bits, at bit 0. A message is at most 8 bytes ([`MAX_DATA`](crate::MAX_DATA))
    /// and a signal fits in its message (both checked when parsing), so every signal is a shift
    /// and a mask of the frame's word.
    fn mask(&self) -> u64 {
        if self.len >= 64 {
            !0
        } else {
            (1u64 << self.len) - 1
        }
    }

    fn read(&self, word: u64) -> f64 {
        let raw = (word >> self.start) & self.mask();
        let value = if self.signed && self.len < 64 && raw & (1 << (self.len - 1)) != 0 {
            (raw | (!0u64 << self.len)) as i64
        } else {
            raw as i64
        };
        value as f64 * self.factor + self.offset
    }

    fn write(&self, word: u64, raw: i64) -> u64 {
        let mask = self.mask();
        (word & !(mask << self.start)) | ((raw as u64 & mask) << self.start)
    }
}

impl Message<'static> {
    /// Packs one value per signal (DBC order) into a frame.
    ///
    /// # Errors
    /// [`CodecError::OutOfRange`] for a non-finite value or one outside the signal's range,
    /// [`CodecError::SignalCount`] for the wrong number of values.
    pub fn encode(&self, values: &[f64]) -> Result<Frame, CodecError> {
        if values.len() != self.signals.len() {
            return Err(CodecError::SignalCount {
                message: self.name,
                got: values.len(),
                expected: self.signals.len(),
            });
        }
        let mut frame = Frame::new(self.id, self.size);
        let mut word = 0;
        for (s, &v) in self.signals.iter().zip(values) {
            let out_of_range = || CodecError::OutOfRange {
                message: self.name,
                signal: s.name,
                value: v,
                min: s.min,
                max: s.max,
            };
            let half_step = 0.5 * s.factor.abs();
            if !v.is_finite() || v < s.min - half_step || v > s.max + half_step {
                return Err(out_of_range());
            }
            let raw = ((v - s.offset) / s.factor).round();
            let (lo, hi) = s.raw_bounds();
            if raw < lo as f64 || raw > hi as f64 {
                return Err(out_of_range());
            }
            word = s.write(word, raw as i64);
        }
        frame.set_word(word);
        Ok(frame)
    }

    /// Packs values as a sensor does: each is clamped into its signal's range (a sensor
    /// saturates); only a non-finite value is an error.
    ///
    /// # Errors
    /// As [`Self::encode`], for non-finite values.
    pub fn encode_saturating(&self, values: &[f64]) -> Result<Frame, CodecError> {
        let mut clamped = [0.0; 16];
        let n = values.len().min(clamped.len());
        for (k, (c, &v)) in clamped.iter_mut().zip(values).enumerate() {
            *c = match self.signals.get(k) {
                Some(s) if v.is_finite() => v.clamp(s.min, s.max),
                _ => v,
            };
        }
        self.encode(&clamped[..n])
    }

    /// Unpacks every signal (DBC order) into `out`.
    ///
    /// # Errors
    /// [`CodecError::WrongLength`] when the frame is not this message's size,
    /// [`CodecError::OutOfRange`] for a raw value outside the DBC range.
    pub fn decode_into(&self, frame: &Frame, out: &mut [f64]) -> Result<(), CodecError> {
        if frame.len() != self.size {
            return Err(CodecError::WrongLength {
                message: self.name,
                len: frame.len(),
                expected: self.size,
            });
        }
        if out.len() != self.signals.len() {
            return Err(CodecError::SignalCount {
                message: self.name,
                got: out.len(),
                expected: self.signals.len(),
            });
        }
        let word = frame.word();
        for (s, o) in self.signals.iter().zip(out.iter_mut()) {
            let v = s.read(word);
            let half_step = 0.5 * s.factor.abs();
            if v < s.min - half_step || v > s.max + half_step {
                return Err(CodecError::OutOfRange {
                    message: self.name,
                    signal: s.name,
                    value: v,
                    min: s.min,
                    max: s.max,
                });
            }
            *o = v;
        }
        Ok(())
    }

    /// [`Self::decode_into`] into a new vector.
    ///
    /// # Errors
    /// As [`Self::decode_into`].
    pub fn decode(&self, frame: &Frame) -> Result<Vec<f64>, CodecError> {
        let mut out = vec![0.0; self.signals.len()];
        self.decode_into(frame, &mut out)?;
        Ok(out)
    }

    /// Index of the signal called `name`.
    pub fn signal(&self, name: &str) -> Option<usize> {
        self.signals.iter().position(|s| s.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DBC: &str = r#"
BU_: A B
BO_ 291 TEST: 8 A
 SG_ POS : 0|24@1- (1E-06,0) [-8.388608|8.388607] "rad" B
 SG_ U : 24|16@1+ (0.01,-10) [-10|645.35] "" B
 SG_ FLAG : 40|1@1+ (1,0) [0|1] "" B
 SG_ S4 : 41|4@1- (1,0) [-8|7] "" B
BA_ "GenMsgCycleTime" BO_ 291 5;
"#;

    #[test]
    fn round_trips_within_half_a_step_and_packs_little_endian() {
        let dbc = Dbc::parse(DBC).expect("parse");
        let m = dbc.by_name("TEST").expect("TEST");
        assert_eq!((m.id, m.size, m.cycle_ms, m.signals.len()), (291, 8, 5, 4));
        let f = m.encode(&[-1.0, 2.5, 1.0, -3.0]).expect("encode");
        // -1.0 rad = -1_000_000 = 0xF0BDC0 in 24 bits, least significant byte first.
        assert_eq!(&f.data()[..3], &[0xc0, 0xbd, 0xf0]);
        let back = m.decode(&f).expect("decode");
        for (a, b) in back.iter().zip([-1.0, 2.5, 1.0, -3.0]) {
            assert!((a - b).abs() < 1e-9, "{back:?}");
        }
    }

    #[test]
    fn rejects_bad_values_lengths_and_text() {
        let dbc = Dbc::parse(DBC).expect("parse");
        let m = dbc.by_name("TEST").expect("TEST");
        for bad in [f64::NAN, 9.0, -9.0] {
            let e = m.encode(&[bad, 0.0, 0.0, 0.0]).expect_err("range");
            assert!(
                matches!(e, CodecError::OutOfRange { signal: "POS", .. }),
                "{e}"
            );
        }
        let mut short = Frame::new(291, 7);
        short.data_mut().fill(0);
        assert!(matches!(
            m.decode(&short),
            Err(CodecError::WrongLength { len: 7, .. })
        ));
        let e = Dbc::parse("BU_: A\nBO_ 1 X: 8 A\n SG_ Y : 0|8@0+ (1,0) [0|1] \"\" A\n")
            .expect_err("big endian");
        assert_eq!(e.line, 3);
        let e = Dbc::parse("BU_: A\nBO_ 1 X: 2 A\n SG_ Y : 8|16@1+ (1,0) [0|1] \"\" A\n")
            .expect_err("fit");
        assert!(e.what.contains("does not fit"), "{e}");
        assert!(Dbc::parse("BU_: A\nBO_ 1 X: 8 C\n").is_err());
        let e = Dbc::parse("BU_: A\nBO_ 1 X: 64 A\n").expect_err("FD length");
        assert!(e.what.contains("at most 8 bytes"), "{e}");
    }

    #[test]
    fn a_frame_shorter_than_eight_bytes_keeps_no_bits_beyond_its_length() {
        let dbc = Dbc::parse(
            "BU_: A\nBO_ 2 X: 3 A\n SG_ LO : 0|8@1+ (1,0) [0|255] \"\" A\n \
             SG_ HI : 16|8@1- (1,0) [-128|127] \"\" A\n",
        )
        .expect("parse");
        let m = dbc.by_name("X").expect("X");
        let f = m.encode(&[200.0, -2.0]).expect("encode");
        assert_eq!(f.data(), &[200, 0, 0xfe]);
        assert_eq!(f.word(), 0x00fe_00c8);
        assert_eq!(m.decode(&f).expect("decode"), vec![200.0, -2.0]);
        let mut g = Frame::new(2, 3);
        g.set_word(!0);
        assert_eq!((g.data(), g.word()), (&[0xff; 3][..], 0x00ff_ffff));
    }
}
