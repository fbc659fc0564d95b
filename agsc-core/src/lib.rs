#![no_std]

pub mod blob;
