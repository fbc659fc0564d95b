//! The I/O of `agsc sitl`: sockets, reader threads, the router and the slot loop.
//!
//! Threads: one reader per UDP socket, one acceptor per TCP port and one reader per TCP
//! connection turn incoming bytes into events on a channel; the calling thread owns the
//! environment and the [`SitlWorld`], consumes the events, decides when to advance and writes
//! every outgoing message to every link (each UDP peer that has sent a valid MAVLink message,
//! each open TCP connection).

use std::io::{self, Write};
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use agsc_core::metrics::Metrics;
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkReader, Message as _};

use super::autopilot::STREAMS;
use super::world::{Advance, Fallback, Handled, Outgoing, SitlWorld, StepActions};
use super::SitlError;
use crate::scenario::agent_names;
use crate::sim::Env;

/// How often readers look at the stop flag.
const POLL: Duration = Duration::from_millis(100);
/// Heartbeat period (wall clock).
const HEARTBEAT: Duration = Duration::from_secs(1);
/// UDP peers kept per socket (the most recently heard).
const MAX_UDP_PEERS: usize = 8;
/// TCP write timeout; a connection that cannot take a burst within it is closed.
const TCP_WRITE_TIMEOUT: Duration = Duration::from_secs(2);
/// Occurrences of one kind of warning printed before the rest are only counted.
const WARN_LIMIT: u32 = 5;
/// Longest MAVLink frame: v2 header 10, payload 255, CRC 2, signature 13.
const MAX_FRAME: usize = 280;
/// Bytes read from a TCP connection at a time.
const TCP_CHUNK: usize = 4096;

/// Ids of TCP connections, unique in the process.
static NEXT_CONN_ID: AtomicU64 = AtomicU64::new(0);

/// How the server advances the simulation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mode {
    /// Advance once every vehicle's setpoint for the current slot has arrived, or after
    /// `slot_timeout` of wall-clock time (missing setpoints: hover / stay).
    Lockstep {
        /// Wall-clock time to wait for the setpoints of one slot.
        slot_timeout: Duration,
    },
    /// Advance every `τ / speedup` seconds of wall-clock time with each vehicle's latest setpoint.
    Clock {
        /// Simulated seconds per wall-clock second.
        speedup: f64,
    },
}

/// Where and how `agsc sitl` runs.
#[derive(Clone, Debug, PartialEq)]
pub struct SitlConfig {
    /// UDP port of vehicle 0's offboard link; vehicle k binds `udp_base + k` (PX4 SITL: 14580).
    /// 0: every socket gets an ephemeral port (see [`Server::udp_addrs`]).
    pub udp_base: u16,
    /// Vehicle k sends first to `127.0.0.1:(offboard_base + k)` on its offboard link (PX4 SITL:
    /// 14540, MAVSDK's default listener); `None`: it only answers peers that sent to it.
    pub offboard_base: Option<u16>,
    /// Each vehicle also has a GCS link that sends first to `127.0.0.1:gcs_port` (PX4 SITL:
    /// 14550, QGroundControl's listener), carrying only that vehicle; `None`: no GCS links.
    pub gcs_port: Option<u16>,
    /// TCP ports, one per vehicle in agent order (may be fewer than the vehicles; 0 = ephemeral).
    pub tcp_ports: Vec<u16>,
    /// Lockstep or clock.
    pub mode: Mode,
    /// Episodes to run (reset with seed = episode index).
    pub episodes: usize,
}

impl Default for SitlConfig {
    fn default() -> Self {
        SitlConfig {
            udp_base: 14580,
            offboard_base: Some(14540),
            gcs_port: Some(14550),
            tcp_ports: Vec::new(),
            mode: Mode::Clock { speedup: 1.0 },
            episodes: 1,
        }
    }
}

/// The result of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeOutcome {
    /// Final metrics.
    pub metrics: Metrics,
    /// Per-agent returns (UAVs then UGVs).
    pub returns: Vec<f64>,
}

/// What a run produced and what it had to ignore or replace.
#[derive(Clone, Debug, PartialEq)]
pub struct SitlReport {
    /// One entry per episode.
    pub episodes: Vec<EpisodeOutcome>,
    /// Setpoint bookkeeping of the world.
    pub counters: super::world::Counters,
    /// Lockstep slots that advanced on the timeout.
    pub timeouts: u64,
    /// CRC-valid frames that did not decode (bad enum value, bad length).
    pub undecodable: u64,
    /// Received bytes that were not part of a valid frame of the common dialect (garbage,
    /// frames with a bad CRC or of an unknown message id).
    pub discarded_bytes: u64,
}

impl SitlReport {
    /// Mean metrics and returns over the episodes (the episode itself for one).
    pub fn mean(&self) -> Option<EpisodeOutcome> {
        let n = self.episodes.len();
        let first = self.episodes.first()?;
        let nf = n as f64;
        let mut m = Metrics {
            psi: 0.0,
            sigma: 0.0,
            xi: 0.0,
            kappa: 0.0,
            lambda: 0.0,
        };
        let mut returns = vec![0.0; first.returns.len()];
        for e in &self.episodes {
            m.psi += e.metrics.psi / nf;
            m.sigma += e.metrics.sigma / nf;
            m.xi += e.metrics.xi / nf;
            m.kappa += e.metrics.kappa / nf;
            m.lambda += e.metrics.lambda / nf;
            for (r, x) in returns.iter_mut().zip(&e.returns) {
                *r += x / nf;
            }
        }
        if n == 1 {
            return Some(first.clone());
        }
        Some(EpisodeOutcome {
            metrics: m,
            returns,
        })
    }
}

