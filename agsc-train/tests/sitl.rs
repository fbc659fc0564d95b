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
                c.send(&msg);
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
