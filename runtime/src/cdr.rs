//! The encoding of samples outside shared memory: each sample type's ROS 2 message schema
//! (`ros2msg`) made from its full field list (`Message::LAYOUT`, checked at compile time to
//! cover every byte), and each sample as CDR: the four-byte little-endian encapsulation
//! header, then the sample's bytes as they are. repr(C) on this target and CDR align every
//! field to its size, so the layout is the encoding, and Foxglove and PlotJuggler decode it
//! without plugins. run.mcap and the Zenoh bridge carry samples so.

use crate::msg::{Field, Message, HEADER_LAYOUT};

/// The ROS 2 package the schemas are named in.
const PACKAGE: &str = "flightloop";

/// CDR encapsulation: plain CDR, little endian.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The ROS 2 schema name of sample type `name`: `flightloop/msg/VehicleState`.
pub fn schema_name(name: &str) -> String {
    format!("{PACKAGE}/msg/{name}")
}

fn field_line(out: &mut String, f: &Field) {
    // ROS 2 field names start with a letter: `_pad` is written `pad`.
    let name = f.name.trim_start_matches('_');
    let ty = f.prim.ros2();
    match f.len {
        1 => out.push_str(&format!("{ty} {name}\n")),
        n => out.push_str(&format!("{ty}[{n}] {name}\n")),
    }
}

/// The ROS 2 message definition of `T` (ros2msg, with the header's definition appended as
/// the format requires for a nested type).
pub fn ros2_schema<T: Message>() -> String {
    let mut s = format!("{PACKAGE}/Header header\n");
    for f in T::LAYOUT {
        field_line(&mut s, f);
    }
    s.push_str(&"=".repeat(80));
    s.push_str(&format!("\nMSG: {PACKAGE}/Header\n"));
    for f in HEADER_LAYOUT {
        field_line(&mut s, f);
    }
    s
}

/// The CDR encoding of `sample` into `buf` (cleared first).
pub fn cdr<T: Message>(sample: &T, buf: &mut Vec<u8>) {
    buf.clear();
    buf.extend_from_slice(&CDR_LE);
    // SAFETY: a Message is repr(C) plain data whose layout covers every byte (no padding:
    // `message!` checks `LAYOUT` against its size), so all its bytes are initialised.
    let bytes = unsafe {
        core::slice::from_raw_parts(sample as *const T as *const u8, core::mem::size_of::<T>())
    };
    buf.extend_from_slice(bytes);
}

/// The sample a CDR message encodes, if it has `T`'s size (the tests' and replay's decoder).
pub fn from_cdr<T: Message>(data: &[u8]) -> Option<T> {
    let body = data.strip_prefix(&CDR_LE[..])?;
    if body.len() != core::mem::size_of::<T>() {
        return None;
    }
    let mut s = T::default();
    // SAFETY: `s` is plain data of exactly `body.len()` bytes, every bit pattern of its
    // fields (integers and floats) is valid.
    unsafe {
        core::ptr::copy_nonoverlapping(
            body.as_ptr(),
            &mut s as *mut T as *mut u8,
            core::mem::size_of::<T>(),
        );
    }
    Some(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Control, Synthetic};

    // The flight types' schemas and encodings are tested where they are declared
    // (flightloop_stack::msg); these use the runtime's own.

    #[test]
    fn the_schema_names_every_field_in_order() {
        let s = ros2_schema::<Control>();
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines[0], "flightloop/Header header");
        assert_eq!(lines[1], "uint32 kind");
        assert!(lines.contains(&"uint64 seed"));
        assert!(lines.contains(&"float64 loss_good"));
        assert!(lines.contains(&"MSG: flightloop/Header"));
        assert_eq!(*lines.last().unwrap(), "uint32 instance");
        // `_pad` gets a name ROS 2 accepts.
        assert!(s.contains("uint32 pad\n"), "{s}");
        assert!(ros2_schema::<Synthetic>().contains("float64[13] values\n"));
    }

    #[test]
    fn cdr_is_the_encapsulation_then_the_bytes_and_decodes_back() {
        let mut s = Synthetic::default();
        s.header.seq = 7;
        s.values[2] = 3.5;
        let mut buf = vec![];
        cdr(&s, &mut buf);
        assert_eq!(&buf[..4], &CDR_LE);
        assert_eq!(buf.len(), 4 + core::mem::size_of::<Synthetic>());
        // seq is the first uint64 after the encapsulation, little endian.
        assert_eq!(u64::from_le_bytes(buf[4..12].try_into().unwrap()), 7);
        // values[2] sits right after the 48-byte header and two doubles.
        let at = 4 + 48 + 16;
        assert_eq!(f64::from_le_bytes(buf[at..at + 8].try_into().unwrap()), 3.5);
        assert_eq!(from_cdr::<Synthetic>(&buf), Some(s));
        assert_eq!(from_cdr::<Control>(&buf), None);
    }
}
