//! What a viewer may send: a `geometry_msgs/msg/Twist` on [`CMD_VEL_TOPIC`], as Foxglove's Teleop
//! panel publishes it, taken as a velocity command for `plan/walk`.
//!
//! Nothing else is accepted. A message on another topic, of another schema or encoding, one that
//! does not decode, or one whose speeds the robot cannot follow (beyond `[drive]`, or a
//! component it has no use for: vertical speed, roll or pitch rate) is refused with its reason:
//! the viz node counts it and logs it, and sends nothing.

use capstep_common::footstep::VelocityCommand;
use capstep_common::params::WalkingParams;
use serde::Deserialize;

/// The one topic a client may publish on.
pub const CMD_VEL_TOPIC: &str = "/cmd_vel";
/// The schema names a Twist comes under: ROS 2's, and ROS 1's (which the Teleop panel uses with a
/// server that is not a ROS bridge).
pub const TWIST_SCHEMAS: [&str; 2] = ["geometry_msgs/msg/Twist", "geometry_msgs/Twist"];
/// The message encodings the server offers its clients.
pub const ENCODINGS: [&str; 2] = ["json", "cdr"];

/// One message a client published.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClientMessage {
    /// The topic of the client's channel.
    pub topic: String,
    /// Its message encoding.
    pub encoding: String,
    /// Its schema name.
    pub schema_name: String,
    /// The message.
    pub payload: Vec<u8>,
}

/// Why a client's message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// Not [`CMD_VEL_TOPIC`].
    #[error("topic {0:?}: a client may publish only on {CMD_VEL_TOPIC}")]
    Topic(String),
    /// Not a Twist.
    #[error("schema {0:?} on {CMD_VEL_TOPIC}: must be geometry_msgs/msg/Twist")]
    Schema(String),
    /// Neither JSON nor CDR.
    #[error("encoding {0:?} on {CMD_VEL_TOPIC}: must be json or cdr")]
    Encoding(String),
    /// The payload does not decode as a Twist.
    #[error("a malformed Twist on {CMD_VEL_TOPIC}: {0}")]
    Malformed(String),
    /// A speed the robot cannot follow.
    #[error("a Twist out of range on {CMD_VEL_TOPIC}: {0}")]
    OutOfRange(String),
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Twist {
    linear: Vector3,
    angular: Vector3,
}

fn decode(m: &ClientMessage) -> Result<Twist, Refusal> {
    match m.encoding.as_str() {
        "json" => serde_json::from_slice(&m.payload).map_err(|e| Refusal::Malformed(e.to_string())),
        "cdr" => {
            let malformed = |e: capstep_msg::CdrError| Refusal::Malformed(e.to_string());
            let mut r = capstep_msg::CdrReader::new(&m.payload).map_err(malformed)?;
            let mut v = [0.0; 6];
            for x in &mut v {
                *x = f64::from_le_bytes(r.take::<8>().map_err(malformed)?);
            }
            r.finish().map_err(malformed)?;
            let [x, y, z, ax, ay, az] = v;
            Ok(Twist {
                linear: Vector3 { x, y, z },
                angular: Vector3 {
                    x: ax,
                    y: ay,
                    z: az,
                },
            })
        }
        other => Err(Refusal::Encoding(other.to_string())),
    }
}

