//! The telemetry the agent reads, decoded straight from MAVLink payload bytes.
//!
//! This is the logical side of the wire: the links check framing and CRC with mavlink's reader
//! and hand over `(message id, payload)`; [`Inbound::decode`] keeps only the fields the agent
//! uses. Decoding the payload here rather than with the generated `MavMessage::parse` does two
//! things: `DEBUG_FLOAT_ARRAY.data` (the PoI state) is a MAVLink 2 *extension* field, which
//! mavlink 0.21 only generates with `mav2-message-extensions` — a feature that also makes
//! `mavlink-bindgen` a normal dependency and breaks `no_std` builds; and the firmware does not
//! link the decoder of every common-dialect message.
//!
//! Payload layout is MAVLink's: base fields sorted by type size (stable), then extension fields
//! in declaration order, little-endian; MAVLink 2 strips trailing zero bytes, so a short payload
//! is read as if zero-padded.

use super::POI_CHUNK;

/// `LOCAL_POSITION_NED` message id.
pub const ID_LOCAL_POSITION_NED: u32 = 32;
/// `ATTITUDE` message id.
pub const ID_ATTITUDE: u32 = 30;
/// `BATTERY_STATUS` message id.
pub const ID_BATTERY_STATUS: u32 = 147;
/// `SYSTEM_TIME` message id.
pub const ID_SYSTEM_TIME: u32 = 2;
/// `HEARTBEAT` message id.
pub const ID_HEARTBEAT: u32 = 0;
/// `COMMAND_ACK` message id.
pub const ID_COMMAND_ACK: u32 = 77;
/// `DEBUG_FLOAT_ARRAY` message id.
pub const ID_DEBUG_FLOAT_ARRAY: u32 = 350;

/// Length of the `DEBUG_FLOAT_ARRAY.name` field.
pub const DEBUG_NAME_LEN: usize = 10;
/// Offset of `DEBUG_FLOAT_ARRAY.data` in the payload (`time_usec` u64, `array_id` u16,
/// `name` char\[10\]).
const DEBUG_DATA_OFFSET: usize = 20;
/// Longest payload the agent reads (`DEBUG_FLOAT_ARRAY` with all of `data`).
const MAX_PAYLOAD: usize = DEBUG_DATA_OFFSET + 4 * POI_CHUNK;

/// A received message, reduced to what the agent uses.
// No allocator to box the 232-byte PoI chunk into, and only one `Inbound` lives at a time.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Inbound {
    /// `LOCAL_POSITION_NED`.
    LocalPosition {
        /// `time_boot_ms`.
        time_boot_ms: u32,
        /// `x, y, z` (north, east, down), m.
        ned: [f32; 3],
    },
    /// `ATTITUDE`.
    Attitude {
        /// `time_boot_ms`.
        time_boot_ms: u32,
        /// `yaw`, rad.
        yaw: f32,
    },
    /// `BATTERY_STATUS`.
    Battery {
        /// `energy_consumed`, hJ (−1: not provided).
        energy_consumed: i32,
    },
    /// `SYSTEM_TIME`.
    SystemTime {
        /// `time_boot_ms`.
        time_boot_ms: u32,
    },
    /// `DEBUG_FLOAT_ARRAY`.
    DebugFloatArray {
        /// `time_usec`.
        time_usec: u64,
        /// `array_id`.
        array_id: u16,
        /// `name`, NUL-padded.
        name: [u8; DEBUG_NAME_LEN],
        /// `data`.
        data: [f32; POI_CHUNK],
    },
    /// `HEARTBEAT`.
    Heartbeat {
        /// `custom_mode` (PX4: main mode << 16 | sub mode << 24).
        custom_mode: u32,
        /// `base_mode` flags.
        base_mode: u8,
    },
    /// `COMMAND_ACK`.
    CommandAck {
        /// `command`.
        command: u16,
        /// `result` (`MAV_RESULT`).
        result: u8,
    },
    /// A valid frame of another message.
    Other {
        /// Its message id.
        message_id: u32,
    },
}

/// `payload` zero-padded (or cut) to `N` bytes.
fn padded<const N: usize>(payload: &[u8]) -> [u8; N] {
    let mut b = [0u8; N];
    let n = payload.len().min(N);
    b[..n].copy_from_slice(&payload[..n]);
    b
}

fn u32_at(b: &[u8], i: usize) -> u32 {
    match b.get(i..i + 4) {
        Some(&[a, b, c, d]) => u32::from_le_bytes([a, b, c, d]),
        _ => 0,
    }
}

fn f32_at(b: &[u8], i: usize) -> f32 {
    f32::from_bits(u32_at(b, i))
}

impl Inbound {
    /// Decodes the payload of message `message_id` (CRC already checked). Never fails: unknown
    /// ids are [`Inbound::Other`], short payloads read as zero-padded.
    pub fn decode(message_id: u32, payload: &[u8]) -> Inbound {
        match message_id {
            ID_LOCAL_POSITION_NED => {
                let b = padded::<16>(payload);
                Inbound::LocalPosition {
                    time_boot_ms: u32_at(&b, 0),
                    ned: [f32_at(&b, 4), f32_at(&b, 8), f32_at(&b, 12)],
                }
            }
            ID_ATTITUDE => {
                let b = padded::<16>(payload);
                Inbound::Attitude {
                    time_boot_ms: u32_at(&b, 0),
                    yaw: f32_at(&b, 12),
                }
            }
            ID_BATTERY_STATUS => {
                let b = padded::<8>(payload);
                Inbound::Battery {
                    energy_consumed: u32_at(&b, 4) as i32,
                }
            }
            ID_SYSTEM_TIME => {
                let b = padded::<12>(payload);
                Inbound::SystemTime {
                    time_boot_ms: u32_at(&b, 8),
                }
            }
            ID_DEBUG_FLOAT_ARRAY => {
                let b = padded::<MAX_PAYLOAD>(payload);
                let time_usec = u64::from(u32_at(&b, 0)) | (u64::from(u32_at(&b, 4)) << 32);
                let mut name = [0u8; DEBUG_NAME_LEN];
                name.copy_from_slice(&b[10..10 + DEBUG_NAME_LEN]);
                let mut data = [0.0f32; POI_CHUNK];
                for (j, v) in data.iter_mut().enumerate() {
                    *v = f32_at(&b, DEBUG_DATA_OFFSET + 4 * j);
                }
                Inbound::DebugFloatArray {
                    time_usec,
                    array_id: u16::from_le_bytes([b[8], b[9]]),
                    name,
                    data,
                }
            }
            ID_HEARTBEAT => {
                let b = padded::<9>(payload);
                Inbound::Heartbeat {
                    custom_mode: u32_at(&b, 0),
                    base_mode: b[6],
                }
            }
            ID_COMMAND_ACK => {
                let b = padded::<3>(payload);
                Inbound::CommandAck {
                    command: u16::from_le_bytes([b[0], b[1]]),
                    result: b[2],
                }
            }
            message_id => Inbound::Other { message_id },
        }
    }
}