/// What the reader threads report.
#[derive(Debug)]
enum Event {
    /// A decoded message (boxed: `MavMessage` is large).
    Message(Box<(MavHeader, MavMessage)>),
    /// A CRC-valid frame that did not decode.
    Undecodable { link: String, error: String },
    /// Received bytes that were no valid frame.
    Discarded { link: String, bytes: u64 },
    /// A new peer on a link.
    Peer { link: String, addr: SocketAddr },
    /// A TCP connection closed.
    Closed { link: String, addr: SocketAddr },
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

struct UdpLink {
    name: String,
    socket: UdpSocket,
    /// Peers, most recently heard last.
    peers: Arc<Mutex<Vec<SocketAddr>>>,
    /// The vehicle whose link this is.
    vehicle: usize,
    /// A GCS link (only this vehicle's own messages), else the offboard link.
    gcs: bool,
    /// Where it sends first, before (and besides) any peer it has heard.
    target: Option<SocketAddr>,
}

struct TcpConn {
    id: u64,
    vehicle: usize,
    stream: TcpStream,
}

struct TcpPort {
    name: String,
    vehicle: usize,
    listener: TcpListener,
}

/// Which links a message goes to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Route {
    /// Vehicle k's own links (offboard, GCS, TCP): its heartbeat, streams and replies.
    Own(usize),
    /// Vehicle k's links and every offboard / TCP link: a slot burst's vehicle telemetry, which
    /// the agents need of their teammates.
    Team(usize),
    /// Every offboard / TCP link: the task server.
    Task,
}

impl Route {
    fn reaches(self, vehicle: usize, gcs: bool) -> bool {
        match self {
            Route::Own(k) => k == vehicle,
            Route::Team(k) => k == vehicle || !gcs,
            Route::Task => !gcs,
        }
    }

    /// The route of a message from `sysid`: a vehicle's own, or the task server's.
    fn of(sysid: u32, team: bool) -> Route {
        match usize::try_from(sysid) {
            Ok(s) if s >= 1 && s < usize::from(super::world::TASK_SERVER_SYSID) => {
                if team {
                    Route::Team(s - 1)
                } else {
                    Route::Own(s - 1)
                }
            }
            _ => Route::Task,
        }
    }
}

/// Stops a running [`Server`] from another thread: [`Server::run`] then returns
/// [`SitlError::Stopped`] within about a second.
#[derive(Clone, Debug)]
pub struct StopHandle(Arc<AtomicBool>);

impl StopHandle {
    /// Asks the server to stop.
    pub fn stop(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// A bound SITL server: sockets open, not yet running.
pub struct Server {
    config: SitlConfig,
    cancel: Arc<AtomicBool>,
    names: Vec<String>,
    udp: Vec<UdpLink>,
    tcp: Vec<TcpPort>,
}

impl Server {
    /// Binds the UDP sockets (`127.0.0.1:udp_base + k` for each vehicle k of `env`) and the TCP
    /// listeners.
    pub fn bind(config: SitlConfig, env: &Env) -> Result<Server, SitlError> {
        let names = agent_names(env.scenario());
        check_config(&config, names.len())?;
        let mut udp = bind_vehicle_links(&config, &names)?;
        if let Some(gcs) = config.gcs_port {
            udp.extend(bind_gcs_links(gcs, &names)?);
        }
        let tcp = bind_tcp_ports(&config.tcp_ports, &names)?;
        Ok(Server {
            config,
            cancel: Arc::new(AtomicBool::new(false)),
            names,
            udp,
            tcp,
        })
    }

    /// A handle that stops [`Server::run`] from another thread.
    pub fn stop_handle(&self) -> StopHandle {
        StopHandle(Arc::clone(&self.cancel))
    }

    /// The bound addresses of the offboard links, vehicle k at index k.
    pub fn udp_addrs(&self) -> Vec<SocketAddr> {
        self.udp
            .iter()
            .filter(|l| !l.gcs)
            .filter_map(|l| l.socket.local_addr().ok())
            .collect()
    }

    /// The bound TCP addresses, in agent order.
    pub fn tcp_addrs(&self) -> Vec<SocketAddr> {
        self.tcp
            .iter()
            .filter_map(|l| l.listener.local_addr().ok())
            .collect()
    }

    /// Runs the configured episodes on `env` and returns the outcome. Blocks until done; the
    /// reader threads are stopped and joined before it returns.
    pub fn run(self, env: &mut Env) -> Result<SitlReport, SitlError> {
        for (k, (name, addr)) in self.names.iter().zip(self.udp_addrs()).enumerate() {
            eprintln!("sitl: {name} = sysid {}: udp {addr}", k + 1);
        }
        for l in &self.udp {
            if let Some(t) = l.target {
                eprintln!("sitl: {}: sends first to udp {t}", l.name);
            }
        }
        for (name, addr) in self.names.iter().zip(self.tcp_addrs()) {
            eprintln!("sitl: {name}: tcp {addr}");
        }
        eprintln!(
            "sitl: task server = sysid {}; {}; waiting for the first peer",
            super::world::TASK_SERVER_SYSID,
            match self.config.mode {
                Mode::Lockstep { slot_timeout } => format!(
                    "lockstep (slot timeout {:.1} s)",
                    slot_timeout.as_secs_f64()
                ),
                Mode::Clock { speedup } => format!(
                    "clock mode, {:.3} s per slot",
                    env.scenario().tau_move / speedup
                ),
            }
        );
        let (tx, rx) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let tcp_conns: Arc<Mutex<Vec<TcpConn>>> = Arc::new(Mutex::new(Vec::new()));
        let mut threads = Vec::new();
        let mut udp_out = Vec::with_capacity(self.udp.len());
        for link in &self.udp {
            let socket = link.socket.try_clone().map_err(|source| SitlError::Io {
                what: "clone a UDP socket",
                source,
            })?;
            udp_out.push(UdpOut {
                socket,
                peers: Arc::clone(&link.peers),
                vehicle: link.vehicle,
                gcs: link.gcs,
                target: link.target,
            });
        }
        for link in self.udp {
            threads.push(spawn_udp_reader(link, tx.clone(), Arc::clone(&stop))?);
        }
        for port in self.tcp {
            threads.push(spawn_tcp_acceptor(
                port,
                tx.clone(),
                Arc::clone(&stop),
                Arc::clone(&tcp_conns),
            )?);
        }
        drop(tx);
        let links = Links {
            udp: udp_out,
            tcp: tcp_conns,
        };
        let mut run = Runner {
            config: &self.config,
            names: &self.names,
            links,
            rx,
            cancel: Arc::clone(&self.cancel),
            warn: Warnings::default(),
            timeouts: 0,
            undecodable: 0,
            discarded_bytes: 0,
            peers_seen: false,
            next_heartbeat: Instant::now(),
            start: Instant::now(),
            next_stream: Vec::new(),
        };
        let result = run.episodes(env);
        stop.store(true, Ordering::Relaxed);
        for t in threads {
            // A reader that panicked has nothing more to say; the run's result stands.
            let _ = t.join();
        }
        result
    }
}

/// Refuses a configuration the server cannot run for `k_n` vehicles.
fn check_config(config: &SitlConfig, k_n: usize) -> Result<(), SitlError> {
    if config.tcp_ports.len() > k_n {
        return Err(SitlError::Config(format!(
            "{} TCP ports for {k_n} vehicles (one port per vehicle at most)",
            config.tcp_ports.len()
        )));
    }
    if config.episodes == 0 {
        return Err(SitlError::Config("episodes must be at least 1".into()));
    }
    match config.mode {
        Mode::Clock { speedup } if !(speedup > 0.0 && speedup.is_finite()) => {
            Err(SitlError::Config(format!(
                "speedup must be positive and finite, got {speedup}"
            )))
        }
        Mode::Lockstep { slot_timeout } if slot_timeout.is_zero() => {
            Err(SitlError::Config("slot timeout must be positive".into()))
        }
        _ => Ok(()),
    }
}

/// A UDP socket on `127.0.0.1:port` (0: any free port) that polls.
fn bind_udp(port: u16) -> Result<UdpSocket, SitlError> {
    let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, port));
    let socket = UdpSocket::bind(addr).map_err(|source| SitlError::Bind { addr, source })?;
    socket
        .set_read_timeout(Some(POLL))
        .map_err(|source| SitlError::Bind { addr, source })?;
    Ok(socket)
}

