//! P²Net inference on a 120k-point frame (the paper's network, q = 20,
//! K = 2, folded, fp32), beside the machine's burn matmul rate measured in
//! the same run; the fused host path (p2net-infer's) and, as the reference,
//! burn's own forward of the unfolded network on the same CPU.
//! `cargo bench -p p2net-models --bench inference`.

use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::Device;
use criterion::{Criterion, criterion_group, criterion_main};
use p2net_models::{NetConfig, P2Net, measure_matmul_gflops};

const N: usize = 120_000;

/// One timed way of running the network on the frame.
type Run<'a> = Box<dyn Fn() + 'a>;

fn bench(c: &mut Criterion) {
    let device = Device::flex();
    let config = NetConfig::paper(20, 2);
    let net_module = P2Net::new(&config, &device, 0).unwrap();
    let net = net_module.fold(&config);
    let cols = config.input_dim();
    let features: Vec<f32> = (0..N * cols)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let gflop = 2.0 * config.macs_per_point() as f64 * N as f64 / 1e9;

    let mm = measure_matmul_gflops(&device, 16384, 1024, 512, 5);
    eprintln!("burn flex matmul [16384x1024]x[1024x512]: {mm:.1} GFLOP/s");

    let mut group = c.benchmark_group("p2net");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(15));
    let unfolded = net_module.valid();
    let x = burn::tensor::Tensor::<2>::from_data(
        burn::tensor::TensorData::new(features.clone(), [N, cols]),
        &device,
    );
    let runs: [(&str, Run); 2] = [
        (
            "host_path",
            Box::new(|| {
                net.predict_proba(&features, N, cols).unwrap();
            }),
        ),
        (
            "burn_unfolded",
            Box::new(|| {
                let _ =
                    burn::tensor::activation::softmax(unfolded.forward(x.clone()), 1).into_data();
            }),
        ),
    ];
    for (name, run) in &runs {
        group.bench_function(format!("infer_120k_{name}"), |b| b.iter(run));
        let t = Instant::now();
        let reps = 3;
        for _ in 0..reps {
            run();
        }
        let s = t.elapsed().as_secs_f64() / reps as f64;
        eprintln!(
            "{name}: {s:.3} s per 120k frame, {:.0} points/s, {:.1} GFLOP/s ({:.0}% of matmul {mm:.1})",
            N as f64 / s,
            gflop / s,
            100.0 * gflop / s / mm
        );
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
