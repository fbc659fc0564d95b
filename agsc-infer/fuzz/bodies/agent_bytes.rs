//! Body of the `agent_bytes` fuzz target, shared by cargo-fuzz (`fuzz_targets/agent_bytes.rs`)
//! and the stable runner (`agsc-infer/tests/fuzz_bodies.rs`, `scripts/fuzz`).

use std::sync::OnceLock;

use agsc_core::blob::{AgentKind, Precision};
use agsc_infer::agent::{AgentConfig, DefaultAgent, SerialLink};
use agsc_infer::host::BlobSpec;
use agsc_infer::Policy;

fn blob(ugv: bool) -> &'static [u8] {
    static UAV: OnceLock<Vec<u8>> = OnceLock::new();
    static UGV: OnceLock<Vec<u8>> = OnceLock::new();
    let (cell, kind) = if ugv {
        (&UGV, AgentKind::Ugv)
    } else {
        (&UAV, AgentKind::Uav)
    };
    cell.get_or_init(|| {
        BlobSpec::example(kind, 3)
            .encode(Precision::Int8)
            .expect("example blob encodes")
    })
}

/// Gives at most `piece` bytes per read, `Ok(0)` once the input is used up.
struct Pieces<'a> {
    bytes: &'a [u8],
    piece: usize,
}

impl embedded_io::ErrorType for Pieces<'_> {
    type Error = core::convert::Infallible;
}

impl embedded_io::Read for Pieces<'_> {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let n = buf.len().min(self.piece).min(self.bytes.len());
        buf[..n].copy_from_slice(&self.bytes[..n]);
        self.bytes = &self.bytes[n..];
        Ok(n)
    }
}

/// The target: see the file docs of `fuzz_targets/agent_bytes.rs`.
pub fn run(data: &[u8]) {
    let Some((&mode, stream)) = data.split_first() else {
        return;
    };
    let policy = Policy::from_bytes(blob(mode % 2 == 1)).expect("valid blob");
    let config = AgentConfig::for_blob(policy.blob());
    let mut agent = Box::new(DefaultAgent::new(policy, config).expect("fits"));
    let piece = usize::from(mode / 2) + 1;
    let mut link = SerialLink::new(
        Pieces {
            bytes: stream,
            piece,
        },
        Vec::new(),
    );
    let mut now = 0u64;
    for step in 0..stream.len() / piece + 8 {
        if step % 64 == 0 {
            now += 37 * u64::from(stream.get(step).copied().unwrap_or(1));
        }
        let Ok(_) = agent.step(&mut link, now);
    }
    let out = std::mem::take(link.writer());
    let mut reader = agsc_infer::agent::mavlink::MavlinkReader::new(&out[..]);
    while let Ok((h, _)) =
        reader.read_any_message::<agsc_infer::agent::mavlink::dialects::common::MavMessage>()
    {
        assert_eq!(h.system_id, u32::from(agent.system_id()));
    }
}