/// Vehicle k's offboard link on `udp_base + k` (any free port when `udp_base` is 0), sending
/// first to `offboard_base + k` if set.
fn bind_vehicle_links(config: &SitlConfig, names: &[String]) -> Result<Vec<UdpLink>, SitlError> {
    let k_n = names.len();
    let mut udp = Vec::with_capacity(k_n);
    for (k, name) in names.iter().enumerate() {
        let port = if config.udp_base == 0 {
            0
        } else {
            u16::try_from(usize::from(config.udp_base) + k).map_err(|_| {
                SitlError::Config(format!(
                    "UDP ports {}..={} (one per vehicle) go past 65535",
                    config.udp_base,
                    usize::from(config.udp_base) + k_n - 1
                ))
            })?
        };
        let socket = bind_udp(port)?;
        let target = match config.offboard_base {
            Some(b) => Some(SocketAddr::from((
                Ipv4Addr::LOCALHOST,
                u16::try_from(usize::from(b) + k).map_err(|_| {
                    SitlError::Config(format!(
                        "offboard ports {b}..={} go past 65535",
                        usize::from(b) + k_n - 1
                    ))
                })?,
            ))),
            None => None,
        };
        udp.push(UdpLink {
            name: format!("udp/{name}"),
            socket,
            peers: Arc::new(Mutex::new(Vec::new())),
            vehicle: k,
            gcs: false,
            target,
        });
    }
    Ok(udp)
}

/// One link per vehicle on a free port, sending to the ground station on `127.0.0.1:gcs`.
fn bind_gcs_links(gcs: u16, names: &[String]) -> Result<Vec<UdpLink>, SitlError> {
    let mut udp = Vec::with_capacity(names.len());
    for (k, name) in names.iter().enumerate() {
        udp.push(UdpLink {
            name: format!("gcs/{name}"),
            socket: bind_udp(0)?,
            peers: Arc::new(Mutex::new(Vec::new())),
            vehicle: k,
            gcs: true,
            target: Some(SocketAddr::from((Ipv4Addr::LOCALHOST, gcs))),
        });
    }
    Ok(udp)
}

/// A non-blocking TCP listener for vehicle k on `ports[k]`.
fn bind_tcp_ports(ports: &[u16], names: &[String]) -> Result<Vec<TcpPort>, SitlError> {
    let mut tcp = Vec::with_capacity(ports.len());
    for (k, &port) in ports.iter().enumerate() {
        let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, port));
        let listener =
            TcpListener::bind(addr).map_err(|source| SitlError::Bind { addr, source })?;
        listener
            .set_nonblocking(true)
            .map_err(|source| SitlError::Bind { addr, source })?;
        tcp.push(TcpPort {
            name: format!("tcp/{}", names[k]),
            vehicle: k,
            listener,
        });
    }
    Ok(tcp)
}

/// Outgoing side of a UDP link.
struct UdpOut {
    socket: UdpSocket,
    peers: Arc<Mutex<Vec<SocketAddr>>>,
    vehicle: usize,
    gcs: bool,
    target: Option<SocketAddr>,
}

/// Outgoing side of every link.
struct Links {
    udp: Vec<UdpOut>,
    tcp: Arc<Mutex<Vec<TcpConn>>>,
}

impl Links {
    fn any_peer(&self) -> bool {
        self.udp.iter().any(|l| !lock(&l.peers).is_empty()) || !lock(&self.tcp).is_empty()
    }

