//! P²Net inference per precision and kernel tier on a 116k-point frame
//! (the size of a simulated 64 x 2048 scan), on the paper-width network
//! (71-128-1024-512-256-128-20) and on a small one (71-128-256-128-20):
//! fp32 (the reference, measured in the same run), int8 on every kernel
//! this CPU runs (AMX, AVX-512 VNNI, AVX-VNNI, AVX2; the portable scalar reference on
//! the small network only, with `P2NET_BENCH_SCALAR=1`: it takes ~26 s a
//! frame), with and without the near-tie recheck, and bf16 on AMX.
//! `cargo bench -p p2net-models --bench precision`.

use std::time::{Duration, Instant};

use burn::tensor::Device;
use criterion::{Criterion, criterion_group, criterion_main};
use p2net_models::{ActivationRanges, Kernel, NetConfig, P2Net, QuantNet, Reduced};
use p2net_temporal::bench::process_cpu_ns;

/// One network's forward pass over the bench rows.
type Forward = Box<dyn Fn() -> Vec<f32>>;

const N: usize = 116_358;

fn nets(name: &str, hidden: Option<Vec<usize>>) -> Vec<(String, Forward, u64)> {
    let device = Device::flex();
    let mut config = NetConfig::paper(20, 2);
    if let Some(h) = hidden {
        config.hidden = h;
    }
    let fp32 = P2Net::new(&config, &device, 0).unwrap().fold(&config);
    let cols = config.input_dim();
    let features: Vec<f32> = (0..N * cols)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
        .collect();
    let mut ranges = ActivationRanges::zeros(&fp32);
    ranges
        .observe(&fp32, &features[..8192 * cols], 8192)
        .unwrap();
    let mut out: Vec<(String, Forward, u64)> = Vec::new();
    let macs = config.macs_per_point();
    {
        let (net, x) = (fp32.clone(), features.clone());
        out.push((
            format!("{name}_fp32"),
            Box::new(move || net.predict_proba(&x, N, cols).unwrap()),
            macs,
        ));
    }
    // Not rten-gemm (the neon tier's kernel): on x86 its float layers and
    // epilogues would run the portable code, which says nothing of its
    // speed; its GEMM against these kernels is in docs/realtime.md.
    let mut kernels = vec![
        Kernel::Amx,
        Kernel::Avx512Vnni,
        Kernel::AvxVnni,
        Kernel::Avx2,
    ];
    if name == "small" && std::env::var_os("P2NET_BENCH_SCALAR").is_some() {
        kernels.push(Kernel::Portable);
    }
    for kernel in kernels {
        if !kernel.available(Reduced::Int8) {
            eprintln!(
                "{name}: int8 on {}: not on this CPU, not benched",
                kernel.name()
            );
            continue;
        }
        let net = QuantNet::int8(&fp32, &ranges, kernel).unwrap();
        // A random network's logits are close: most rows are near ties, so
        // int8 is timed without the recheck too (on trained networks it
        // reruns a few % of the rows).
        let (_, rerun) = net.predict_proba_counted(&features, N, cols, None).unwrap();
        eprintln!(
            "{name}: int8 on {}: the recheck reruns {rerun} of {N} rows",
            kernel.name()
        );
        let plain = net.clone().without_recheck();
        let x = features.clone();
        let tag = kernel.name().replace([' ', '-'], "");
        out.push((
            format!("{name}_int8_{tag}_norecheck"),
            Box::new(move || plain.predict_proba(&x, N, cols).unwrap()),
            macs,
        ));
        let x = features.clone();
        out.push((
            format!("{name}_int8_{tag}"),
            Box::new(move || net.predict_proba(&x, N, cols).unwrap()),
            macs,
        ));
    }
    if Kernel::Amx.available(Reduced::Bf16) {
        let net = QuantNet::bf16(&fp32, Kernel::Amx);
        let x = features.clone();
        out.push((
            format!("{name}_bf16_AMX"),
            Box::new(move || net.predict_proba(&x, N, cols).unwrap()),
            macs,
        ));
    }
    out
}

fn bench(c: &mut Criterion) {
    eprintln!("{}", p2net_cpu::describe());
    let mut all = Vec::new();
    for (name, hidden) in [("paper", None), ("small", Some(vec![128, 256, 128]))] {
        let nets = nets(name, hidden);
        // Plain timings first (median of 5, 3 for the scalar kernel), with
        // the ratio to fp32 of the same run: the machine is shared, so only
        // same-run ratios compare.
        let mut reference = None;
        for (label, run, macs) in &nets {
            let reps = if label.ends_with("portable") { 3 } else { 5 };
            let _ = run();
            let cpu0 = process_cpu_ns().unwrap_or(0);
            let mut t: Vec<f64> = (0..reps)
                .map(|_| {
                    let s = Instant::now();
                    let _ = run();
                    s.elapsed().as_secs_f64()
                })
                .collect();
            // CPU time of all threads: on a loaded machine wall time counts
            // the waits for a core, CPU time does not.
            let cpu = (process_cpu_ns().unwrap_or(0) - cpu0) as f64 / (reps as f64 * 1e9);
            t.sort_by(f64::total_cmp);
            let s = t[reps / 2];
            let r = *reference.get_or_insert(s);
            eprintln!(
                "{label}: {:.1} ms per 116k-point frame (median of {reps}), {:.0} GMAC/s, \
                 {:.2}x fp32; {:.1} ms CPU time per frame",
                1e3 * s,
                *macs as f64 * N as f64 / 1e9 / s,
                r / s,
                1e3 * cpu
            );
        }
        all.extend(
            nets.into_iter()
                .filter(|(l, _, _)| !l.ends_with("portable")),
        );
    }

    let mut group = c.benchmark_group("p2net_precision");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(5));
    for (name, run, _) in &all {
        group.bench_function(format!("infer_116k_{name}"), |b| b.iter(run));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
