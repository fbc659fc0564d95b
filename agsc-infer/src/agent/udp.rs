//! UDP companion-computer mode (feature `std`): the agent on a host next to the autopilot, or
//! flying `agsc sitl` on `127.0.0.1:(14540 + k)`.
//!
//! The socket is *connected* to its one peer (`udpout:`: the given address; `udpin:`: the first
//! sender), so the kernel drops datagrams from any other address: another local process cannot
//! feed the agent telemetry or a slot clock. Within the peer's datagrams the agent itself only
//! reads the vehicle sysids and the task server's (module docs of [`super`]).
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
//! let idle = std::time::Duration::from_secs(30);
//! udp::fly(&mut agent, &mut link, idle, |_decision| true)?;
//! # Ok(())
//! # }
//! ```

use std::collections::VecDeque;
use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MavHeader, MavlinkReader};

use super::link::decode_raw;
use super::{Agent, AgentState, Decision, Inbound, Link, MissionCheck, Outbound};

/// How long [`UdpLink::recv`] waits for a datagram before reporting "nothing yet".
pub const RECV_TIMEOUT: Duration = Duration::from_millis(2);

/// A MAVLink 2 UDP link to one peer (`udpout:HOST:PORT` towards an autopilot or `agsc sitl`,
/// or `udpin:ADDR:PORT` to wait for one), accepting MAVLink 1 and 2 frames.
pub struct UdpLink {
    socket: UdpSocket,
    /// The peer, once known (`udpin` learns it from the first datagram).
    peer: Option<SocketAddr>,
    queue: VecDeque<(MavHeader, Inbound)>,
    buf: Vec<u8>,
}

impl UdpLink {
    /// Opens `address` (`udpout:…` / `udpin:…`) with a [`RECV_TIMEOUT`] read timeout.
    pub fn connect(address: &str) -> io::Result<Self> {
        let invalid = |m: String| io::Error::new(io::ErrorKind::InvalidInput, m);
        let (mode, rest) = address
            .split_once(':')
            .filter(|(m, _)| *m == "udpout" || *m == "udpin")
            .ok_or_else(|| invalid(format!("not a udpout:/udpin: address: {address}")))?;
        let addr = rest
            .to_socket_addrs()?
            .next()
            .ok_or_else(|| invalid(format!("{address}: no such address")))?;
        let (socket, peer) = if mode == "udpout" {
            let local: SocketAddr = if addr.is_ipv4() {
                (std::net::Ipv4Addr::UNSPECIFIED, 0).into()
            } else {
                (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
            };
            let s = UdpSocket::bind(local)?;
            s.connect(addr)?;
            (s, Some(addr))
        } else {
            (UdpSocket::bind(addr)?, None)
        };
        socket.set_read_timeout(Some(RECV_TIMEOUT))?;
        Ok(UdpLink {
            socket,
            peer,
            queue: VecDeque::new(),
            buf: vec![0; 65_536],
        })
    }

    /// The local address of the socket.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// The peer datagrams are accepted from (`None` for `udpin` before the first one).
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }
}

impl Link for UdpLink {
    type Error = io::Error;

    fn recv(&mut self) -> Result<Option<(MavHeader, Inbound)>, io::Error> {
        if let Some(m) = self.queue.pop_front() {
            return Ok(Some(m));
        }
        let received = if self.peer.is_some() {
            // Connected: only the peer's datagrams arrive.
            self.socket.recv(&mut self.buf).map(|n| (n, None))
        } else {
            self.socket
                .recv_from(&mut self.buf)
                .map(|(n, a)| (n, Some(a)))
        };
        let n = match received {
            Ok((n, from)) => {
                if let Some(from) = from {
                    // udpin: the first sender becomes the only peer.
                    self.socket.connect(from)?;
                    self.peer = Some(from);
                }
                n
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                        // ICMP port unreachable: the peer is not (yet) there.
                        | io::ErrorKind::ConnectionRefused
                ) =>
            {
                return Ok(None)
            }
            Err(e) => return Err(e),
        };
        let mut reader = MavlinkReader::new(&self.buf[..n]);
        loop {
            match reader.read_any_raw_message::<MavMessage>() {
                Ok(raw) => self.queue.push_back(decode_raw(&raw)),
                Err(MessageReadError::Parse(_)) => {}
                Err(MessageReadError::Io(_)) => break,
            }
        }
        Ok(self.queue.pop_front())
    }

    fn send(&mut self, header: MavHeader, msg: &Outbound) -> Result<(), io::Error> {
        if self.peer.is_none() {
            // udpin before anyone has spoken: there is no one to send to.
            return Ok(());
        }
        let mut bytes = Vec::with_capacity(64);
        mavlink::write_v2_msg(&mut bytes, header, &msg.to_message())
            .map_err(|e| io::Error::other(e.to_string()))?;
        match self.socket.send(&bytes) {
            Ok(_) => Ok(()),
            // The peer is not listening (yet); like a serial line with no one on it.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(e),
        }
    }
}

/// Why [`fly`] stopped before its callback asked it to.
#[derive(Debug)]
pub enum FlyError<E> {
    /// The link failed.
    Link(E),
    /// Nothing arrived from the peer for this long.
    Idle(Duration),
    /// The server announced another mission than the policy's.
    WrongMission(MissionCheck),
}

impl<E: core::fmt::Display> core::fmt::Display for FlyError<E> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FlyError::Link(e) => write!(f, "{e}"),
            FlyError::Idle(d) => write!(
                f,
                "no MAVLink message from the peer for {:.1} s (is the vehicle / `agsc sitl` running?)",
                d.as_secs_f64()
            ),
            FlyError::WrongMission(m) => write!(f, "{m}"),
        }
    }
}

impl<E: core::fmt::Debug + core::fmt::Display> std::error::Error for FlyError<E> {}

/// Runs `agent` over `link` with the host's monotonic clock until `keep_going` returns false
/// for a decision. Sleeps 1 ms whenever no message is waiting. Fails when the link fails, when
/// nothing has arrived for `idle_timeout`, or when the server announces another mission than
/// the policy's (then no setpoint has been sent).
pub fn fly<L: Link, const A: usize, const P: usize, const W: usize>(
    agent: &mut Agent<'_, A, P, W>,
    link: &mut L,
    idle_timeout: Duration,
    mut keep_going: impl FnMut(&Decision) -> bool,
) -> Result<(), FlyError<L::Error>> {
    let start = Instant::now();
    let mut last_message = start;
    loop {
        let now_ms = u64::try_from(start.elapsed().as_millis()).unwrap_or(u64::MAX);
        let before = agent.stats().messages;
        let decision = agent.step(link, now_ms).map_err(FlyError::Link)?;
        if agent.state() == AgentState::WrongMission {
            return Err(FlyError::WrongMission(agent.mission()));
        }
        if let Some(d) = decision {
            if !keep_going(&d) {
                return Ok(());
            }
        }
        if agent.stats().messages == before {
            if last_message.elapsed() > idle_timeout {
                return Err(FlyError::Idle(idle_timeout));
            }
            std::thread::sleep(Duration::from_millis(1));
        } else {
            last_message = Instant::now();
        }
    }
}