    /// Sends each message to the peers of the links its route reaches (and to their send-first
    /// targets): one datagram per message on UDP, one write per batch on TCP. `team`: vehicle
    /// messages are slot telemetry that every agent needs ([`Route::Team`]).
    fn send(&self, msgs: &[Outgoing], team: bool) {
        let mut frames = Vec::with_capacity(msgs.len());
        for (h, m) in msgs {
            let mut buf = Vec::with_capacity(64);
            // Writing to a Vec cannot fail.
            if mavlink::write_v2_msg(&mut buf, *h, m).is_ok() {
                frames.push((Route::of(h.system_id, team), buf));
            }
        }
        for l in &self.udp {
            let mut peers: Vec<SocketAddr> = lock(&l.peers).clone();
            if let Some(t) = l.target {
                if !peers.contains(&t) {
                    peers.push(t);
                }
            }
            for p in peers {
                for (route, f) in &frames {
                    if route.reaches(l.vehicle, l.gcs) {
                        // A peer that went away (ICMP unreachable) is not an error of the run.
                        let _ = l.socket.send_to(f, p);
                    }
                }
            }
        }
        let mut conns = lock(&self.tcp);
        conns.retain_mut(|c| {
            let batch: Vec<u8> = frames
                .iter()
                .filter(|(r, _)| r.reaches(c.vehicle, false))
                .flat_map(|(_, f)| f.iter().copied())
                .collect();
            if batch.is_empty() {
                return true;
            }
            match c.stream.write_all(&batch) {
                Ok(()) => true,
                Err(e) => {
                    eprintln!("sitl: closing TCP connection {}: {e}", c.id);
                    let _ = c.stream.shutdown(std::net::Shutdown::Both);
                    false
                }
            }
        });
    }
}

#[derive(Default)]
struct Warnings {
    counts: std::collections::HashMap<&'static str, u32>,
}

impl Warnings {
    /// Prints the first few warnings of each kind to stderr.
    fn warn(&mut self, kind: &'static str, text: impl FnOnce() -> String) {
        self.print(kind, "warning: ", text);
    }

    /// Prints the first few notes (peer arrivals, disconnects) of each kind to stderr.
    fn note(&mut self, kind: &'static str, text: impl FnOnce() -> String) {
        self.print(kind, "", text);
    }

    fn print(&mut self, kind: &'static str, prefix: &str, text: impl FnOnce() -> String) {
        let n = self.counts.entry(kind).or_insert(0);
        *n = n.saturating_add(1);
        if *n <= WARN_LIMIT {
            eprintln!("sitl: {prefix}{}", text());
            if *n == WARN_LIMIT {
                eprintln!("sitl: further `{kind}` lines are only counted");
            }
        }
    }
}

struct Runner<'a> {
    config: &'a SitlConfig,
    names: &'a [String],
    links: Links,
    rx: Receiver<Event>,
    cancel: Arc<AtomicBool>,
    warn: Warnings,
    timeouts: u64,
    undecodable: u64,
    discarded_bytes: u64,
    peers_seen: bool,
    next_heartbeat: Instant,
    /// The server's wall clock origin (autopilot times are ms since it).
    start: Instant,
    /// Per vehicle, per entry of [`STREAMS`]: when it is next due.
    next_stream: Vec<Vec<Instant>>,
}

