//! P²Net inference per precision on a 104k-point frame (the size of a
//! simulated 64 x 2048 scan): fp32 (the reference, measured in the same
//! run), bf16 and int8, each on AMX where the CPU has it.
//! `cargo bench -p p2net-models --bench precision`.

use std::time::{Duration, Instant};

use burn::tensor::Device;
use criterion::{Criterion, criterion_group, criterion_main};
use p2net_models::{ActivationRanges, Kernel, NetConfig, P2Net, QuantNet, Reduced};
use p2net_temporal::bench::process_cpu_ns;

/// One network's forward pass over the bench rows.
type Forward = Box<dyn Fn() -> Vec<f32>>;

const N: usize = 104_000;

fn bench(c: &mut Criterion) {
    let device = Device::flex();
    let config = NetConfig::paper(20, 2);
    let fp32 = P2Net::new(&config, &device, 0).unwrap().fold(&device);
    let cols = config.input_dim();
    let features: Vec<f32> = (0..N * cols)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
        .collect();
    let mut ranges = ActivationRanges::zeros(&fp32);
    ranges
        .observe(&fp32, &features[..8192 * cols], 8192)
        .unwrap();
    let gmac = config.macs_per_point() as f64 * N as f64 / 1e9;

    let mut nets: Vec<(String, Forward)> = Vec::new();
    {
        let (net, x) = (fp32.clone(), features.clone());
        nets.push((
            "fp32".into(),
            Box::new(move || net.predict_proba(&x, N, cols).unwrap()),
        ));
    }
    for p in [Reduced::Bf16, Reduced::Int8] {
        let kernel = Kernel::best(p);
        if kernel != Kernel::Amx {
            eprintln!("{}: no AMX on this CPU, not benched", p.name());
            continue;
        }
        let net = match p {
            Reduced::Bf16 => QuantNet::bf16(&fp32, kernel),
            Reduced::Int8 => QuantNet::int8(&fp32, &ranges, kernel).unwrap(),
        };
        let x = features.clone();
        nets.push((
            format!("{}_amx", p.name()),
            Box::new(move || net.predict_proba(&x, N, cols).unwrap()),
        ));
    }

    // Plain timings first (median of 5), with the ratio to fp32 of the same
    // run: the machine is shared, so only same-run ratios compare.
    let mut reference = None;
    for (name, run) in &nets {
        let _ = run();
        let cpu0 = process_cpu_ns().unwrap_or(0);
        let mut t: Vec<f64> = (0..5)
            .map(|_| {
                let s = Instant::now();
                let _ = run();
                s.elapsed().as_secs_f64()
            })
            .collect();
        // CPU time of all threads: on a loaded machine wall time counts the
        // waits for a core, CPU time does not.
        let cpu = (process_cpu_ns().unwrap_or(0) - cpu0) as f64 / 5e9;
        t.sort_by(f64::total_cmp);
        let s = t[2];
        let r = *reference.get_or_insert(s);
        eprintln!(
            "{name}: {:.1} ms per 104k-point frame (median of 5), {:.0} GMAC/s, {:.2}x fp32; \
             {:.1} ms CPU time per frame",
            1e3 * s,
            gmac / s,
            r / s,
            1e3 * cpu
        );
    }

    let mut group = c.benchmark_group("p2net_precision");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(5));
    for (name, run) in &nets {
        group.bench_function(format!("infer_104k_{name}"), |b| b.iter(run));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
