//! The SITL loop end to end: `agsc sitl`'s server runs in-process on ephemeral UDP ports, one
//! scripted MAVLink client per vehicle replays `data/episodes/purdue-scripted-a.csv` by sending
//! the setpoints of its column each slot (lockstep), and the final metrics must match
//! `agsc replay` of the same file.
//!
//! The clients are written from `docs/mavlink.md` alone (NED conventions, type masks, slot
//! stamps), not with the server's conversion helpers, so a convention error on either side shows
//! up as a metrics mismatch.
//!
//! Tolerance: the only difference between the two runs is the UAV velocity crossing the wire as
//! `f32`. That moves a UAV by ~|v|·τ·2⁻²⁴ ≈ 1.2e-5 m per 200 m slot move, which cannot flip a
//! relay choice, an access-list rank or a boundary decision (the episode's margins are ≥ 2e-3 m,
//! data/episodes/README.md), so UGV nodes, loss counts and σ must be identical. The continuous
//! metrics then differ only through channel gains ∝ d^−α at positions Δd apart: relative
//! ≲ α·Δd/d per event, with Δd < 1e-4 m, d ≥ 50 m (the UAV altitude) and α ≤ 4, i.e. < 1e-5; we
//! assert 1e-6 relative (returns: 1e-7 absolute) for psi, xi, kappa, lambda.
//! Measured (purdue-scripted-a): UAV end positions 1.7e-5 m apart; relative differences
//! psi 3.3e-10, sigma 0, xi 1.6e-10, kappa 4.2e-10, lambda 5.9e-10; returns 1.3e-9 absolute.
//! (`cargo test --test sitl -- --nocapture` prints them.)

use std::collections::VecDeque;
use std::io::Write;
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::path::Path;
use std::thread;
use std::time::Duration;

use agsc_core::{Campus, Profile};
use agsc_train::scenario::load_env;
use agsc_train::sim::replay;
use agsc_train::sitl::{Mode, Server, SitlConfig};
use mavlink::dialects::common::{
    MavAutopilot, MavFrame, MavMessage, MavModeFlag, MavState, MavType, PositionTargetTypemask,
    HEARTBEAT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::error::MessageReadError;
use mavlink::{MavHeader, MavlinkReader};

const EPISODE: &str = "purdue-scripted-a.csv";

/// How a client talks to the server.
enum Link {
    /// A connected UDP socket (one datagram per message).
    Udp(UdpSocket),
    /// A TCP stream (as QEMU's `-serial tcp:` would open), with its reader.
    Tcp(TcpStream, Box<MavlinkReader<TcpStream>>),
}

/// A MAVLink 2 peer of the server.
struct Client {
    link: Link,
    sysid: u32,
    seq: u8,
    queue: VecDeque<(MavHeader, MavMessage)>,
    buf: Vec<u8>,
    /// Times each setpoint is sent (duplicates must not change anything).
    repeat: usize,
}

/// A failsafe against a hung test, not a timing assertion: the server sends at least a heartbeat
/// every second while it runs.
const READ_TIMEOUT: Duration = Duration::from_secs(20);

impl Client {
    fn connect(server: SocketAddr, sysid: u32) -> Client {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket.connect(server).unwrap();
        socket.set_read_timeout(Some(READ_TIMEOUT)).unwrap();
        Client::new(Link::Udp(socket), sysid)
    }

    fn connect_tcp(server: SocketAddr, sysid: u32) -> Client {
        let stream = TcpStream::connect(server).unwrap();
        stream.set_read_timeout(Some(READ_TIMEOUT)).unwrap();
        let reader = Box::new(MavlinkReader::new(stream.try_clone().unwrap()));
        Client::new(Link::Tcp(stream, reader), sysid)
    }

    fn new(link: Link, sysid: u32) -> Client {
        Client {
            link,
            sysid,
            seq: 0,
            queue: VecDeque::new(),
            buf: vec![0; 65_536],
            repeat: 1,
        }
    }

    fn send(&mut self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: self.sysid,
            component_id: 191,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut bytes = Vec::new();
        mavlink::write_v2_msg(&mut bytes, header, msg).unwrap();
        self.send_raw(&bytes);
    }

    fn send_raw(&mut self, bytes: &[u8]) {
        match &mut self.link {
            Link::Udp(s) => {
                s.send(bytes).unwrap();
            }
            Link::Tcp(s, _) => s.write_all(bytes).unwrap(),
        }
    }

    fn heartbeat(&mut self) {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }));
    }

    /// The next message, or `None` on the read timeout (or a closed stream).
    fn recv(&mut self) -> Option<(MavHeader, MavMessage)> {
        let socket = match &mut self.link {
            Link::Tcp(_, reader) => {
                return match reader.read_message::<MavMessage>(mavlink::MavlinkVersion::V2) {
                    Ok(m) => Some(m),
                    Err(MessageReadError::Io(_)) => None,
                    Err(MessageReadError::Parse(e)) => {
                        panic!("server sent an undecodable frame: {e}")
                    }
                };
            }
            Link::Udp(socket) => socket,
        };
        loop {
            if let Some(m) = self.queue.pop_front() {
                return Some(m);
            }
            let n = socket.recv(&mut self.buf).ok()?;
            let mut r = MavlinkReader::new(&self.buf[..n]);
            loop {
                match r.read_message::<MavMessage>(mavlink::MavlinkVersion::V2) {
                    Ok(m) => self.queue.push_back(m),
                    Err(MessageReadError::Io(_)) => break,
                    Err(MessageReadError::Parse(e)) => {
                        panic!("server sent an undecodable frame: {e}")
                    }
                }
            }
        }
    }
}