impl Runner<'_> {
    fn episodes(&mut self, env: &mut Env) -> Result<SitlReport, SitlError> {
        let advance = match self.config.mode {
            Mode::Lockstep { .. } => Advance::Lockstep,
            Mode::Clock { .. } => Advance::Clock,
        };
        let mut world = SitlWorld::new(env, advance)?;
        // Not pre-allocated: the count comes from the command line.
        let mut outcomes = Vec::new();
        for ep in 0..self.config.episodes {
            env.reset(ep as u64);
            world.begin_episode(env);
            self.episode(env, &mut world)?;
            let out = EpisodeOutcome {
                metrics: env.metrics(),
                returns: env.returns().to_vec(),
            };
            let m = &out.metrics;
            eprintln!(
                "sitl: episode {} done: psi {:.6} sigma {:.6} xi {:.6} kappa {:.6} lambda {:.6}",
                ep + 1,
                m.psi,
                m.sigma,
                m.xi,
                m.kappa,
                m.lambda
            );
            outcomes.push(out);
        }
        let c = *world.counters();
        eprintln!(
            "sitl: {} setpoints; stale {}, wrong target {}, wrong type_mask/frame {}, \
             missing {}, not finite {}, masked {}, not a candidate {}; \
             lockstep timeouts {}, undecodable frames {}, discarded bytes {} \
             (garbage, bad CRC or unknown message)",
            c.setpoints,
            c.stale,
            c.wrong_target,
            c.wrong_kind,
            c.missing,
            c.not_finite,
            c.masked,
            c.not_a_candidate,
            self.timeouts,
            self.undecodable,
            self.discarded_bytes
        );
        Ok(SitlReport {
            episodes: outcomes,
            counters: c,
            timeouts: self.timeouts,
            undecodable: self.undecodable,
            discarded_bytes: self.discarded_bytes,
        })
    }

    fn episode(&mut self, env: &mut Env, world: &mut SitlWorld) -> Result<(), SitlError> {
        // The episode starts with the first peer; until then the vehicles heartbeat and stream
        // to their send-first targets (PX4-like), so a listening SDK or GCS finds them.
        while !self.peers_seen {
            self.idle(env, world, Instant::now() + HEARTBEAT)?;
        }
        let mut episode_start = Instant::now();
        loop {
            let burst = world.burst(env);
            self.links.send(&burst, true);
            if env.done() {
                return Ok(());
            }
            let slot_start = Instant::now();
            if env.t() == 0 {
                episode_start = slot_start;
            }
            let deadline = self.slot_deadline(env, slot_start, episode_start);
            self.wait_for_setpoints(env, world, deadline)?;
            let t = env.t();
            let (_, acts) = world.advance(env)?;
            self.report_fallbacks(t, &acts);
        }
    }

    /// When the current slot ends: lockstep, `slot_timeout` after its burst; clock mode, at its
    /// real-time end counted from the episode's first slot.
    fn slot_deadline(&self, env: &Env, slot_start: Instant, episode_start: Instant) -> Instant {
        match self.config.mode {
            Mode::Lockstep { slot_timeout } => later(slot_start, slot_timeout),
            Mode::Clock { speedup } => {
                let secs = (env.t() + 1) as f64 * env.scenario().tau_move / speedup;
                let d = Duration::try_from_secs_f64(secs).unwrap_or(Duration::MAX);
                later(episode_start, d)
            }
        }
    }

    /// Serves the links until `deadline`, or in lockstep until every vehicle's setpoint for
    /// the slot is in (a timeout is counted and reported with the vehicles that missed it).
    fn wait_for_setpoints(
        &mut self,
        env: &Env,
        world: &mut SitlWorld,
        deadline: Instant,
    ) -> Result<(), SitlError> {
        let lockstep = matches!(self.config.mode, Mode::Lockstep { .. });
        loop {
            if lockstep && world.all_current(env) {
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                if lockstep {
                    self.timeouts += 1;
                    let missing: Vec<&str> = world
                        .missing_current(env)
                        .into_iter()
                        .map(|k| self.names[k].as_str())
                        .collect();
                    let t = env.t();
                    self.warn.warn("timeout", || {
                        format!(
                            "slot {t}: no setpoint from {} within the slot timeout: hover / stay",
                            missing.join(", ")
                        )
                    });
                }
                return Ok(());
            }
            if lockstep && now >= self.next_heartbeat {
                // A peer that lost (or missed) the burst gets it again (with the heartbeats
                // that `idle` sends now).
                let burst = world.burst(env);
                self.links.send(&burst, true);
            }
            // Between bursts the streams carry the vehicles' state (10 Hz positions by
            // default), so an agent's own position is never older than its timeout even
            // when a real-time slot lasts seconds.
            self.idle(env, world, deadline)?;
        }
    }

    /// Prints the first few of each kind of fallback (`Warnings`) among the vehicles' actions
    /// in slot `t`.
    fn report_fallbacks(&mut self, t: usize, acts: &StepActions) {
        for (k, f) in acts.fallbacks.iter().enumerate() {
            let Some(f) = f else { continue };
            let name = &self.names[k];
            match f {
                // Reported with the timeout (lockstep) or expected before a first setpoint.
                Fallback::Missing => {}
                Fallback::NotFinite => self.warn.warn("not finite", || {
                    format!("slot {t}: {name}: non-finite setpoint: hover / stay")
                }),
                Fallback::Masked => self.warn.warn("masked", || {
                    format!("slot {t}: {name}: target is a masked candidate: stay")
                }),
                Fallback::NotACandidate => self.warn.warn("not a candidate", || {
                    format!("slot {t}: {name}: target is no candidate's node: greedy step")
                }),
                Fallback::NotOffboard => self.warn.note("not offboard", || {
                    format!("slot {t}: {name}: not armed in OFFBOARD: setpoints not flown")
                }),
            }
        }
    }

    /// One round of the server's own schedule, then waits for one event until `until` at the
    /// latest: the 1 Hz heartbeats when due, the message streams that are due, the
    /// offboard-loss failsafe.
    fn idle(&mut self, env: &Env, world: &mut SitlWorld, until: Instant) -> Result<(), SitlError> {
        let now = Instant::now();
        if now >= self.next_heartbeat {
            self.heartbeat(env, world);
        }
        let next = self.streams(env, world, now);
        let now_ms = self.now_ms();
        for k in world.tick(now_ms) {
            let name = &self.names[k];
            self.warn.note("offboard lost", || {
                format!("{name}: no setpoint for COM_OF_LOSS_T: OFFBOARD → HOLD")
            });
        }
        let until = until.min(self.next_heartbeat).min(next);
        self.wait_event(env, world, until)
    }

    fn now_ms(&self) -> u64 {
        u64::try_from(self.start.elapsed().as_millis()).unwrap_or(u64::MAX)
    }

    /// Sends each vehicle's streamed messages that are due; returns when the next one is.
    fn streams(&mut self, env: &Env, world: &mut SitlWorld, now: Instant) -> Instant {
        let n = world.num_vehicles();
        if self.next_stream.len() != n {
            self.next_stream = vec![vec![now; STREAMS.len()]; n];
        }
        let mut msgs = Vec::new();
        let mut next = now + HEARTBEAT;
        for k in 0..n {
            for (i, &(id, _)) in STREAMS.iter().enumerate() {
                let us = world
                    .autopilot(k)
                    .and_then(|a| a.interval(id))
                    .unwrap_or(-1);
                if us <= 0 {
                    continue;
                }
                let period = Duration::from_micros(us as u64);
                let due = &mut self.next_stream[k][i];
                if *due <= now {
                    if let Some(o) = world.vehicle_outgoing(env, k, id) {
                        msgs.push(o);
                    }
                    // Keep the phase unless the loop fell more than a period behind.
                    *due = if *due + period <= now {
                        now + period
                    } else {
                        *due + period
                    };
                }
                next = next.min(*due);
            }
        }
        if !msgs.is_empty() {
            self.links.send(&msgs, false);
        }
        next
    }

    /// The scheduled 1 Hz round: every vehicle's HEARTBEAT and the task server's MISSION.
    fn heartbeat(&mut self, env: &Env, world: &mut SitlWorld) {
        self.send_heartbeats(env, world);
        let now = Instant::now();
        self.next_heartbeat = if self.next_heartbeat + HEARTBEAT <= now {
            now + HEARTBEAT
        } else {
            self.next_heartbeat + HEARTBEAT
        };
    }

    /// HEARTBEATs and MISSION now, outside the schedule (which an extra round must not move).
    fn send_heartbeats(&mut self, env: &Env, world: &mut SitlWorld) {
        let mut msgs = world.heartbeats();
        msgs.push(world.mission(env));
        self.links.send(&msgs, false);
    }

    /// Waits for one event until `until` and handles it; fails once the server is stopped.
    fn wait_event(
        &mut self,
        env: &Env,
        world: &mut SitlWorld,
        until: Instant,
    ) -> Result<(), SitlError> {
        if self.cancel.load(Ordering::Relaxed) {
            return Err(SitlError::Stopped);
        }
        let ev = match self
            .rx
            .recv_timeout(until.saturating_duration_since(Instant::now()))
        {
            Ok(ev) => ev,
            Err(RecvTimeoutError::Timeout) => return Ok(()),
            Err(RecvTimeoutError::Disconnected) => return Err(SitlError::ReadersGone),
        };
        self.handle(env, world, ev);
        Ok(())
    }

    fn handle(&mut self, env: &Env, world: &mut SitlWorld, ev: Event) {
        match ev {
            Event::Message(m) => {
                let mut replies = Vec::new();
                let now_ms = self.now_ms();
                let handled = world.handle(env, &m.0, &m.1, now_ms, &mut replies);
                if !replies.is_empty() {
                    self.links.send(&replies, false);
                }
                match handled {
                Handled::WrongTarget { system, component } => {
                    self.warn.warn("wrong target", || {
                        format!(
                            "setpoint for system {system} component {component} from sysid {}: ignored",
                            m.0.system_id
                        )
                    })
                }
                Handled::WrongKind { vehicle, type_mask } => {
                    let name = &self.names[vehicle];
                    self.warn.warn("wrong kind", || {
                        format!(
                            "{name}: setpoint with type_mask {type_mask} or a frame other than \
                             MAV_FRAME_LOCAL_NED: ignored"
                        )
                    })
                }
                Handled::Setpoint { vehicle, current } => {
                    if !current && world.mode() == Advance::Lockstep {
                        let name = &self.names[vehicle];
                        self.warn.warn("stale", || {
                            format!("{name}: setpoint stamped for another slot: ignored")
                        })
                    }
                }
                Handled::Heartbeat { .. } | Handled::Ignored | Handled::Request { .. } => {}
            }
            }
            Event::Undecodable { link, error } => {
                self.undecodable += 1;
                self.warn
                    .warn("undecodable", || format!("{link}: ignored frame: {error}"));
            }
            Event::Discarded { link, bytes } => {
                self.discarded_bytes += bytes;
                self.warn.warn("discarded", || {
                    format!("{link}: discarded {bytes} bytes that are no valid MAVLink frame")
                });
            }
            Event::Peer { link, addr } => {
                self.warn.note("peer", || format!("{link}: peer {addr}"));
                // A new peer gets the current slot at once (a repeat is harmless for the others:
                // agents act once per slot) without moving the 1 Hz schedule of the others.
                self.peers_seen = true;
                self.send_heartbeats(env, world);
                let burst = world.burst(env);
                self.links.send(&burst, true);
            }
            Event::Closed { link, addr } => self
                .warn
                .note("disconnect", || format!("{link}: {addr} disconnected")),
        }
        if !self.peers_seen && self.links.any_peer() {
            self.peers_seen = true;
        }
    }
}

