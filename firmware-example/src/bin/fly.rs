//! The onboard agent on UART0: flies the embedded blob's vehicle over MAVLink
//! (`docs/mavlink.md`), e.g. against `agsc sitl --tcp PORT` with QEMU's
//! `-serial tcp:127.0.0.1:PORT`. Prints each decision over semihosting.
#![no_std]
#![no_main]

use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::hprintln;
use firmware_example::{data, millis, on_systick, stack, start_millis, Uart0};
use panic_semihosting as _;

use agsc_infer::agent::{AgentConfig, DefaultAgent, SerialLink, Setpoint};
use agsc_infer::Policy;

#[exception]
fn SysTick() {
    on_systick();
}

fn fail(what: &str) -> ! {
    hprintln!("fly: {}", what);
    firmware_example::exit(false)
}

#[entry]
fn main() -> ! {
    // Everything below main's frame is unused yet: paint it to report the stack high-water mark.
    stack::paint();
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        fail("peripherals taken")
    };
    let Some(uart) = Uart0::take() else {
        fail("UART0 taken")
    };
    let (rx, tx) = uart.split(115_200);
    start_millis(&mut cp.SYST);
    let policy = match Policy::from_bytes(data::FLY) {
        Ok(p) => p,
        Err(_) => fail("embedded blob rejected"),
    };
    let config = AgentConfig::for_blob(policy.blob());
    let mut agent = match DefaultAgent::new(policy, config) {
        Ok(a) => a,
        Err(_) => fail("blob does not fit the agent's capacity (4 agents, 100 PoIs, width 316)"),
    };
    hprintln!(
        "fly: agent {} (sysid {}), {:?}, {} B blob; MAVLink on UART0",
        agent.system_id() - 1,
        agent.system_id(),
        agent.policy().kind(),
        data::FLY.len()
    );
    let mut link = SerialLink::new(rx, tx);
    loop {
        let Ok(decision) = agent.step(&mut link, millis());
        if let Some(d) = decision {
            let (Setpoint::Velocity { north, east } | Setpoint::Position { north, east }) =
                d.setpoint;
            hprintln!(
                "fly: slot {} ms: {:?} -> ({}, {}); faults {}; stack high-water {} B",
                d.slot_ms,
                d.action,
                north,
                east,
                agent.stats().faults,
                stack::high_water()
            );
        }
    }
}