fn setpoint(target: u32, ms: u32, type_mask: u16, pos: [f32; 2], vel: [f32; 2]) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: ms,
        x: pos[0],
        y: pos[1],
        z: 0.0,
        vx: vel[0],
        vy: vel[1],
        vz: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(type_mask),
        target_system: target as u8,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

/// Vehicle k's agent for `episodes` episodes: acts once per slot on the SYSTEM_TIME that ends the
/// slot's burst, with the action of row t of its column. A slot is new when its `time_boot_ms`
/// differs from the last one acted on (a new episode restarts at 0). Returns the number of slots
/// it acted on.
fn fly(
    mut c: Client,
    k: usize,
    episodes: usize,
    file: &replay::ActionFile,
    env: &agsc_train::sim::Env,
) -> Result<usize, String> {
    let sc = env.scenario();
    let (nu, t_max) = (sc.num_uav, sc.num_slots);
    let tau_ms = (sc.tau_move * 1000.0) as u32;
    let sysid = 1 + k as u32;
    assert_eq!(c.sysid, sysid);
    c.heartbeat();
    let mut acted: Option<usize> = None;
    let mut slots = 0usize;
    let mut ended = 0usize;
    // Own LOCAL_POSITION_NED: (time_boot_ms, north, east).
    let mut own: Option<(u32, f32, f32)> = None;
    loop {
        let Some((h, msg)) = c.recv() else {
            // The final burst may be lost: after acting on the last slot, silence is the end.
            return if acted == Some(t_max - 1) && slots == episodes * t_max {
                Ok(slots)
            } else {
                Err(format!(
                    "vehicle {k}: no message after slot {acted:?} ({slots} slots)"
                ))
            };
        };
        match msg {
            MavMessage::LOCAL_POSITION_NED(p) if h.system_id == sysid => {
                own = Some((p.time_boot_ms, p.x, p.y));
            }
            MavMessage::SYSTEM_TIME(st) if h.system_id == 250 => {
                let ms = st.time_boot_ms;
                let t = (ms / tau_ms) as usize;
                if t >= t_max {
                    if acted == Some(t_max - 1) {
                        ended += 1;
                        acted = None;
                    }
                    if ended == episodes {
                        return Ok(slots);
                    }
                    continue;
                }
                if acted == Some(t) {
                    continue;
                }
                let Some((_, north, east)) = own.filter(|o| o.0 == ms) else {
                    // This slot's position was lost; the server repeats the burst.
                    continue;
                };
                let row = &file.rows[t];
                let msg = if k < nu {
                    // θ = a0·2π from +x (south) towards +y (east); NED = (−v cos θ, v sin θ).
                    let [a0, a1] = row.uav[k];
                    let theta = a0 * 2.0 * std::f64::consts::PI;
                    let v = a1 * sc.uav_speed_max;
                    let vel = [(-v * theta.cos()) as f32, (v * theta.sin()) as f32];
                    setpoint(sysid, ms, 3527, [0.0; 2], vel)
                } else {
                    // The node the UGV is on: nearest grid node to its NED position (x = −north).
                    let g = k - nu;
                    let (x, y) = (-f64::from(north), f64::from(east));
                    let campus = env.campus();
                    let node = (0..campus.grid.len())
                        .min_by(|&a, &b| {
                            let da = (campus.grid[a].x - x).hypot(campus.grid[a].y - y);
                            let db = (campus.grid[b].x - x).hypot(campus.grid[b].y - y);
                            da.total_cmp(&db)
                        })
                        .unwrap();
                    let cand = campus.candidates_of(node)[row.ugv[g]];
                    let target = campus.grid[cand.node as usize];
                    setpoint(
                        sysid,
                        ms,
                        3576,
                        [-target.x as f32, target.y as f32],
                        [0.0; 2],
                    )
                };
                for _ in 0..c.repeat {
                    c.send(&msg);
                }
                acted = Some(t);
                slots += 1;
            }
            _ => {}
        }
    }
}