/// `base + d`, or a time about 34 years after `base` if that overflows (absurd timeouts or
/// speedups must not panic).
fn later(base: Instant, d: Duration) -> Instant {
    base.checked_add(d)
        .or_else(|| base.checked_add(Duration::from_secs(1 << 30)))
        .unwrap_or(base)
}

/// What [`decode_bytes`] found in a buffer.
#[derive(Default)]
struct Decoded {
    /// The decoded messages.
    msgs: Vec<(MavHeader, MavMessage)>,
    /// CRC-valid frames that did not parse.
    errors: Vec<String>,
    /// Bytes before `used` that were no valid frame.
    discarded: usize,
    /// End of the last valid frame: the bytes after it may start a frame not yet complete.
    used: usize,
}

fn raw_frame(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
        MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
    }
}

/// Decodes every MAVLink 1 or 2 frame of `bytes` and counts the bytes that belong to none
/// (garbage, frames with bad CRCs or of unknown message ids, which the reader skips).
fn decode_bytes(bytes: &[u8]) -> Decoded {
    let mut reader = MavlinkReader::new(bytes);
    let mut out = Decoded::default();
    loop {
        match reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => {
                let frame = raw_frame(&raw);
                // The frame's place in the buffer: the first copy after the previous frame.
                let at = bytes[out.used..]
                    .windows(frame.len().max(1))
                    .position(|w| w == frame)
                    .map_or(out.used, |p| out.used + p);
                out.discarded += at - out.used;
                out.used = (at + frame.len()).min(bytes.len());
                let header = MavHeader {
                    system_id: raw.system_id(),
                    component_id: raw.component_id(),
                    sequence: raw.sequence(),
                };
                match <MavMessage as mavlink::Message>::parse(
                    raw.version(),
                    raw.message_id(),
                    raw.payload(),
                ) {
                    Ok(m) => out.msgs.push((header, m)),
                    Err(e) => out.errors.push(e.to_string()),
                }
            }
            Err(MessageReadError::Parse(e)) => out.errors.push(e.to_string()),
            Err(MessageReadError::Io(_)) => break,
        }
    }
    out
}

/// [`decode_bytes`] of a whole datagram: nothing is carried over, the tail after the last
/// frame is discarded too. Returns the messages, parse errors and discarded bytes.
fn decode_datagram(bytes: &[u8]) -> (Vec<(MavHeader, MavMessage)>, Vec<String>, usize) {
    let d = decode_bytes(bytes);
    let discarded = d.discarded + (bytes.len() - d.used);
    (d.msgs, d.errors, discarded)
}

/// Whether a link of `vehicle` takes `msg`. A GCS hears every vehicle from its own socket and
/// sends each message to all of them (pymavlink's `udpin` and QGroundControl write to every peer
/// they heard): as in a multi-vehicle PX4 SITL, where each socket is one autopilot, vehicle k's
/// GCS link takes only what is not addressed to another vehicle, so a command is executed and
/// acknowledged once, not once per vehicle. Offboard and TCP links take everything (routed by
/// `target_system`, docs/mavlink.md).
fn accepts(gcs: bool, vehicle: usize, msg: &MavMessage) -> bool {
    match msg.target_system_id() {
        Some(t) if gcs && t != 0 => usize::from(t) == vehicle + 1,
        _ => true,
    }
}

