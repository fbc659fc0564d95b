//! Criterion benchmark of one environment step (every agent acts, every observation is built).

use criterion::{criterion_group, criterion_main, Criterion};

use agsc_core::{Campus, Profile};
use agsc_train::bench::ActionRng;
use agsc_train::scenario::load_env;

fn env_step(c: &mut Criterion) {
    for campus in Campus::ALL {
        let mut env = load_env(campus, Profile::Reference, None).expect("built-in campus data");
        let mut rng = ActionRng::new(1);
        let (mut uav, mut ugv) = ([[0.0; 2]; 2], [0usize; 2]);
        c.bench_function(&format!("env_step/{}", campus.name()), |b| {
            b.iter(|| {
                rng.actions(&env, &mut uav, &mut ugv);
                if env.step(&uav, &ugv).expect("valid actions") {
                    env.reset(1);
                }
            })
        });
    }
}

criterion_group!(benches, env_step);
criterion_main!(benches);
