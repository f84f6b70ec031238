//! Property test of the run directory's `config.json` parser: any bytes
//! either load as a `RunConfig` that writes back and loads the same, or give
//! an error naming the file; none panics. Seed printed.

#[path = "../../kitti/tests/support/runner.rs"]
mod runner;

use p2net_models::{
    CONFIG_FILE, Head, ModelError, NetConfig, RunConfig, ScoreAugment, TrainSettings,
    load_run_config,
};
use proptest::prelude::*;

fn run_config() -> impl Strategy<Value = RunConfig> {
    let seqs = prop::collection::vec("[0-9]{2}", 0..4);
    (
        (
            2usize..30,
            1usize..17,
            prop::collection::vec(1usize..2048, 0..6),
            // The feature variants: neighbours per previous frame, spatial.
            (1usize..17, 0usize..33),
        ),
        // Learning rates with an exact binary form, so equality is exact.
        (
            1usize..100,
            1usize..10_000,
            1u32..1024,
            1u32..=1024,
            any::<u64>(),
            0usize..8,
        ),
        ("[0-9a-f]{16}", seqs.clone(), seqs, "[ -~]{0,10}"),
    )
        .prop_map(
            |(
                (q, k, hidden, (neighbours, spatial)),
                (epochs, points, lr, decay, seed, prefetch),
                (fp, train, val, note),
            )| {
                let head = if seed % 3 == 0 {
                    Head::Residual
                } else {
                    Head::Direct
                };
                RunConfig {
                    p2net_version: "0.1.0".into(),
                    net: NetConfig {
                        q,
                        k,
                        hidden,
                        neighbours,
                        spatial,
                        head,
                    },
                    train: TrainSettings {
                        epochs,
                        points,
                        lr: lr as f64 / 1024.0,
                        lr_decay: decay as f64 / 1024.0,
                        seed,
                        val_stride: 1 + (seed % 3) as usize,
                        prefetch,
                        frames_per_step: 1 + (seed % 4) as usize,
                        class_weights: (seed % 2 == 0)
                            .then(|| (0..q).map(|c| 0.5 + c as f32 * 0.25).collect()),
                        augment: if seed % 5 == 0 {
                            ScoreAugment::NONE
                        } else {
                            ScoreAugment {
                                temperature: 1.0 + (seed % 7) as f32 * 0.25,
                                confusion: (seed % 3) as f32 * 0.125,
                                drop: (seed % 2) as f32 * 0.25,
                            }
                        },
                    },
                    label_config_fingerprint: fp,
                    train_sequences: train,
                    val_sequences: val,
                    extra: serde_json::json!({ "note": note }),
                }
            },
        )
}

fn write(dir: &std::path::Path, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(CONFIG_FILE);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn run_config_json() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = runner::runner("config.json", 96);
    r.run(&run_config(), |c| {
        write(
            dir.path(),
            serde_json::to_string_pretty(&c).unwrap().as_bytes(),
        );
        prop_assert_eq!(load_run_config(dir.path()).unwrap(), c);
        Ok(())
    })
    .unwrap();
    // Valid files with one byte changed or cut short, and garbage.
    let good = serde_json::to_vec_pretty(&RunConfig {
        p2net_version: "0.1.0".into(),
        net: NetConfig::paper(20, 2),
        train: TrainSettings::default(),
        label_config_fingerprint: "0123456789abcdef".into(),
        train_sequences: vec!["00".into()],
        val_sequences: vec!["08".into()],
        extra: serde_json::json!({}),
    })
    .unwrap();
    let inputs = prop_oneof![
        (0..good.len(), any::<u8>(), 0..good.len() + 1).prop_map(move |(at, flip, cut)| {
            let mut b = good.clone();
            b[at] ^= flip;
            b.truncate(cut.max(at + 1));
            b
        }),
        prop::collection::vec(any::<u8>(), 0..64),
    ];
    r.run(&inputs, |bytes| {
        let p = write(dir.path(), &bytes);
        match load_run_config(dir.path()) {
            Ok(c) => {
                write(dir.path(), serde_json::to_string(&c).unwrap().as_bytes());
                prop_assert_eq!(load_run_config(dir.path()).unwrap(), c);
            }
            Err(
                e @ (ModelError::NotFound { .. }
                | ModelError::BadFormat { .. }
                | ModelError::BadArgument { .. }
                | ModelError::Write { .. }
                | ModelError::Kitti(_)),
            ) => {
                prop_assert!(e.to_string().contains(&p.display().to_string()), "{}", e);
            }
            Err(e) => prop_assert!(false, "untyped error {e}"),
        }
        Ok(())
    })
    .unwrap();
}
