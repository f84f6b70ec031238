//! The reduced-precision forms of P²Net against the float32 network: the
//! AMX and portable kernels (the same bits for int8, close for bf16), and
//! int8 / bf16 logits within stated tolerances of float32.

use burn::tensor::Device;
use p2net_models::{
    ActivationRanges, FoldedNet, Kernel, NetConfig, P2Net, QuantNet, Reduced, bf16_to_f32,
    f32_to_bf16,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Feature rows shaped like P²Net's (offsets of a few cm to a metre,
/// remissions in 0..1, distances, probability rows that sum to 1).
fn features(n: usize, q: usize, k: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cols = k * (q + 5) + q + 1;
    let mut x = Vec::with_capacity(n * cols);
    let probs = |rng: &mut ChaCha8Rng, x: &mut Vec<f32>| {
        let hot = rng.random_range(0..q);
        let raw: Vec<f32> = (0..q)
            .map(|c| rng.random::<f32>() * if c == hot { 8.0 } else { 1.0 })
            .collect();
        let s: f32 = raw.iter().sum();
        x.extend(raw.iter().map(|v| v / s));
    };
    for _ in 0..n {
        for _ in 0..k {
            let d: [f32; 3] = std::array::from_fn(|_| rng.random_range(-0.5f32..0.5));
            x.extend(d);
            x.push(rng.random());
            x.push((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
            probs(&mut rng, &mut x);
        }
        x.push(rng.random());
        probs(&mut rng, &mut x);
    }
    x
}

fn net(q: usize, k: usize, hidden: &[usize], seed: u64) -> FoldedNet {
    let device = Device::flex();
    let config = NetConfig {
        q,
        k,
        hidden: hidden.to_vec(),
    };
    P2Net::new(&config, &device, seed).unwrap().fold(&device)
}

fn argmax(row: &[f32]) -> usize {
    (0..row.len()).fold(0, |b, i| if row[i] > row[b] { i } else { b })
}

/// Largest |a - b| over the largest |b|, and the fraction of rows whose
/// argmax agrees.
fn compare(a: &[f32], b: &[f32], q: usize) -> (f32, f64) {
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let err = a
        .iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    let rows = a.len() / q;
    let same = a
        .chunks_exact(q)
        .zip(b.chunks_exact(q))
        .filter(|(x, y)| argmax(x) == argmax(y))
        .count();
    (err / scale, same as f64 / rows as f64)
}

#[test]
fn bf16_rounding_is_nearest_even() {
    // 1 + 2^-8 is halfway between two bf16 values: ties go to the even one.
    assert_eq!(f32_to_bf16(1.0 + 1.0 / 256.0), f32_to_bf16(1.0));
    assert_eq!(f32_to_bf16(1.0 + 3.0 / 256.0), 0x3f82);
    assert_eq!(bf16_to_f32(f32_to_bf16(-2.5)), -2.5);
    assert!(bf16_to_f32(f32_to_bf16(f32::NAN)).is_nan());
    for v in [0.1f32, 3.7, -1e-3, 1234.5] {
        let r = bf16_to_f32(f32_to_bf16(v));
        assert!((r - v).abs() <= v.abs() / 256.0, "{v} -> {r}");
    }
}

#[test]
fn int8_amx_equals_portable_bit_for_bit() {
    let (q, k) = (20, 2);
    let seed = 11;
    println!("seed {seed}");
    let fp32 = net(q, k, &NetConfig::PAPER_HIDDEN, seed);
    // 1000 rows: 3 full blocks and a partial one, rows not a multiple of 32.
    let n = 1000;
    let x = features(n, q, k, seed);
    let mut ranges = ActivationRanges::zeros(&fp32);
    ranges.observe(&fp32, &x, n).unwrap();
    let portable = QuantNet::int8(&fp32, &ranges, Kernel::Portable).unwrap();
    let cols = fp32.input_dim();
    let slow = portable.predict_logits(&x, n, cols).unwrap();
    if !Kernel::amx_available(Reduced::Int8) {
        println!("no AMX int8 on this CPU: only the portable kernel is checked");
        return;
    }
    let fast = portable
        .clone()
        .with_kernel(Kernel::Amx)
        .unwrap()
        .predict_logits(&x, n, cols)
        .unwrap();
    assert_eq!(fast.len(), n * q);
    let differ = fast
        .iter()
        .zip(&slow)
        .filter(|(a, b)| a.to_bits() != b.to_bits())
        .count();
    assert_eq!(differ, 0, "{differ} of {} logits differ", fast.len());
}

#[test]
fn bf16_amx_matches_portable() {
    let (q, k) = (20, 2);
    let seed = 12;
    println!("seed {seed}");
    let fp32 = net(q, k, &NetConfig::PAPER_HIDDEN, seed);
    let n = 333;
    let x = features(n, q, k, seed);
    let cols = fp32.input_dim();
    let slow = QuantNet::bf16(&fp32, Kernel::Portable)
        .predict_logits(&x, n, cols)
        .unwrap();
    if !Kernel::amx_available(Reduced::Bf16) {
        println!("no AMX bf16 on this CPU: only the portable kernel is checked");
        return;
    }
    let fast = QuantNet::bf16(&fp32, Kernel::Amx)
        .predict_logits(&x, n, cols)
        .unwrap();
    // Both round every activation to bf16; they differ only in the order of
    // float32 sums, which can flip a rounding to bf16 (2^-8 relative).
    let (err, same) = compare(&fast, &slow, q);
    println!(
        "bf16 AMX vs portable: max error {err:.2e} of the largest logit, argmax agreement {same}"
    );
    assert!(err < 2e-2, "{err}");
    assert!(same > 0.99, "{same}");
}

#[test]
fn reduced_precision_logits_are_close_to_fp32() {
    let (q, k) = (20, 2);
    for (seed, hidden) in [
        (3u64, NetConfig::PAPER_HIDDEN.to_vec()),
        (4, vec![40, 70, 33]),
    ] {
        println!("seed {seed}, hidden {hidden:?}");
        let fp32 = net(q, k, &hidden, seed);
        let cols = fp32.input_dim();
        let calib = features(4000, q, k, seed + 100);
        let mut ranges = ActivationRanges::zeros(&fp32);
        ranges.observe(&fp32, &calib, 4000).unwrap();
        let n = 2000;
        let x = features(n, q, k, seed);
        let reference = fp32.predict_logits(&x, n, cols).unwrap();
        let int8 = QuantNet::int8(&fp32, &ranges, Kernel::best(Reduced::Int8)).unwrap();
        let bf16 = QuantNet::bf16(&fp32, Kernel::best(Reduced::Bf16));
        let (e8, s8) = compare(&int8.predict_logits(&x, n, cols).unwrap(), &reference, q);
        let (e16, s16) = compare(&bf16.predict_logits(&x, n, cols).unwrap(), &reference, q);
        println!("int8: max error {e8:.3e}, argmax agreement {s8:.4}");
        println!("bf16: max error {e16:.3e}, argmax agreement {s16:.4}");
        // Stated tolerances (of the largest |logit|): int8 5 %, bf16 2 %.
        assert!(e8 < 0.05, "int8 error {e8}");
        assert!(e16 < 0.02, "bf16 error {e16}");
        assert!(s8 > 0.95 && s16 > 0.97, "agreement int8 {s8}, bf16 {s16}");
    }
}

#[test]
fn ranges_of_another_shape_are_refused() {
    let a = net(20, 2, &[32, 64], 1);
    let b = net(20, 2, &[32, 48], 1);
    let ranges = ActivationRanges::zeros(&a);
    let err = QuantNet::int8(&b, &ranges, Kernel::Portable).unwrap_err();
    assert!(err.to_string().contains("widths"), "{err}");
    let mut bad = ActivationRanges::zeros(&a);
    bad.max[0][3] = f32::NAN;
    assert!(QuantNet::int8(&a, &bad, Kernel::Portable).is_err());
}