fn spawn_udp_reader(
    link: UdpLink,
    tx: Sender<Event>,
    stop: Arc<AtomicBool>,
) -> Result<JoinHandle<()>, SitlError> {
    thread::Builder::new()
        .name(link.name.clone())
        .spawn(move || {
            let mut buf = vec![0u8; 65_536];
            while !stop.load(Ordering::Relaxed) {
                let (n, from) = match link.socket.recv_from(&mut buf) {
                    Ok(x) => x,
                    // Timeouts poll the stop flag; ICMP errors from departed peers are noise.
                    Err(_) => continue,
                };
                let (msgs, errors, discarded) = decode_datagram(&buf[..n]);
                if discarded > 0 {
                    let ev = Event::Discarded {
                        link: link.name.clone(),
                        bytes: discarded as u64,
                    };
                    if tx.send(ev).is_err() {
                        return;
                    }
                }
                for error in errors {
                    let ev = Event::Undecodable {
                        link: link.name.clone(),
                        error,
                    };
                    if tx.send(ev).is_err() {
                        return;
                    }
                }
                if msgs.is_empty() {
                    continue;
                }
                let new = {
                    let mut peers = lock(&link.peers);
                    let known = peers.iter().position(|p| *p == from);
                    if let Some(i) = known {
                        // Most recently heard last.
                        let p = peers.remove(i);
                        peers.push(p);
                    } else {
                        if peers.len() >= MAX_UDP_PEERS {
                            peers.remove(0);
                        }
                        peers.push(from);
                    }
                    known.is_none()
                };
                if new {
                    let ev = Event::Peer {
                        link: link.name.clone(),
                        addr: from,
                    };
                    if tx.send(ev).is_err() {
                        return;
                    }
                }
                for m in msgs {
                    if !accepts(link.gcs, link.vehicle, &m.1) {
                        continue;
                    }
                    if tx.send(Event::Message(Box::new(m))).is_err() {
                        return;
                    }
                }
            }
        })
        .map_err(|source| SitlError::Io {
            what: "spawn a UDP reader",
            source,
        })
}

fn spawn_tcp_acceptor(
    port: TcpPort,
    tx: Sender<Event>,
    stop: Arc<AtomicBool>,
    conns: Arc<Mutex<Vec<TcpConn>>>,
) -> Result<JoinHandle<()>, SitlError> {
    thread::Builder::new()
        .name(port.name.clone())
        .spawn(move || {
            let mut readers: Vec<JoinHandle<()>> = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let (stream, addr) = match port.listener.accept() {
                    Ok(x) => x,
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                        thread::sleep(POLL);
                        continue;
                    }
                    Err(e) => {
                        eprintln!("sitl: {}: accept failed: {e}", port.name);
                        thread::sleep(POLL);
                        continue;
                    }
                };
                let setup = (|| -> io::Result<TcpStream> {
                    stream.set_nonblocking(false)?;
                    stream.set_nodelay(true)?;
                    stream.set_read_timeout(Some(POLL))?;
                    stream.set_write_timeout(Some(TCP_WRITE_TIMEOUT))?;
                    stream.try_clone()
                })();
                let reader_stream = match setup {
                    Ok(s) => s,
                    Err(e) => {
                        eprintln!(
                            "sitl: {}: cannot use connection from {addr}: {e}",
                            port.name
                        );
                        continue;
                    }
                };
                // Unique over all ports: a reader removes its connection by id.
                let id = NEXT_CONN_ID.fetch_add(1, Ordering::Relaxed);
                lock(&conns).push(TcpConn {
                    id,
                    vehicle: port.vehicle,
                    stream,
                });
                if tx
                    .send(Event::Peer {
                        link: port.name.clone(),
                        addr,
                    })
                    .is_err()
                {
                    break;
                }
                let (tx, stop, conns, name) = (
                    tx.clone(),
                    Arc::clone(&stop),
                    Arc::clone(&conns),
                    port.name.clone(),
                );
                let spawned = thread::Builder::new()
                    .name(format!("{name}#{id}"))
                    .spawn(move || tcp_reader(reader_stream, id, addr, name, tx, stop, conns));
                match spawned {
                    Ok(h) => readers.push(h),
                    Err(e) => eprintln!("sitl: {}: cannot start a reader: {e}", port.name),
                }
            }
            for h in readers {
                let _ = h.join();
            }
        })
        .map_err(|source| SitlError::Io {
            what: "spawn a TCP acceptor",
            source,
        })
}

