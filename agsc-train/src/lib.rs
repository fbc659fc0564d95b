pub mod data;
pub mod learn;
