//! MAVLink 2 frames in and out of a UDP datagram: every incoming frame is checked (start
//! marker, length, flags, CRC with the message's CRC_EXTRA, the message known to the common
//! dialect, and with a key its signature and timestamp) before it is decoded; what fails is
//! refused with the reason, counted by the bridge, and never acted on.

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message as _, SigningData};

/// MAVLink 2's start marker.
const STX_V2: u8 = 0xFD;
/// MAVLink 1's (refused: the bridge speaks MAVLink 2).
const STX_V1: u8 = 0xFE;
/// Start marker, length, flags, sequence, system, component, message id (3 bytes).
const HEADER: usize = 10;
const CRC: usize = 2;
const SIGNATURE: usize = 13;
/// Incompatibility flag: the frame is signed.
const IFLAG_SIGNED: u8 = 0x01;

/// Why an incoming frame was refused (the report counts them under these names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// A MAVLink 1 frame.
    Mavlink1,
    /// Bytes that do not start a frame.
    NotMavlink,
    /// Shorter than its length byte says.
    Truncated,
    /// Incompatibility flags this bridge does not know.
    UnknownFlags,
    /// A message id the common dialect does not have.
    UnknownMessage,
    BadCrc,
    /// Fields the message cannot have (an enum value out of range).
    Undecodable,
    /// Not signed, while the bridge has a key.
    Unsigned,
    /// Signed with another key.
    BadSignature,
    /// Signed with the key but with a timestamp not newer than the last one of its stream.
    Replayed,
}

impl Refusal {
    pub fn name(self) -> &'static str {
        match self {
            Refusal::Mavlink1 => "mavlink1",
            Refusal::NotMavlink => "not_mavlink",
            Refusal::Truncated => "truncated",
            Refusal::UnknownFlags => "unknown_flags",
            Refusal::UnknownMessage => "unknown_message",
            Refusal::BadCrc => "bad_crc",
            Refusal::Undecodable => "undecodable",
            Refusal::Unsigned => "unsigned",
            Refusal::BadSignature => "bad_signature",
            Refusal::Replayed => "replayed",
        }
    }
}

/// A checked incoming frame.
#[derive(Debug, Clone)]
pub struct Frame {
    pub system_id: u32,
    pub component_id: u8,
    pub msg: MavMessage,
}

/// The key and the replay state of a signed link.
pub struct Signing {
    key: [u8; 32],
    data: SigningData,
}

impl Signing {
    pub fn new(key: [u8; 32]) -> Signing {
        let config = mavlink::SigningConfig::new(key, 0, true, false);
        Signing {
            key,
            data: SigningData::from_config(config),
        }
    }
}

/// The frames of one datagram, each checked.
pub fn parse(mut buf: &[u8], signing: Option<&Signing>) -> Vec<Result<Frame, Refusal>> {
    let mut out = vec![];
    while !buf.is_empty() {
        let (r, used) = next(buf, signing);
        out.push(r);
        if used == 0 {
            break;
        }
        buf = &buf[used..];
    }
    out
}

/// The first frame of `buf` and how many bytes it took (0: the rest is not usable; on a
/// stream, `Truncated` with 0 means that the frame has not all arrived yet).
pub fn next(buf: &[u8], signing: Option<&Signing>) -> (Result<Frame, Refusal>, usize) {
    match buf[0] {
        STX_V2 => {}
        STX_V1 => return (Err(Refusal::Mavlink1), 0),
        _ => return (Err(Refusal::NotMavlink), 0),
    }
    if buf.len() < HEADER + CRC {
        return (Err(Refusal::Truncated), 0);
    }
    let (len, flags) = (buf[1] as usize, buf[2]);
    if flags & !IFLAG_SIGNED != 0 {
        return (Err(Refusal::UnknownFlags), 0);
    }
    let signed = flags & IFLAG_SIGNED != 0;
    let total = HEADER + len + CRC + if signed { SIGNATURE } else { 0 };
    if buf.len() < total {
        return (Err(Refusal::Truncated), 0);
    }
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.as_mut_slice()[..total].copy_from_slice(&buf[..total]);
    let id = raw.message_id();
    if MavMessage::default_message_from_id(id).is_none() {
        return (Err(Refusal::UnknownMessage), total);
    }
    if !raw.has_valid_crc::<MavMessage>() {
        return (Err(Refusal::BadCrc), total);
    }
    if let Some(s) = signing {
        if !signed {
            return (Err(Refusal::Unsigned), total);
        }
        let mut sig = [0u8; 6];
        raw.calculate_signature(&s.key, &mut sig);
        if sig != raw.signature_value() {
            return (Err(Refusal::BadSignature), total);
        }
        if !s.data.verify_signature(&raw) {
            return (Err(Refusal::Replayed), total);
        }
    }
    match MavMessage::parse(MavlinkVersion::V2, id, raw.payload()) {
        Ok(msg) => (
            Ok(Frame {
                system_id: raw.system_id(),
                component_id: raw.component_id(),
                msg,
            }),
            total,
        ),
        Err(_) => (Err(Refusal::Undecodable), total),
    }
}

