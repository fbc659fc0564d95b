//! Every configuration committed under `configs/` parses as a training configuration and
//! passes validation, so the commands in its header work as written.

use std::path::Path;

use agsc_train::learn::config::{LrSchedule, TrainConfig};

#[test]
fn committed_configs_parse_and_validate() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let cfg = TrainConfig::from_toml_file(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            cfg.validate()
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            seen += 1;
        }
    }
    assert!(
        seen >= 1,
        "expected the committed configs in {}",
        dir.display()
    );
}

#[test]
fn the_reference_config_undoes_every_listed_default() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let r = TrainConfig::from_toml_file(&dir.join("hi-madrl-reference.toml")).unwrap();
    let d = TrainConfig::default();
    assert_eq!(r.algo, d.algo);
    assert!(d.critic_l2 == 0.0 && (r.critic_l2 - 1e-3).abs() < 1e-9);
    assert!(d.mask_in_update && !r.mask_in_update);
    assert_ne!(r.eoi_reward, d.eoi_reward);
    assert_eq!(r.eoi_coef, 0.003);
    assert!(d.hcopo_phi_deg == 30.0 && r.hcopo_phi_deg == 0.0);
    assert!(d.entropy_decay == 1.0 && r.entropy_decay == 0.99);
    assert!(d.actor_lr == 4e-4 && d.critic_lr == 4e-4 && d.lr_schedule == LrSchedule::Linear);
    assert!(r.actor_lr == 2e-4 && r.critic_lr == 2e-4 && r.lr_schedule == LrSchedule::Constant);
}
