//! The onboard agent on UART0: flies the embedded blob's vehicle (`$AGSC_FIRMWARE_BLOB` at
//! build time, else the synthetic int8 UAV blob) over MAVLink (`docs/mavlink.md`), e.g. against
//! `agsc sitl --tcp PORT` with QEMU's `-serial tcp:127.0.0.1:PORT`. Prints each decision over
//! semihosting.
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
    flight::fly(data::FLY)
}
