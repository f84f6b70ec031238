//! P²Net's layers on a burn device (`DeviceNet`, `p2net refine --device
//! gpu`) against the host's float32 network: on burn's CPU backend (flex)
//! in every build, and on burn's wgpu backend where the build has the `gpu`
//! feature and wgpu finds an adapter (Mesa's lavapipe in CI), otherwise
//! reported as skipped with the reason.

use std::sync::Arc;

use p2net_models::{DeviceNet, FoldedNet, InferenceNet, OffloadedNet, ScoreHead, wgpu_adapters};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[path = "../../infer/tests/support/mod.rs"]
mod support;
use support::{argmax, random_folded_net as net};

const SEED: u64 = 24;

/// Feature rows whose score groups are probabilities (the pool head takes
/// their logs).
fn features(n: usize, cols: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n * cols).map(|_| rng.random_range(0.01..1.0)).collect()
}

/// `device`'s probabilities against the host's: within `tol` each, and the
/// labels equal on at least `min_agree` of the rows.
fn compare_on(device: &str, tol: f32, min_agree: f64) {
    eprintln!("device_net: seed {SEED}, device {device}");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let q = 20;
    // The direct head (the paper), and a pool head over three score groups
    // (the last one the point's own).
    for (widths, pool) in [
        (vec![71usize, 128, 256, 128, q], false),
        (vec![66, 32, 3], true),
    ] {
        let cols = widths[0];
        let mut fp32 = net(&widths, &mut rng);
        if pool {
            fp32 = fp32.with_head(ScoreHead::Pool {
                columns: vec![0, 20, 45],
                own: 2,
                q,
                correction: false,
            });
        }
        let n = 3000;
        let x = features(n, cols, &mut rng);
        let want = InferenceNet::from_fp32(fp32.clone(), 1)
            .predict_proba(&x, n, cols)
            .unwrap();
        let on_device: Arc<dyn OffloadedNet> = Arc::new(DeviceNet::new(&fp32, device).unwrap());
        let got = InferenceNet::from_fp32(fp32, 1)
            .with_offload(on_device)
            .unwrap()
            .predict_proba(&x, n, cols)
            .unwrap();
        assert_eq!(got.len(), want.len());
        let worst = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst <= tol,
            "{device} {widths:?}: largest difference {worst}"
        );
        let agree = got
            .chunks(q)
            .zip(want.chunks(q))
            .filter(|(a, b)| argmax(a) == argmax(b))
            .count();
        assert!(
            agree as f64 >= min_agree * n as f64,
            "{device} {widths:?}: {agree} of {n} labels equal"
        );
    }
}

#[test]
fn device_net_on_burn_cpu_equals_the_host_network() {
    compare_on("cpu", 1e-5, 0.999);
}

#[test]
fn device_net_on_wgpu_equals_the_host_network() {
    let name = "device_net::device_net_on_wgpu_equals_the_host_network";
    match wgpu_adapters() {
        Ok(adapters) => {
            eprintln!("{name}: adapters {adapters:?}");
            compare_on("wgpu", 1e-4, 0.999);
        }
        Err(e) if std::env::var_os("P2NET_REQUIRE_GPU").is_some() => {
            panic!("P2NET_REQUIRE_GPU is set, but: {e}")
        }
        Err(e) => p2net_testkit::skip(p2net_testkit::Group::Gpu, name, &e.to_string()),
    }
}

/// A reduced precision stays on the CPU's kernels: offloading it is refused
/// with the reason; so is a network of other widths.
#[test]
fn offload_refuses_reduced_precision_and_other_widths() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let fp32 = net(&[71, 32, 20], &mut rng);
    let bf16 = InferenceNet::new(
        fp32.clone(),
        1,
        None,
        &p2net_models::InferenceOptions {
            precision: p2net_models::Precision::Bf16,
            ..Default::default()
        },
    )
    .unwrap();
    let on_cpu = |net: &FoldedNet| -> Arc<dyn OffloadedNet> {
        Arc::new(DeviceNet::new(net, "cpu").unwrap())
    };
    let e = bf16.with_offload(on_cpu(&fp32)).unwrap_err().to_string();
    assert!(e.contains("bf16") && e.contains("fp32"), "{e}");
    let other = net(&[71, 32, 19], &mut rng);
    let e = InferenceNet::from_fp32(fp32, 1)
        .with_offload(on_cpu(&other))
        .unwrap_err()
        .to_string();
    assert!(e.contains("19 outputs") && e.contains("20"), "{e}");
}
