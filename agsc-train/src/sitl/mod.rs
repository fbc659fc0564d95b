//! `agsc sitl`: the simulator exposed as MAVLink systems, per `docs/mavlink.md`.
//!
//! Every vehicle k (agent order: UAVs, then UGVs) is MAVLink system `1 + k`, component 1; the task
//! server (PoI state, slot clock) is system 250. Each slot the server sends a telemetry burst on
//! every link and steps the environment with the setpoints the agents sent back.
//!
//! Layers:
//!
//! * [`agsc_core::contract`] — ids, type masks and the number conversions of the contract
//!   (actions ↔ setpoints, heading ↔ yaw, energy ↔ battery fields), shared with the onboard agent.
//! * [`autopilot`] — the PX4-like vehicle side: modes, arming, commands and their acks,
//!   parameters, the status messages.
//! * [`world`] — [`SitlWorld`]: environment state → the messages of a slot burst; incoming
//!   messages → stored setpoints → environment actions. No I/O, deterministic.
//! * [`server`] — [`Server`]: UDP sockets and TCP listeners, reader threads, the router and the
//!   lockstep / clock slot loop.
//!
//! ```no_run
//! use agsc_core::{Campus, Profile};
//! use agsc_train::scenario::load_env;
//! use agsc_train::sitl::{Mode, Server, SitlConfig};
//!
//! let mut env = load_env(Campus::Purdue, Profile::Reference, None)?;
//! let config = SitlConfig {
//!     mode: Mode::Lockstep { slot_timeout: std::time::Duration::from_secs(30) },
//!     ..SitlConfig::default()
//! };
//! let server = Server::bind(config, &env)?; // binds UDP 127.0.0.1:14580.., sends to 14540.., 14550
//! let report = server.run(&mut env)?;       // blocks until the episode is over
//! println!("lambda {}", report.episodes[0].metrics.lambda);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod autopilot;
pub mod server;
pub mod world;

use std::net::SocketAddr;

pub use server::{EpisodeOutcome, Mode, Server, SitlConfig, SitlReport, StopHandle};
pub use world::{Advance, SitlWorld};

use crate::sim::StepError;

/// Why the SITL server could not start or stopped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SitlError {
    /// A socket could not be bound.
    #[error("cannot bind {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// Another I/O failure.
    #[error("cannot {what}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// Invalid settings.
    #[error("{0}")]
    Config(String),
    /// More vehicles than system ids below the task server's.
    #[error("{vehicles} vehicles, but at most {max} fit below the task server's sysid 250")]
    TooManyVehicles {
        /// Vehicles of the scenario.
        vehicles: usize,
        /// The limit.
        max: usize,
    },
    /// The environment refused a step (cannot happen with the server's own checks).
    #[error("environment step: {0}")]
    Step(#[from] StepError),
    /// Every reader thread ended.
    #[error("all link reader threads ended")]
    ReadersGone,
    /// Stopped through a [`StopHandle`] before the episodes were over.
    #[error("stopped before the episodes were over")]
    Stopped,
}

/// The end-of-run JSON object: the keys of `agsc replay --json`
/// (`campus, psi, sigma, xi, kappa, lambda, returns`).
pub fn outcome_json(sc: &agsc_core::Scenario, out: &EpisodeOutcome) -> serde_json::Value {
    let m = &out.metrics;
    serde_json::json!({
        "campus": sc.campus.name(),
        "psi": m.psi,
        "sigma": m.sigma,
        "xi": m.xi,
        "kappa": m.kappa,
        "lambda": m.lambda,
        "returns": out.returns,
    })
}

/// The end-of-run metrics as text, in the layout of `agsc replay`.
pub fn outcome_text(sc: &agsc_core::Scenario, out: &EpisodeOutcome) -> String {
    use std::fmt::Write as _;
    let m = &out.metrics;
    let mut s = String::new();
    // Writing to a String cannot fail.
    let _ = writeln!(
        s,
        "campus  {} ({} profile)",
        sc.campus.name(),
        sc.profile.name()
    );
    let _ = writeln!(s, "psi     {:.10}  (data collection ratio)", m.psi);
    let _ = writeln!(s, "sigma   {:.10}  (data loss ratio)", m.sigma);
    let _ = writeln!(s, "xi      {:.10}  (energy consumption ratio)", m.xi);
    let _ = writeln!(s, "kappa   {:.10}  (fairness)", m.kappa);
    let _ = writeln!(s, "lambda  {:.10}  (efficiency)", m.lambda);
    for (n, r) in crate::scenario::agent_names(sc).iter().zip(&out.returns) {
        let _ = writeln!(s, "return  {n:<6} {r:.10}");
    }
    s
}
