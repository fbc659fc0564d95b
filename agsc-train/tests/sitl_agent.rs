//! The onboard agent's own code (`agsc_infer::agent`: `Agent`, `UdpLink`, `fly`, as `agsc fly`
//! runs them) against `agsc sitl`'s server in-process, in clock mode, where a vehicle flies its
//! setpoints only while armed in OFFBOARD (issue 15 item 4): the agent must get both requests
//! acknowledged, stream each slot's setpoint at 10 Hz, and the server must fly it from the
//! first slot on.

use std::sync::Arc;
use std::thread;
use std::time::Duration;

use agsc_core::blob::{AgentKind, Precision};
use agsc_core::params::Scenario;
use agsc_core::{Campus, Profile};
use agsc_infer::agent::udp::{fly, UdpLink};
use agsc_infer::agent::{AgentConfig, DefaultAgent, Request};
use agsc_infer::host::BlobSpec;
use agsc_infer::Policy;
use agsc_train::scenario::load_campus;
use agsc_train::sim::Env;
use agsc_train::sitl::{Mode, Server, SitlConfig};

/// Slots of the episode (the reference has 100; the mission check does not compare it).
const SLOTS: usize = 12;
/// Simulated seconds per wall-clock second: 10 s slots last 0.5 s.
const SPEEDUP: f64 = 20.0;

#[test]
fn the_agent_is_acknowledged_into_armed_offboard_and_flies_at_10_hz() {
    let mut sc = Scenario::new(Campus::Purdue, Profile::Reference);
    sc.num_slots = SLOTS;
    let data = load_campus(Campus::Purdue, sc.ugv_actions, None).unwrap();
    let mut env = Env::new(sc, Arc::new(data)).unwrap();
    let config = SitlConfig {
        udp_base: 0,
        offboard_base: None,
        gcs_port: None,
        tcp_ports: vec![],
        mode: Mode::Clock { speedup: SPEEDUP },
        episodes: 1,
    };
    let server = Server::bind(config, &env).unwrap();
    let uav1 = server.udp_addrs()[0];
    // A purdue-shaped UAV policy for agent 0 (synthetic weights; the mission check passes).
    let bytes = BlobSpec::example(AgentKind::Uav, 7)
        .encode(Precision::Int8)
        .unwrap();
    let policy = Policy::from_bytes(&bytes).unwrap();
    let mut agent =
        Box::new(DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).unwrap());
    let last_ms = (SLOTS as u32) * 10_000;

    let report = thread::scope(|s| {
        let srv = s.spawn(|| server.run(&mut env));
        let mut link = UdpLink::connect(&format!("udpout:{uav1}")).unwrap();
        // The final slot's burst comes too; its decision ends the flight.
        fly(&mut agent, &mut link, Duration::from_secs(20), |d| {
            d.slot_ms < last_ms
        })
        .unwrap();
        srv.join().unwrap().unwrap()
    });

    let stats = *agent.stats();
    eprintln!("agent: {stats:?}; server: {:?}", report.counters);
    assert_eq!(agent.requests(), [Request::Done, Request::Done]);
    assert_eq!(stats.commands_given_up, 0);
    assert!(
        (2..=4).contains(&stats.commands_sent),
        "OFFBOARD and arming, at most one retry each: {stats:?}"
    );
    assert_eq!(stats.decisions, SLOTS as u32 + 1, "slots 0..=T");
    assert_eq!(stats.faults, 0);
    // 0.5 s slots and a 100 ms period: about 5 per slot; 3 leaves room for a busy machine.
    assert!(
        stats.setpoints_sent >= 3 * stats.decisions,
        "not re-sent at 10 Hz: {stats:?}"
    );
    // The server got them (loopback) and flew uav1 from the first step on: OFFBOARD was
    // acknowledged as soon as setpoints streamed, within slot 0.
    assert!(
        report.counters.setpoints * 10 >= u64::from(stats.setpoints_sent) * 9,
        "{:?}",
        report.counters
    );
    assert!(
        report.counters.not_offboard <= 1,
        "uav1's setpoints were not flown: {:?}",
        report.counters
    );
    assert_eq!(report.episodes.len(), 1);
}
