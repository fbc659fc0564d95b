//! UDP companion-computer mode (feature `std`): the agent on a host next to the autopilot, or
//! flying `agsc sitl` on `127.0.0.1:(14540 + k)`.
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use agsc_infer::agent::{udp, AgentConfig, DefaultAgent};
//! use agsc_infer::Policy;
//! let bytes = std::fs::read("uav0.agsc")?;
//! let policy = Policy::from_bytes(&bytes)?;
//! let config = AgentConfig::for_blob(policy.blob());
//! let mut agent = Box::new(DefaultAgent::new(policy, config)?);
//! let mut link = udp::UdpLink::connect("udpout:127.0.0.1:14540")?;
//! udp::fly(&mut agent, &mut link, |_decision| true)?;
//! # Ok(())
//! # }
//! ```

use std::io;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{Connectable, MavConnection, MavHeader, MavlinkVersion, UdpConfig, UdpMode};

use super::link::decode_raw;
use super::{Agent, Decision, Inbound, Link, Outbound};

/// How long [`UdpLink::recv`] waits for a datagram before reporting "nothing yet".
pub const RECV_TIMEOUT: Duration = Duration::from_millis(2);

/// A MAVLink 2 UDP connection opened with mavlink's std transport (`udpout:HOST:PORT` towards
/// an autopilot or `agsc sitl`, or `udpin:ADDR:PORT` to wait for one).
pub struct UdpLink {
    conn: mavlink::Connection<MavMessage>,
}

impl UdpLink {
    /// Opens `address` (`udpout:…` / `udpin:…`, as for `mavlink::connect`), speaking MAVLink 2
    /// and accepting 1 and 2, with a [`RECV_TIMEOUT`] read timeout.
    pub fn connect(address: &str) -> io::Result<Self> {
        let mode = match address.split_once(':') {
            Some(("udpout", rest)) => Some((UdpMode::Udpout, rest)),
            Some(("udpin", rest)) => Some((UdpMode::Udpin, rest)),
            _ => None,
        };
        let Some((mode, rest)) = mode else {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("not a udpout:/udpin: address: {address}"),
            ));
        };
        let config = UdpConfig::new(rest.to_string(), mode).read_timeout(RECV_TIMEOUT);
        let mut conn = config.connect::<MavMessage>()?;
        conn.set_protocol_version(MavlinkVersion::V2);
        conn.set_allow_recv_any_version(true);
        Ok(UdpLink { conn })
    }
}

impl Link for UdpLink {
    type Error = io::Error;

    fn recv(&mut self) -> Result<Option<(MavHeader, Inbound)>, io::Error> {
        match self.conn.recv_raw() {
            Ok(raw) => Ok(Some(decode_raw(&raw))),
            Err(MessageReadError::Parse(_)) => Ok(None),
            Err(MessageReadError::Io(e))
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::UnexpectedEof
                        | io::ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
            Err(MessageReadError::Io(e)) => Err(e),
        }
    }

    fn send(&mut self, header: MavHeader, msg: &Outbound) -> Result<(), io::Error> {
        self.conn
            .send(&header, &msg.to_message())
            .map(|_| ())
            .map_err(|e| io::Error::other(e.to_string()))
    }
}

/// Runs `agent` over `link` with the host's monotonic clock until `keep_going` returns false
/// for a decision. Sleeps 1 ms whenever no message is waiting.
pub fn fly<L: Link, const A: usize, const P: usize, const W: usize>(
    agent: &mut Agent<'_, A, P, W>,
    link: &mut L,
    mut keep_going: impl FnMut(&Decision) -> bool,
) -> Result<(), L::Error> {
    let start = Instant::now();
    loop {
        let now_ms = u64::try_from(start.elapsed().as_millis()).unwrap_or(u64::MAX);
        let before = agent.stats().messages;
        if let Some(d) = agent.step(link, now_ms)? {
            if !keep_going(&d) {
                return Ok(());
            }
        }
        if agent.stats().messages == before {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}
