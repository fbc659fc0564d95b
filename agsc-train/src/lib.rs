//! # agsc-train
//!
//! The host side of agsc:
//!
//! * [`data`] — parsers for the campus datasets (PoIs CSV, road graphml, road-distance JSON).
//! * [`sim`] — the environment, exact to the authors' code in the `reference` profile.
//! * [`scenario`] — building environments from a campus and a profile; `agsc info`.
//! * [`learn`] — the learners (IPPO, MAPPO, i-EOI, CoPO / h-CoPO) on fused, hand-differentiated
//!   MLPs, the training loop, checkpoints and evaluation; dfdx autodiff versions of the networks
//!   serve as the gradient oracle of its tests (`docs/algorithms.md`).
//! * [`run`] — run directories: their layout, policy snapshots, loading a trained run (its
//!   configuration, environment and actors) once, the directory lock.
//! * [`baselines`] — the baselines: Random, Shortest Path (GA tours) and e-Divert (MADDPG).
//! * [`export`] — actors → policy blobs (f32 / int8).
//! * [`onboard`] — flying exported blobs in-process with the onboard runtime; `agsc eval
//!   --runtime f32|int8`.
//! * [`experiments`] — studies (plan, local / Slurm runs, collect), statistics across seeds,
//!   plots.
//! * [`mod@bench`] — throughput measurements.
//! * [`sitl`] — `agsc sitl`: the simulator exposed as MAVLink systems over UDP / TCP.
//! * [`atomic`] — the atomic file write every output goes through.
//!
//! The `agsc` binary is the command line over these: its grammar and dispatch are
//! `src/main.rs`, one handler per command `src/commands.rs`.

#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod atomic;
pub mod baselines;
pub mod bench;
pub mod data;
pub mod experiments;
pub mod export;
pub mod learn;
pub mod onboard;
pub mod run;
pub mod scenario;
pub mod sim;
pub mod sitl;