/// The datagram of `msg` from (`system_id`, `component_id`) with sequence `seq`, signed when
/// the link has a key.
pub fn encode(
    msg: &MavMessage,
    system_id: u8,
    component_id: u8,
    seq: u8,
    signing: Option<&Signing>,
    out: &mut Vec<u8>,
) {
    out.clear();
    let header = MavHeader {
        system_id: system_id as u32,
        component_id,
        sequence: seq,
    };
    // Writing into a Vec cannot fail.
    let _ = mavlink::write_v2_msg_signed(out, header, msg, signing.map(|s| &s.data));
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn hb() -> MavMessage {
        crate::bridge::telemetry::heartbeat(
            crate::bridge::telemetry::VehicleType::Quadrotor,
            crate::bridge::telemetry::StackMode::Mission,
            true,
            false,
        )
    }

    #[test]
    fn an_encoded_frame_parses_back() {
        let mut b = vec![];
        encode(&hb(), 7, 1, 3, None, &mut b);
        let f = parse(&b, None);
        assert_eq!(f.len(), 1);
        let f = f[0].as_ref().unwrap();
        assert_eq!((f.system_id, f.component_id), (7, 1));
        assert!(matches!(f.msg, MavMessage::HEARTBEAT(_)));
    }

    #[test]
    fn a_flipped_bit_fails_the_crc() {
        let mut b = vec![];
        encode(&hb(), 7, 1, 3, None, &mut b);
        b[12] ^= 0x10;
        assert_eq!(parse(&b, None)[0].as_ref().unwrap_err(), &Refusal::BadCrc);
    }

    #[test]
    fn short_v1_and_garbage_are_refused() {
        let mut b = vec![];
        encode(&hb(), 7, 1, 3, None, &mut b);
        assert_eq!(
            parse(&b[..b.len() - 1], None)[0].as_ref().unwrap_err(),
            &Refusal::Truncated
        );
        assert_eq!(
            parse(&[0xFE, 9, 0, 0], None)[0].as_ref().unwrap_err(),
            &Refusal::Mavlink1
        );
        assert_eq!(
            parse(b"hello", None)[0].as_ref().unwrap_err(),
            &Refusal::NotMavlink
        );
    }

    #[test]
    fn with_a_key_unsigned_foreign_and_replayed_frames_are_refused() {
        let ours = Signing::new([7; 32]);
        let theirs = Signing::new([8; 32]);
        let mut b = vec![];
        encode(&hb(), 255, 190, 0, None, &mut b);
        assert_eq!(
            parse(&b, Some(&ours))[0].as_ref().unwrap_err(),
            &Refusal::Unsigned
        );
        encode(&hb(), 255, 190, 0, Some(&theirs), &mut b);
        assert_eq!(
            parse(&b, Some(&ours))[0].as_ref().unwrap_err(),
            &Refusal::BadSignature
        );
        let sender = Signing::new([7; 32]);
        encode(&hb(), 255, 190, 0, Some(&sender), &mut b);
        assert!(parse(&b, Some(&ours))[0].is_ok());
        // The same frame again: its timestamp is not newer.
        assert_eq!(
            parse(&b, Some(&ours))[0].as_ref().unwrap_err(),
            &Refusal::Replayed
        );
        encode(&hb(), 255, 190, 1, Some(&sender), &mut b);
        assert!(parse(&b, Some(&ours))[0].is_ok(), "the next one is fresh");
    }

    #[test]
    fn two_frames_in_one_datagram() {
        let (mut a, mut b) = (vec![], vec![]);
        encode(&hb(), 1, 1, 0, None, &mut a);
        let ping = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        });
        encode(&ping, 255, 190, 0, None, &mut b);
        a.extend_from_slice(&b);
        let f = parse(&a, None);
        assert_eq!(f.len(), 2);
        assert!(matches!(
            f[1].as_ref().unwrap().msg,
            MavMessage::PARAM_REQUEST_LIST(_)
        ));
    }
}