/// The velocity command of a client's message: forward `linear.x`, leftward `linear.y`, turning
/// `angular.z`, within `params.drive`.
///
/// # Errors
/// [`Refusal`]: why it is not one.
pub fn velocity_command(
    m: &ClientMessage,
    params: &WalkingParams,
) -> Result<VelocityCommand, Refusal> {
    if m.topic != CMD_VEL_TOPIC {
        return Err(Refusal::Topic(m.topic.clone()));
    }
    if !TWIST_SCHEMAS.contains(&m.schema_name.as_str()) {
        return Err(Refusal::Schema(m.schema_name.clone()));
    }
    let t = decode(m)?;
    for (name, v) in [
        ("linear.z", t.linear.z),
        ("angular.x", t.angular.x),
        ("angular.y", t.angular.y),
    ] {
        if v != 0.0 {
            return Err(Refusal::OutOfRange(format!(
                "{name} = {v}: must be 0 (a walking robot follows linear.x, linear.y and angular.z)"
            )));
        }
    }
    let cmd = VelocityCommand {
        vx_mps: t.linear.x,
        vy_mps: t.linear.y,
        yaw_rate_rps: t.angular.z,
    };
    capstep_common::walk::check_velocity(&cmd, params)
        .map_err(|e| Refusal::OutOfRange(e.to_string()))?;
    Ok(cmd)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn json(text: &str) -> ClientMessage {
        ClientMessage {
            topic: CMD_VEL_TOPIC.into(),
            encoding: "json".into(),
            schema_name: TWIST_SCHEMAS[0].into(),
            payload: text.as_bytes().to_vec(),
        }
    }

    fn cdr(v: [f64; 6]) -> ClientMessage {
        let mut w = capstep_msg::CdrWriter::new();
        for x in v {
            w.put(x.to_le_bytes());
        }
        ClientMessage {
            encoding: "cdr".into(),
            payload: w.bytes().to_vec(),
            ..json("")
        }
    }

    #[test]
    fn a_twist_in_either_encoding_is_a_velocity_command() {
        let p = WalkingParams::paper();
        let want = VelocityCommand {
            vx_mps: 0.2,
            vy_mps: -0.03,
            yaw_rate_rps: 0.1,
        };
        let j = json(r#"{"linear":{"x":0.2,"y":-0.03,"z":0},"angular":{"x":0,"y":0,"z":0.1}}"#);
        assert_eq!(velocity_command(&j, &p), Ok(want));
        let ros1 = ClientMessage {
            schema_name: TWIST_SCHEMAS[1].into(),
            ..j
        };
        assert_eq!(velocity_command(&ros1, &p), Ok(want));
        assert_eq!(
            velocity_command(&cdr([0.2, -0.03, 0.0, 0.0, 0.0, 0.1]), &p),
            Ok(want)
        );
        // Components left out are zero, as in ROS.
        let short = json(r#"{"linear":{"x":0.1},"angular":{}}"#);
        assert_eq!(velocity_command(&short, &p).expect("ok").vx_mps, 0.1);
    }

    #[test]
    fn anything_else_is_refused_with_its_reason() {
        let p = WalkingParams::paper();
        let ok = r#"{"linear":{"x":0.1,"y":0,"z":0},"angular":{"x":0,"y":0,"z":0}}"#;
        let refused = |m: ClientMessage| velocity_command(&m, &p).expect_err("refused");
        assert!(matches!(
            refused(ClientMessage {
                topic: "plan/walk".into(),
                ..json(ok)
            }),
            Refusal::Topic(_)
        ));
        assert!(matches!(
            refused(ClientMessage {
                schema_name: "std_msgs/msg/String".into(),
                ..json(ok)
            }),
            Refusal::Schema(_)
        ));
        assert!(matches!(
            refused(ClientMessage {
                encoding: "protobuf".into(),
                ..json(ok)
            }),
            Refusal::Encoding(_)
        ));
        for bad in [
            "{",
            r#"{"linear":{"x":"fast"},"angular":{}}"#,
            r#"{"linear":{"x":0.1,"w":1},"angular":{}}"#,
            r#"{"linear":{"x":0.1}}"#,
        ] {
            assert!(matches!(refused(json(bad)), Refusal::Malformed(_)), "{bad}");
        }
        let mut short = cdr([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]);
        short.payload.truncate(20);
        assert!(matches!(refused(short), Refusal::Malformed(_)));
        for (v, what) in [
            ([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], "vx_mps"),
            ([-0.2, 0.0, 0.0, 0.0, 0.0, 0.0], "vx_mps"),
            ([0.0, 0.5, 0.0, 0.0, 0.0, 0.0], "vy_mps"),
            ([0.0, 0.0, 0.0, 0.0, 0.0, 1.0], "yaw_rate_rps"),
            ([0.0, 0.0, 0.1, 0.0, 0.0, 0.0], "linear.z"),
            ([0.0, 0.0, 0.0, 0.0, 0.2, 0.0], "angular.y"),
            ([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], "vx_mps"),
        ] {
            let e = refused(cdr(v));
            assert!(
                matches!(&e, Refusal::OutOfRange(why) if why.contains(what)),
                "{v:?}: {e}"
            );
        }
    }
}
