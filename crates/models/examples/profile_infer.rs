//! P²Net inference on a 120k-point frame: the fused host path and the
//! burn-tensor path (best of several runs, so that other processes on a
//! shared machine disturb the numbers less), beside burn's matmul rate.
//! `cargo run --release -p p2net-models --example profile_infer [REPS]`.

use std::time::Instant;

use burn::tensor::Device;
use p2net_models::{NetConfig, P2Net, measure_matmul_gflops};

fn best_of(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(5);
    let device = Device::flex();
    let config = NetConfig::paper(20, 2);
    let net = P2Net::new(&config, &device, 0).unwrap().fold(&device);
    let n: usize = 120_000;
    let cols = config.input_dim();
    let gflop = 2.0 * config.macs_per_point() as f64 * n as f64 / 1e9;
    let feats: Vec<f32> = (0..n * cols)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let mm = measure_matmul_gflops(&device, 16384, 1024, 512, reps);
    println!("burn flex matmul [16384x1024]x[1024x512], best of {reps}: {mm:.1} GFLOP/s");
    let host = best_of(reps, || {
        net.predict_proba(&feats, n, cols).unwrap();
    });
    println!(
        "host path (gemm, fused bias+ReLU, {}-row blocks): {host:.3} s per 120k frame, {:.0} points/s, {:.1} GFLOP/s = {:.0}% of matmul",
        p2net_models::FoldedNet::HOST_BLOCK_ROWS,
        n as f64 / host,
        gflop / host,
        100.0 * gflop / host / mm
    );
    let burn_net = net.clone().with_host_path(false);
    let burn = best_of(reps.min(3), || {
        burn_net.predict_proba(&feats, n, cols).unwrap();
    });
    println!(
        "burn-tensor path (batch {}): {burn:.3} s per 120k frame, {:.1} GFLOP/s",
        burn_net.batch_rows(),
        gflop / burn
    );

    // Training: steps of `points` points (forward + backward + Adam), the
    // paper's network; ~3x the forward multiply-adds per point.
    let points = 75_000;
    struct Src(usize, usize);
    impl p2net_models::TrainSource<p2net_models::TrainFrame> for Src {
        fn num_frames(&self) -> usize {
            self.0
        }
        fn load(
            &self,
            index: usize,
            _s: &p2net_models::PointSampler,
        ) -> Result<p2net_models::TrainFrame, p2net_models::SourceError> {
            let n = self.1;
            let cols = 71;
            Ok(p2net_models::TrainFrame {
                n,
                cols,
                features: (0..n * cols)
                    .map(|i| (((i + index) * 7919) % 1000) as f32 / 500.0 - 1.0)
                    .collect(),
                labels: (0..n).map(|i| (i % 20) as u32).collect(),
            })
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let steps = 3;
    let config = p2net_models::RunConfig {
        p2net_version: p2net_models::P2NET_VERSION.into(),
        net: config.clone(),
        train: p2net_models::TrainSettings {
            epochs: 1,
            points,
            ..Default::default()
        },
        label_config_fingerprint: "bench".into(),
        train_sequences: vec![],
        val_sequences: vec![],
        extra: serde_json::Value::Null,
    };
    let mut times = Vec::new();
    let mut last = Instant::now();
    p2net_models::train(
        dir.path(),
        &config,
        false,
        &device,
        &Src(steps + 1, points),
        &mut |_, _| Ok(0.0),
        &mut |ev| {
            if let p2net_models::TrainEvent::Step { .. } = ev {
                times.push(last.elapsed().as_secs_f64());
            }
            last = Instant::now();
        },
    )
    .unwrap();
    let step = times[1..].iter().cloned().fold(f64::INFINITY, f64::min);
    let train_gflop = 3.0 * 2.0 * config.net.macs_per_point() as f64 * points as f64 / 1e9;
    println!(
        "training step of {points} points (best of {steps}): {step:.3} s, {:.0} points/s, ~{:.1} GFLOP/s = {:.0}% of matmul",
        points as f64 / step,
        train_gflop / step,
        100.0 * train_gflop / step / mm
    );
}
