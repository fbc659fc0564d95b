//! Transports: the [`Link`] trait and MAVLink over an `embedded_io` byte stream.

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkReader};

use super::{Inbound, Outbound};

/// A message transport for [`super::Agent::step`].
pub trait Link {
    /// Transport failure (not garbage on the wire, which is skipped).
    type Error;

    /// The next decoded message if one is available now, `Ok(None)` if not. Must not block for
    /// long: the agent's heartbeat and failsafe run between calls.
    fn recv(&mut self) -> Result<Option<(MavHeader, Inbound)>, Self::Error>;

    /// Sends one message as MAVLink 2 with `header`.
    fn send(&mut self, header: MavHeader, msg: &Outbound) -> Result<(), Self::Error>;
}

/// Error of a [`SerialLink`]: the byte stream's own error.
#[derive(Debug, PartialEq, Eq)]
pub enum SerialError<RE, WE> {
    /// Reading failed.
    Read(RE),
    /// Writing failed.
    Write(WE),
}

impl<RE: core::fmt::Debug, WE: core::fmt::Debug> core::fmt::Display for SerialError<RE, WE> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            SerialError::Read(e) => write!(f, "serial read failed: {e:?}"),
            SerialError::Write(e) => write!(f, "serial write failed: {e:?}"),
        }
    }
}

impl<RE: core::fmt::Debug, WE: core::fmt::Debug> core::error::Error for SerialError<RE, WE> {}

/// The read half wrapped so that a real error can be told apart from "no byte available".
///
/// Convention: the byte source returns `Ok(0)` when it has nothing to give right now (a UART
/// with an empty receive FIFO, the end of a test buffer). mavlink's reader reports that as an
/// end-of-stream error, after which it keeps its partial frame; [`SerialLink::recv`] turns it
/// into `Ok(None)`.
struct Source<R: embedded_io::ErrorType> {
    inner: R,
    error: Option<R::Error>,
}

#[cfg(not(feature = "std"))]
impl<R: embedded_io::ErrorType> embedded_io::ErrorType for Source<R> {
    type Error = embedded_io::ErrorKind;
}

#[cfg(not(feature = "std"))]
impl<R: embedded_io::Read> embedded_io::Read for Source<R> {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        self.inner.read(buf).map_err(|e| {
            self.error = Some(e);
            embedded_io::ErrorKind::Other
        })
    }
}

#[cfg(feature = "std")]
impl<R: embedded_io::Read> std::io::Read for Source<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.inner.read(buf).map_err(|e| {
            self.error = Some(e);
            std::io::Error::other("byte source failed")
        })
    }
}

/// Header and decoded payload of a CRC-checked frame.
pub(crate) fn decode_raw(raw: &MAVLinkMessageRaw) -> (MavHeader, Inbound) {
    let header = MavHeader {
        system_id: raw.system_id(),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    (header, Inbound::decode(raw.message_id(), raw.payload()))
}

/// MAVLink over an `embedded_io` byte stream: a UART, a socket, a test buffer.
///
/// Reads with one `MavlinkReader` (it buffers ahead, so the stream must not be read elsewhere),
/// accepting MAVLink 1 and 2 frames of the common dialect (CRC checked with its `CRC_EXTRA`;
/// anything else is skipped as garbage); writes MAVLink 2 frames with one `write_all` each. The reader must return `Ok(0)` instead of blocking when it has no
/// data (see the module docs of the firmware UART driver for an example).
pub struct SerialLink<R: embedded_io::Read, W: embedded_io::Write> {
    reader: MavlinkReader<Source<R>>,
    writer: W,
}

impl<R: embedded_io::Read, W: embedded_io::Write> SerialLink<R, W> {
    /// A link reading from `reader` and writing to `writer`.
    pub fn new(reader: R, writer: W) -> Self {
        SerialLink {
            reader: MavlinkReader::new(Source {
                inner: reader,
                error: None,
            }),
            writer,
        }
    }

    /// The write half.
    pub fn writer(&mut self) -> &mut W {
        &mut self.writer
    }

    /// The read half.
    pub fn reader(&self) -> &R {
        &self.reader.get_ref().inner
    }

    /// The read half, mutably (for feeding a test source; reading from it directly would skip
    /// the bytes the link buffers).
    pub fn reader_mut(&mut self) -> &mut R {
        &mut self.reader.get_mut().inner
    }
}

impl<R: embedded_io::Read, W: embedded_io::Write> Link for SerialLink<R, W> {
    type Error = SerialError<R::Error, W::Error>;

    fn recv(&mut self) -> Result<Option<(MavHeader, Inbound)>, Self::Error> {
        match self.reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => Ok(Some(decode_raw(&raw))),
            Err(_) => match self.reader.get_mut().error.take() {
                Some(e) => Err(SerialError::Read(e)),
                None => Ok(None),
            },
        }
    }

    fn send(&mut self, header: MavHeader, msg: &Outbound) -> Result<(), Self::Error> {
        let mut raw = MAVLinkV2MessageRaw::new();
        match msg {
            Outbound::Heartbeat(h) => raw.serialize_message_data(header, h),
            Outbound::Setpoint(s) => raw.serialize_message_data(header, s),
            Outbound::Command(c) => raw.serialize_message_data(header, c),
        }
        self.writer
            .write_all(raw.raw_bytes())
            .map_err(SerialError::Write)?;
        self.writer.flush().map_err(SerialError::Write)
    }
}