/// Reads one TCP connection in chunks until it closes or the server stops. The stop flag is
/// checked after every read (at most [`POLL`] apart), so a peer that keeps streaming garbage
/// cannot hold the server open after its episodes.
fn tcp_reader(
    mut stream: TcpStream,
    id: u64,
    addr: SocketAddr,
    name: String,
    tx: Sender<Event>,
    stop: Arc<AtomicBool>,
    conns: Arc<Mutex<Vec<TcpConn>>>,
) {
    use std::io::Read;
    let mut buf: Vec<u8> = Vec::with_capacity(TCP_CHUNK + MAX_FRAME);
    let mut chunk = vec![0u8; TCP_CHUNK];
    while !stop.load(Ordering::Relaxed) {
        let n = match stream.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) =>
            {
                continue
            }
            Err(_) => break,
        };
        buf.extend_from_slice(&chunk[..n]);
        let d = decode_bytes(&buf);
        // Keep what may be the start of a frame not yet complete; older bytes are garbage.
        let keep_from = d.used.max(buf.len().saturating_sub(MAX_FRAME));
        let discarded = d.discarded + (keep_from - d.used);
        buf.drain(..keep_from);
        if discarded > 0 {
            let ev = Event::Discarded {
                link: name.clone(),
                bytes: discarded as u64,
            };
            if tx.send(ev).is_err() {
                return;
            }
        }
        for error in d.errors {
            let ev = Event::Undecodable {
                link: name.clone(),
                error,
            };
            if tx.send(ev).is_err() {
                return;
            }
        }
        for m in d.msgs {
            if tx.send(Event::Message(Box::new(m))).is_err() {
                return;
            }
        }
    }
    lock(&conns).retain(|c| c.id != id);
    let _ = tx.send(Event::Closed { link: name, addr });
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, SYSTEM_TIME_DATA};
    use proptest::prelude::*;

    fn frame(v2: bool, sysid: u32, msg: &MavMessage) -> Vec<u8> {
        let h = MavHeader {
            system_id: sysid,
            component_id: 1,
            sequence: 7,
        };
        let mut b = Vec::new();
        if v2 {
            mavlink::write_v2_msg(&mut b, h, msg).unwrap();
        } else {
            mavlink::write_v1_msg(&mut b, h, msg).unwrap();
        }
        b
    }

    #[test]
    fn a_gcs_link_takes_only_its_vehicles_messages() {
        use mavlink::dialects::common::{MavCmd, COMMAND_LONG_DATA};
        let cmd = |target_system| {
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                target_system,
                target_component: 1,
                command: MavCmd::MAV_CMD_DO_SET_MODE,
                ..Default::default()
            })
        };
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        // Vehicle k = 2 (sysid 3): its GCS link drops a command for sysid 1, keeps its own,
        // broadcasts and messages without a target; offboard links keep everything.
        assert!(!accepts(true, 2, &cmd(1)));
        assert!(accepts(true, 2, &cmd(3)));
        assert!(accepts(true, 2, &cmd(0)));
        assert!(accepts(true, 2, &hb));
        assert!(accepts(false, 2, &cmd(1)));
        assert!(accepts(false, 0, &cmd(4)));
    }

    #[test]
    fn datagrams_decode_v1_and_v2_frames_among_garbage() {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let st = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
            time_unix_usec: 0,
            time_boot_ms: 42,
        });
        let mut dgram = b"\x00\xfd\xfe junk \xfd".to_vec();
        dgram.extend(frame(true, 3, &hb));
        dgram.extend(b"\xfe\x05more junk");
        dgram.extend(frame(false, 4, &st));
        // A frame with a broken CRC is skipped.
        let mut bad = frame(true, 5, &st);
        let last = bad.len() - 1;
        bad[last] ^= 0xff;
        dgram.extend(bad);
        // A truncated frame at the end.
        let f = frame(true, 6, &hb);
        dgram.extend(&f[..f.len() / 2]);
        let (got, errors, discarded) = decode_datagram(&dgram);
        let ids: Vec<(u32, u32)> = got
            .iter()
            .map(|(h, m)| (h.system_id, mavlink::Message::message_id(m)))
            .collect();
        assert_eq!(ids, vec![(3, 0), (4, 2)]);
        assert!(errors.is_empty(), "{errors:?}");
        // Issue 9 item 14: everything but the two good frames is counted as discarded.
        let good = frame(true, 3, &hb).len() + frame(false, 4, &st).len();
        assert_eq!(discarded, dgram.len() - good);
        assert_eq!(decode_datagram(b"").2, 0);
    }

    /// Issue 9 item 14: 100 CRC-corrupted frames are 100 frames' worth of discarded bytes.
    #[test]
    fn corrupted_frames_are_counted() {
        let st = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
            time_unix_usec: 0,
            time_boot_ms: 42,
        });
        let mut total = 0;
        for i in 0..100u8 {
            let mut bad = frame(true, 5, &st);
            let at = 10 + usize::from(i) % (bad.len() - 10);
            bad[at] ^= 0x5a;
            let (msgs, _, discarded) = decode_datagram(&bad);
            assert!(msgs.is_empty());
            assert_eq!(discarded, bad.len());
            total += discarded;
        }
        assert!(total >= 100 * 12);
        // Split across reads of a stream: a frame cut in two is kept, not discarded.
        let good = frame(true, 5, &st);
        let mut bytes = b"garbage".to_vec();
        bytes.extend(&good[..5]);
        let d = decode_bytes(&bytes);
        assert!(d.msgs.is_empty());
        assert_eq!(d.used, 0);
    }

    proptest! {
        #[test]
        fn any_bytes_decode_without_panicking(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let (_, _, n) = decode_datagram(&bytes);
            prop_assert!(n <= bytes.len());
            // Nor with a valid frame after the garbage (which may or may not survive it).
            let mut d = bytes.clone();
            d.extend(frame(true, 9, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())));
            let _ = decode_datagram(&d);
        }
    }

    fn outcome(lambda: f64, r: f64) -> EpisodeOutcome {
        EpisodeOutcome {
            metrics: Metrics {
                psi: 0.5,
                sigma: 0.1,
                xi: 0.2,
                kappa: 0.4,
                lambda,
            },
            returns: vec![r, -r],
        }
    }

    #[test]
    fn absurd_durations_do_not_overflow() {
        let now = Instant::now();
        assert!(later(now, Duration::MAX) > now);
        assert_eq!(
            later(now, Duration::from_secs(3)),
            now + Duration::from_secs(3)
        );
    }

    #[test]
    fn report_mean_averages_episodes() {
        let mut rep = SitlReport {
            episodes: vec![],
            counters: Default::default(),
            timeouts: 0,
            undecodable: 0,
            discarded_bytes: 0,
        };
        assert!(rep.mean().is_none());
        rep.episodes.push(outcome(1.0, 0.25));
        assert_eq!(rep.mean().unwrap(), outcome(1.0, 0.25));
        rep.episodes.push(outcome(2.0, 0.75));
        let m = rep.mean().unwrap();
        assert!((m.metrics.lambda - 1.5).abs() < 1e-15);
        assert!((m.metrics.psi - 0.5).abs() < 1e-15);
        assert!((m.returns[0] - 0.5).abs() < 1e-15 && (m.returns[1] + 0.5).abs() < 1e-15);
    }
}