/// Runs a client; on an error or a panic, calls `on_failure` (which stops the server, so the
/// other clients and the test end too) and returns the error.
fn guarded(
    on_failure: &(dyn Fn() + Sync),
    f: impl FnOnce() -> Result<usize, String>,
) -> Result<usize, String> {
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f))
        .unwrap_or_else(|_| Err("client panicked".to_string()));
    if r.is_err() {
        on_failure();
    }
    r
}

fn rel(a: f64, b: f64) -> f64 {
    if a == b {
        0.0
    } else {
        (a - b).abs() / a.abs().max(b.abs())
    }
}

#[test]
fn lockstep_clients_replaying_an_action_file_match_agsc_replay() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../data/episodes")
        .join(EPISODE);
    let mut reference = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let sc = *reference.scenario();
    let file = replay::read_action_file(&path, sc.num_uav, sc.num_ugv, sc.num_slots).unwrap();
    let want = replay::replay(&mut reference, &file, &path).unwrap();

    let mut env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let config = SitlConfig {
        udp_base: 0,
        offboard_base: None,
        gcs_port: None,
        tcp_ports: vec![0; 4],
        mode: Mode::Lockstep {
            slot_timeout: Duration::from_secs(60),
        },
        episodes: 1,
    };
    let server = Server::bind(config, &env).unwrap();
    // A failing client stops the server, so a failure ends the test instead of leaving the
    // server waiting for the missing vehicle's setpoints.
    let stop = server.stop_handle();
    let addrs = server.udp_addrs();
    assert_eq!(addrs.len(), 4);
    let tcp_addrs = server.tcp_addrs();
    assert_eq!(tcp_addrs.len(), 4);
    let client_env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();

    let (report, env, flown) = thread::scope(|s| {
        let srv = s.spawn(move || {
            let r = server.run(&mut env);
            (r, env)
        });
        // Noise on uav1's port first: garbage bytes, a setpoint for a system that does not
        // exist, a MAVLink 1 heartbeat. None of it may change the episode.
        let mut noise = Client::connect(addrs[0], 255);
        // Garbage on a TCP connection too, which then closes.
        let mut tcp_noise = TcpStream::connect(tcp_addrs[0]).unwrap();
        tcp_noise
            .write_all(b"\xfd\x01\x00\x00 garbage \xfe\x02")
            .unwrap();
        drop(tcp_noise);
        noise.send_raw(b"\xfd\x09garbage\x00\xfe\xff\xfe\x00not mavlink at all");
        noise.send(&setpoint(77, 0, 3527, [0.0; 2], [20.0, 0.0]));
        let mut v1 = Vec::new();
        mavlink::write_v1_msg(
            &mut v1,
            MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 0,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        )
        .unwrap();
        noise.send_raw(&v1);
        // uav1..ugv1 over UDP, ugv2 over TCP (as firmware in QEMU would connect).
        let clients: Vec<_> = (0..4)
            .map(|k| {
                let sysid = 1 + k as u32;
                let client = if k == 3 {
                    Client::connect_tcp(tcp_addrs[k], sysid)
                } else {
                    Client::connect(addrs[k], sysid)
                };
                let (file, env, stop) = (&file, &client_env, &stop);
                s.spawn(move || guarded(&|| stop.stop(), || fly(client, k, 1, file, env)))
            })
            .collect();
        let flown: Vec<Result<usize, String>> =
            clients.into_iter().map(|c| c.join().unwrap()).collect();
        let (report, env) = srv.join().unwrap();
        (report, env, flown)
    });
    let report = report.unwrap_or_else(|e| panic!("server: {e}; clients: {flown:?}"));
    for f in &flown {
        assert_eq!(f.as_ref().copied(), Ok(sc.num_slots), "{flown:?}");
    }

    // Every slot advanced on complete setpoints; nothing was replaced.
    let c = report.counters;
    assert_eq!(report.timeouts, 0);
    assert_eq!(
        (
            c.missing,
            c.not_finite,
            c.masked,
            c.not_a_candidate,
            c.wrong_kind
        ),
        (0, 0, 0, 0, 0),
        "{c:?}"
    );
    assert_eq!(c.wrong_target, 1, "the noise setpoint");
    assert!(c.setpoints >= (sc.num_slots * 4) as u64);

    // Identical discrete outcome: UGV nodes, loss counts.
    for g in 0..sc.num_ugv {
        assert_eq!(env.ugv_node(g), reference.ugv_node(g), "ugv{}", g + 1);
    }
    for (a, b) in env.totals().iter().zip(reference.totals()) {
        assert_eq!(a.loss_count, b.loss_count);
    }
    // UAVs end within the f32 velocity quantisation of the replayed positions.
    let mut max_pos = 0.0f64;
    for (a, b) in env.uavs().iter().zip(reference.uavs()) {
        max_pos = max_pos.max((a.x - b.x).hypot(a.y - b.y));
    }
    assert!(max_pos < 1e-4, "UAV position difference {max_pos} m");

    let got = report.mean().unwrap();
    let (m, w) = (&got.metrics, &want.metrics);
    let diffs = [
        ("psi", rel(m.psi, w.psi)),
        ("sigma", rel(m.sigma, w.sigma)),
        ("xi", rel(m.xi, w.xi)),
        ("kappa", rel(m.kappa, w.kappa)),
        ("lambda", rel(m.lambda, w.lambda)),
    ];
    eprintln!("SITL vs replay: max UAV position difference {max_pos:.3e} m; relative: {diffs:?}");
    for (name, d) in diffs {
        assert!(d < 1e-6, "{name}: relative difference {d:e}");
    }
    // The replayed file is the committed reference episode.
    assert!(rel(w.lambda, 0.722017570695149) < 1e-12);
    // σ counts events: identical, not merely close.
    assert_eq!(m.sigma, w.sigma);
    let mut max_ret = 0.0f64;
    for (a, b) in got.returns.iter().zip(&want.returns) {
        max_ret = max_ret.max((a - b).abs());
    }
    eprintln!("SITL vs replay: max absolute return difference {max_ret:.3e}");
    assert!(max_ret < 1e-7, "returns differ by {max_ret:e}");
}

