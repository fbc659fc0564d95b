//! `fly` with the synthetic int8 UGV blob (agent 2, sysid 3): position setpoints of road-grid
//! nodes over UART0.
#![no_std]
#![no_main]

use cortex_m_rt::{entry, exception};
use firmware_example::{data, flight, on_systick};
use panic_semihosting as _;

#[exception]
fn SysTick() {
    on_systick();
}

#[entry]
fn main() -> ! {
    flight::fly(data::UGV_I8)
}
