//! # agsc-core
//!
//! Everything the simulator (host, `std`) and the vehicles (`no_std`, no allocator) must agree on
//! bit for bit. No heap, no panics on any input; every function takes caller-owned buffers.
//!
//! Layers, bottom up:
//!
//! * [`params`] — the scenario: every constant with its unit, the `reference` and `paper`
//!   profiles and the individual model [`params::Switches`] between them.
//! * [`frame`] — lon/lat ↔ campus metres (x south, y east) ↔ local NED.
//! * [`channel`], [`energy`] — the AG-NOMA channel (LoS probability, gains, SINRs, capacities) and
//!   the rotary-wing energy model, as pure `f64` functions.
//! * [`obs`] — the observation layout and the one builder both sides use.
//! * [`action`] — UAV `[0,1]²` → heading/speed → displacement with the boundary rule; UGV candidate
//!   choice.
//! * [`metrics`] — ψ, σ, ξ, κ, λ as coded and as in the paper.
//! * [`contract`] — the MAVLink contract of the SITL server and the onboard agent: ids, type
//!   masks, setpoints, conversions, timeouts, PX4 mode numbers (no dependency on `mavlink`).
//! * [`blob`] — the policy-blob schema (postcard wire format, version, CRC-32): the only thing
//!   that crosses from the trainer to a vehicle.
//!
//! All floating-point math goes through `libm`, so host and firmware compute the same numbers
//! (with `std` in a build, inherent `f64` methods would otherwise shadow `no_std` ones).
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod action;
pub mod blob;
pub mod channel;
pub mod contract;
pub mod energy;
pub mod frame;
pub mod metrics;
pub mod obs;
pub mod params;

pub use params::{Campus, Profile, Scenario};