/// The binary: `agsc sitl --lockstep --udp-base 0 --episodes 2 --json` prints its ports on stderr,
/// flies the same clients twice (the clock restarts at 0 for the second episode), and prints
/// exactly one JSON object with `agsc replay --json`'s keys on stdout: the mean of two identical
/// episodes, i.e. the replay's values.
#[test]
fn the_binary_prints_one_json_object_with_the_replay_keys() {
    const EPISODES: usize = 2;
    use std::io::{BufRead, BufReader, Read};
    use std::process::{Command, Stdio};

    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../data/episodes")
        .join(EPISODE);
    let client_env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let sc = *client_env.scenario();
    let file = replay::read_action_file(&path, sc.num_uav, sc.num_ugv, sc.num_slots).unwrap();
    let expected: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(path.with_file_name("purdue-scripted-a.expected.json")).unwrap(),
    )
    .unwrap();

    let child = Command::new(env!("CARGO_BIN_EXE_agsc"))
        .args([
            "sitl",
            "--campus",
            "purdue",
            "--lockstep",
            "--udp-base",
            "0",
            "--offboard-base",
            "0",
            "--gcs-port",
            "0",
            "--episodes",
            "2",
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let child = std::sync::Mutex::new(child);
    let mut stderr = BufReader::new(child.lock().unwrap().stderr.take().unwrap());
    let mut addrs = Vec::new();
    let mut line = String::new();
    while addrs.len() < 4 {
        line.clear();
        assert!(stderr.read_line(&mut line).unwrap() > 0, "agsc sitl exited");
        // "sitl: uav1 = sysid 1: udp 127.0.0.1:PORT"
        if let Some(a) = line.trim().split("udp ").nth(1) {
            addrs.push(a.parse::<SocketAddr>().unwrap());
        }
    }
    // Keep draining stderr so the server never blocks on a full pipe.
    let drain = thread::spawn(move || {
        let mut rest = String::new();
        let _ = stderr.read_to_string(&mut rest);
        rest
    });
    let flown: Vec<Result<usize, String>> = thread::scope(|s| {
        let hs: Vec<_> = (0..4)
            .map(|k| {
                let client = Client::connect(addrs[k], 1 + k as u32);
                let (file, env, child) = (&file, &client_env, &child);
                let kill = move || {
                    let _ = child.lock().unwrap().kill();
                };
                s.spawn(move || guarded(&kill, || fly(client, k, EPISODES, file, env)))
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let out = child.into_inner().unwrap().wait_with_output().unwrap();
    let log = drain.join().unwrap();
    assert!(out.status.success(), "{log}");
    for f in &flown {
        assert_eq!(
            f.as_ref().copied(),
            Ok(EPISODES * sc.num_slots),
            "{flown:?}"
        );
    }
    assert_eq!(log.matches("done: psi").count(), EPISODES, "{log}");
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(stdout.lines().count(), 1, "{stdout}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let obj = v.as_object().unwrap();
    let mut keys: Vec<&str> = obj.keys().map(|k| k.as_str()).collect();
    keys.sort();
    assert_eq!(
        keys,
        ["campus", "kappa", "lambda", "psi", "returns", "sigma", "xi"]
    );
    assert_eq!(obj["campus"], "purdue");
    assert_eq!(obj["sigma"], expected["sigma"]);
    for k in ["psi", "xi", "kappa", "lambda"] {
        let (a, b) = (obj[k].as_f64().unwrap(), expected[k].as_f64().unwrap());
        assert!(rel(a, b) < 1e-6, "{k}: {a} vs {b}");
    }
    assert_eq!(obj["returns"].as_array().unwrap().len(), 4);
}

#[test]
fn bad_sitl_flags_are_clear_errors() {
    use std::process::Command;
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_agsc"))
            .arg("sitl")
            .args(args)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(o.stdout.is_empty(), "{args:?} printed on stdout");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    assert!(run(&["--speedup", "0"]).contains("speedup must be positive"));
    assert!(run(&["--speedup", "NaN"]).contains("speedup must be positive"));
    assert!(run(&["--lockstep", "--slot-timeout=-1"]).contains("--slot-timeout"));
    assert!(run(&["--episodes", "0"]).contains("episodes must be at least 1"));
    assert!(run(&["--tcp", "0", "0", "0", "0", "0"]).contains("5 TCP ports for 4 vehicles"));
    assert!(run(&["--udp-base", "65534"]).contains("go past 65535"));
}

// ---- issue 9: robustness of the server under hostile peers ----------------------------------

/// Records, for `window` after the episode starts, the arrival times of uav1's HEARTBEAT and
/// LOCAL_POSITION_NED at a UDP peer of port 0, in clock mode at real time (10 s slots), with
/// `extra` more peers arriving together shortly after the start. Returns the largest gaps
/// (heartbeat, position) in seconds, measured from the first of each.
fn clock_mode_gaps(extra: usize, window: Duration) -> (f64, f64) {
    use std::time::Instant;
    let mut env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let config = SitlConfig {
        udp_base: 0,
        offboard_base: None,
        gcs_port: None,
        tcp_ports: vec![],
        mode: Mode::Clock { speedup: 1.0 },
        episodes: 1,
    };
    let server = Server::bind(config, &env).unwrap();
    let stop = server.stop_handle();
    let addrs = server.udp_addrs();
    thread::scope(|s| {
        let srv = s.spawn(move || server.run(&mut env));
        let mut a = Client::connect(addrs[0], 1);
        a.heartbeat();
        let start = Instant::now();
        let (mut hb, mut pos) = (Vec::new(), Vec::new());
        let mut others = Vec::new();
        while start.elapsed() < window {
            if others.is_empty() && extra > 0 && start.elapsed() > Duration::from_millis(300) {
                for j in 0..extra {
                    let mut c = Client::connect(addrs[j % addrs.len()], 1 + (j % 4) as u32);
                    c.heartbeat();
                    others.push(c);
                }
            }
            let Some((h, m)) = a.recv() else { break };
            let t = start.elapsed().as_secs_f64();
            match m {
                MavMessage::HEARTBEAT(_) if h.system_id == 1 => hb.push(t),
                MavMessage::LOCAL_POSITION_NED(_) if h.system_id == 1 => pos.push(t),
                _ => {}
            }
        }
        stop.stop();
        let _ = srv.join().unwrap();
        let max_gap = |v: &[f64]| {
            let mut g = 0.0f64;
            for w in v.windows(2) {
                g = g.max(w[1] - w[0]);
            }
            // The time from the last arrival to the end of the window is a gap too.
            g.max(window.as_secs_f64() - v.last().copied().unwrap_or(0.0))
        };
        (max_gap(&hb), max_gap(&pos))
    })
}

/// Issue 9 item 12: each new peer used to push every vehicle's next 1 Hz HEARTBEAT back by a
/// second (4 peers arriving together: a 4 s gap). A peer never waits much more than 1 s.
#[test]
fn new_peers_do_not_delay_the_heartbeats_of_the_others() {
    let (hb, _) = clock_mode_gaps(4, Duration::from_millis(3500));
    eprintln!("largest heartbeat gap with 4 peers arriving: {hb:.3} s");
    assert!(hb < 1.3, "a peer waited {hb:.3} s for a heartbeat");
}

/// Issue 9 item 13: in clock mode at real time (10 s slots) the vehicles' LOCAL_POSITION_NED
/// arrives at ≥ 1 Hz between bursts, so an agent's own telemetry never looks lost.
#[test]
fn clock_mode_sends_positions_between_bursts() {
    let (_, pos) = clock_mode_gaps(0, Duration::from_millis(3500));
    eprintln!("largest LOCAL_POSITION_NED gap in a 10 s slot: {pos:.3} s");
    assert!(pos < 1.3, "{pos:.3} s without LOCAL_POSITION_NED");
}

/// Issue 9 item 10: a TCP peer that keeps streaming garbage used to hold the server (and its
/// final JSON) until the peer stopped. The server returns once its episodes are done.
#[test]
fn a_tcp_peer_streaming_garbage_does_not_hold_the_server() {
    use std::sync::atomic::{AtomicBool, Ordering};
    let mut env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let config = SitlConfig {
        udp_base: 0,
        offboard_base: None,
        gcs_port: None,
        tcp_ports: vec![0],
        // 100 slots of 1 ms: the episode is over long before the peer stops.
        mode: Mode::Clock { speedup: 1.0e4 },
        episodes: 1,
    };
    let server = Server::bind(config, &env).unwrap();
    let tcp = server.tcp_addrs()[0];
    let stop = server.stop_handle();
    let writing = AtomicBool::new(true);
    let (tx, rx) = std::sync::mpsc::channel();
    thread::scope(|s| {
        s.spawn(move || {
            let r = server.run(&mut env);
            let _ = tx.send(r.map(|r| r.discarded_bytes));
        });
        let writing = &writing;
        s.spawn(move || {
            let mut peer = TcpStream::connect(tcp).unwrap();
            let junk = [0x55u8; 1024];
            while writing.load(Ordering::Relaxed) {
                if peer.write_all(&junk).is_err() {
                    break;
                }
            }
        });
        let got = rx.recv_timeout(Duration::from_secs(8));
        writing.store(false, Ordering::Relaxed);
        stop.stop();
        let discarded = got
            .expect("the server did not return within 8 s of a 0.1 s episode")
            .expect("server run");
        // Issue 9 item 14: the garbage is counted at the end of the run.
        assert!(discarded > 0);
    });
}

/// The bounded soak test (issue 9): the four vehicles fly the reference episode in lockstep
/// while a flood hits every port — garbage bytes, CRC-broken frames, setpoints stamped for
/// the previous slots or between slots, setpoints for systems and components that do not
/// exist, NaN setpoints and NaN telemetry, and every client sending each setpoint three times —
/// plus a TCP peer streaming garbage. The metrics must be identical to the clean run's, and
/// the whole test is bounded (≤ 30 s).
#[test]
fn soak_under_a_mixed_flood_gives_the_clean_runs_metrics() {
    const SOAK_EPISODES: usize = 3;
    use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
    use std::time::Instant;
    let started = Instant::now();
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../data/episodes")
        .join(EPISODE);
    let client_env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let sc = *client_env.scenario();
    let file = replay::read_action_file(&path, sc.num_uav, sc.num_ugv, sc.num_slots).unwrap();

    let run = |flood: bool| {
        let mut env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
        let config = SitlConfig {
            udp_base: 0,
            offboard_base: None,
            gcs_port: None,
            tcp_ports: vec![0],
            mode: Mode::Lockstep {
                slot_timeout: Duration::from_secs(20),
            },
            episodes: SOAK_EPISODES,
        };
        let server = Server::bind(config, &env).unwrap();
        let stop = server.stop_handle();
        let addrs = server.udp_addrs();
        let addrs = &addrs;
        let tcp = server.tcp_addrs()[0];
        let done = AtomicBool::new(false);
        let sent = AtomicU32::new(0);
        let (report, flown) = thread::scope(|s| {
            let srv = s.spawn(move || server.run(&mut env));
            let (done, sent) = (&done, &sent);
            // The bound: a run still going after 30 s is stopped (and the test fails).
            let watchdog = stop.clone();
            s.spawn(move || {
                while !done.load(Ordering::Relaxed) {
                    if started.elapsed() > Duration::from_secs(30) {
                        watchdog.stop();
                        break;
                    }
                    thread::sleep(Duration::from_millis(50));
                }
            });
            if flood {
                // The flood is a peer itself: it learns the current slot from SYSTEM_TIME and
                // stamps its setpoints so that none can ever be a slot's current one.
                s.spawn(move || {
                    let mut f = Client::connect(addrs[0], 255);
                    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
                    sock.set_nonblocking(true).unwrap();
                    f.heartbeat();
                    let mut slot_ms = 0u32;
                    let mut i = 0u32;
                    let mut buf = vec![0u8; 65_536];
                    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
                    while !done.load(Ordering::Relaxed) {
                        if let Link::Udp(u) = &f.link {
                            u.set_nonblocking(true).unwrap();
                            while let Ok(n) = u.recv(&mut buf) {
                                let mut r = MavlinkReader::new(&buf[..n]);
                                while let Ok((h, m)) = r.read_any_message::<MavMessage>() {
                                    if let (250, MavMessage::SYSTEM_TIME(st)) = (h.system_id, m) {
                                        slot_ms = st.time_boot_ms;
                                    }
                                }
                            }
                        }
                        let k = (i % 4) as usize;
                        let target = 1 + k as u32;
                        let (mask, vel) = if k < 2 {
                            (3527, [25.0f32, -3.0])
                        } else {
                            (3576, [0.0; 2])
                        };
                        let stale = [
                            slot_ms.wrapping_sub(10_000),
                            slot_ms.wrapping_sub(20_000),
                            slot_ms + 1,
                            slot_ms + 5_000,
                        ][(i / 4 % 4) as usize];
                        let mut bytes = Vec::new();
                        let put = |sysid: u32, msg: &MavMessage, bytes: &mut Vec<u8>| {
                            let h = MavHeader {
                                system_id: sysid,
                                component_id: 190,
                                sequence: i as u8,
                            };
                            mavlink::write_v2_msg(bytes, h, msg).unwrap();
                        };
                        match i % 7 {
                            0 => {
                                bytes.extend_from_slice(b"\xfd\x20\x00\x00garbage\xfe\x10 \x00\xff")
                            }
                            1 => {
                                put(
                                    255,
                                    &setpoint(target, stale, mask, [100.0, 100.0], vel),
                                    &mut bytes,
                                );
                                let last = bytes.len() - 1;
                                bytes[last] ^= 0xff; // CRC broken
                            }
                            2 => put(
                                255,
                                &setpoint(target, stale, mask, [5.0, 5.0], vel),
                                &mut bytes,
                            ),
                            3 => put(
                                255,
                                &setpoint(77, slot_ms, 3527, [0.0; 2], [9.0, 9.0]),
                                &mut bytes,
                            ),
                            4 => {
                                let mut m = setpoint(target, slot_ms, mask, [0.0; 2], vel);
                                if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut m {
                                    d.target_component = 7;
                                }
                                put(255, &m, &mut bytes);
                            }
                            5 => put(
                                255,
                                &setpoint(target, stale, mask, [f32::NAN; 2], [f32::NAN; 2]),
                                &mut bytes,
                            ),
                            _ => {
                                let m = MavMessage::LOCAL_POSITION_NED(
                                    mavlink::dialects::common::LOCAL_POSITION_NED_DATA {
                                        time_boot_ms: slot_ms,
                                        x: f32::NAN,
                                        y: f32::NAN,
                                        z: f32::NAN,
                                        vx: f32::NAN,
                                        vy: f32::NAN,
                                        vz: f32::NAN,
                                    },
                                );
                                put(target, &m, &mut bytes);
                                put(target, &hb, &mut bytes);
                            }
                        }
                        let _ = sock.send_to(&bytes, addrs[k]);
                        sent.fetch_add(1, Ordering::Relaxed);
                        i = i.wrapping_add(1);
                        thread::sleep(Duration::from_micros(500));
                    }
                });
                s.spawn(move || {
                    let mut peer = TcpStream::connect(tcp).unwrap();
                    while !done.load(Ordering::Relaxed) {
                        if peer.write_all(&[0xfd; 512]).is_err() {
                            break;
                        }
                        thread::sleep(Duration::from_millis(1));
                    }
                });
            }
            let clients: Vec<_> = (0..4)
                .map(|k| {
                    let mut client = Client::connect(addrs[k], 1 + k as u32);
                    client.repeat = if flood { 3 } else { 1 };
                    let (file, env, stop) = (&file, &client_env, &stop);
                    s.spawn(move || {
                        guarded(&|| stop.stop(), || fly(client, k, SOAK_EPISODES, file, env))
                    })
                })
                .collect();
            let flown: Vec<Result<usize, String>> =
                clients.into_iter().map(|c| c.join().unwrap()).collect();
            let report = srv.join().unwrap();
            done.store(true, Ordering::Relaxed);
            (report, flown)
        });
        let report = report.unwrap_or_else(|e| panic!("server: {e}; clients: {flown:?}"));
        (report, sent.load(Ordering::Relaxed))
    };
    let (clean, _) = run(false);
    let (soaked, sent) = run(true);
    let elapsed = started.elapsed();
    let c = soaked.counters;
    eprintln!(
        "soak: {sent} flood datagrams in {elapsed:.1?}; counters {c:?}; discarded {} bytes",
        soaked.discarded_bytes
    );
    assert!(sent > 100, "the flood sent only {sent} datagrams");
    assert!(
        c.stale > 0 && c.wrong_target > 0 && soaked.discarded_bytes > 0,
        "{c:?}"
    );
    assert_eq!(
        (soaked.timeouts, c.missing, c.not_finite),
        (0, 0, 0),
        "{c:?}"
    );
    assert_eq!(
        soaked.episodes, clean.episodes,
        "the flood changed the episode"
    );
    assert!(elapsed < Duration::from_secs(30), "soak took {elapsed:?}");
}
