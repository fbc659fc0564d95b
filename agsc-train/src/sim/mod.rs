//! The simulator: the authors' environment, exact in the `reference` profile.
//!
//! * [`campus`] — a campus prepared for simulation (PoIs, road grid, candidates, start node).
//! * [`mod@env`] — one episode: reset, step, masks, rewards, neighbour streams, final info, metrics.
//! * [`road`] — road-following UGV trips for the `paper` profile's speed limit.
//! * [`replay`] — action files (`t,uav1_heading,…`) and their replay.

pub mod campus;
pub mod env;
pub mod replay;
pub mod road;

pub use campus::{CampusData, CampusError};
#[cfg(feature = "test-support")]
pub use env::CollectEvent;
pub use env::{AuxRewards, Env, FinalInfo, SimError, StepError};
