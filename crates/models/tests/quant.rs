//! The reduced-precision forms of P²Net against the float32 network: the
//! AMX and portable kernels (close: both round the same values, they add
//! float32 sums in other orders), int8 / bf16 logits within stated
//! tolerances of float32, and the row selection of the skip path.

use burn::tensor::Device;
use p2net_models::{
    ActivationRanges, FoldedNet, Head, Kernel, NetConfig, P2Net, QuantNet, Reduced, bf16_to_f32,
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
        neighbours: 1,
        spatial: 0,
        head: Head::Direct,
    };
    P2Net::new(&config, &device, seed).unwrap().fold(&config)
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
    // Subnormals flush to signed zero, as vcvtneps2bf16 does.
    assert_eq!(f32_to_bf16(f32::from_bits(1)), 0);
    assert_eq!(f32_to_bf16(-f32::MIN_POSITIVE / 2.0), 0x8000);
    assert_eq!(
        bf16_to_f32(f32_to_bf16(f32::MIN_POSITIVE)),
        f32::MIN_POSITIVE
    );
    for v in [0.1f32, 3.7, -1e-3, 1234.5] {
        let r = bf16_to_f32(f32_to_bf16(v));
        assert!((r - v).abs() <= v.abs() / 256.0, "{v} -> {r}");
    }
}

/// Whether AMX runs `precision` here: false after reporting the skip, a
/// failure in CI where the CPU has the AMX tier but the kernel is refused
/// (`P2NET_NO_AMX`, or the tier without this precision).
fn amx_or_skip(precision: Reduced, test: &str) -> bool {
    if p2net_testkit::tier_or_skip(p2net_cpu::CpuTier::Amx, test).is_none() {
        return false;
    }
    if Kernel::amx_available(precision) {
        return true;
    }
    let why = format!(
        "the CPU has the amx tier, but AMX {precision:?} is not available (P2NET_NO_AMX set?)"
    );
    p2net_testkit::must_have(p2net_testkit::Group::CpuTier, test, &why);
    false
}

#[test]
fn int8_amx_matches_portable() {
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
    if !amx_or_skip(Reduced::Int8, "quant::int8 AMX against portable") {
        return;
    }
    let fast = portable
        .clone()
        .with_kernel(Kernel::Amx)
        .unwrap()
        .predict_logits(&x, n, cols)
        .unwrap();
    assert_eq!(fast.len(), n * q);
    // The int8 layers are exact and share one epilogue; only the bf16 first
    // layer's float32 sums can round a first activation to the next u8.
    let (err, same) = compare(&fast, &slow, q);
    let exact = fast
        .iter()
        .zip(&slow)
        .filter(|(a, b)| a.to_bits() == b.to_bits())
        .count() as f64
        / fast.len() as f64;
    println!("int8 AMX vs portable: max error {err:.2e}, argmax agreement {same}, exact {exact}");
    assert!(err < 1e-2, "{err}");
    assert!(same > 0.995, "{same}");
    assert!(exact > 0.9, "{exact}");
}

/// The skip path runs only the kept rows, read in place: their
/// probabilities must be those of the same rows run as a packed matrix.
#[test]
fn selected_rows_equal_packed_rows() {
    let (q, k) = (20, 2);
    let seed = 13;
    println!("seed {seed}");
    let fp32 = net(q, k, &NetConfig::PAPER_HIDDEN, seed);
    let n = 700;
    let cols = fp32.input_dim();
    let x = features(n, q, k, seed);
    let mut ranges = ActivationRanges::zeros(&fp32);
    ranges.observe(&fp32, &x, n).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rows: Vec<u32> = (0..n as u32)
        .filter(|_| rng.random::<f32>() < 0.6)
        .collect();
    let packed: Vec<f32> = rows
        .iter()
        .flat_map(|&r| x[r as usize * cols..(r as usize + 1) * cols].to_vec())
        .collect();
    for kernel in [Kernel::Portable, Kernel::best(Reduced::Int8)] {
        for net in [
            QuantNet::int8(&fp32, &ranges, kernel).unwrap(),
            QuantNet::bf16(&fp32, kernel),
        ] {
            let whole = net.predict_proba(&packed, rows.len(), cols).unwrap();
            let picked = net.predict_proba_rows(&x, n, cols, &rows).unwrap();
            assert_eq!(whole.len(), rows.len() * q);
            assert!(
                whole
                    .iter()
                    .zip(&picked)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{kernel:?} {:?}",
                net.precision()
            );
        }
    }
    let net = QuantNet::bf16(&fp32, Kernel::Portable);
    let err = net
        .predict_proba_rows(&x, n, cols, &[3, n as u32])
        .unwrap_err();
    assert!(err.to_string().contains("row 700"), "{err}");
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
    if !amx_or_skip(Reduced::Bf16, "quant::bf16 AMX against portable") {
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
        // int8 alone: random networks' logits are all near ties, which
        // the recheck would hand to bf16.
        let int8 = QuantNet::int8(&fp32, &ranges, Kernel::best(Reduced::Int8))
            .unwrap()
            .without_recheck();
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

/// The skip rule against a direct reading of the feature row: it skips
/// exactly the points whose own argmax and every neighbour's (over classes
/// 1..q) agree, with every such maximum >= the confidence and every
/// neighbour within the distance; never one whose argmaxes disagree.
#[test]
fn skip_rule_matches_brute_force_and_never_skips_disagreement() {
    use p2net_models::{SkipRule, agreement};
    let (q, k) = (6, 3);
    let cols = k * (q + 5) + q + 1;
    let seed = 21;
    println!("seed {seed}");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rule = SkipRule {
        min_confidence: 0.6,
        max_dist: 0.3,
    };
    let (mut skipped, mut disagreeing) = (0, 0);
    for _ in 0..5000 {
        // Rows where agreement is common: one class made likely everywhere.
        let favourite = rng.random_range(1..q);
        let mut row = vec![0.0f32; cols];
        let mut maxima = Vec::new();
        let mut classes = Vec::new();
        let mut far = 0.0f32;
        let blocks: Vec<usize> = (0..k)
            .map(|j| j * (q + 5) + 5)
            .chain([k * (q + 5) + 1])
            .collect();
        for (b, &at) in blocks.iter().enumerate() {
            // Mostly the row's favourite class, sometimes another one.
            let top = if rng.random_bool(0.8) {
                favourite
            } else {
                rng.random_range(0..q)
            };
            let p: Vec<f32> = (0..q)
                .map(|c| rng.random::<f32>() + if c == top { 6.0 } else { 0.0 })
                .collect();
            let s: f32 = p.iter().sum();
            for c in 0..q {
                row[at + c] = p[c] / s;
            }
            // Brute force: argmax over 1..q by a scan from the top.
            let mut best = q - 1;
            for c in (1..q).rev() {
                if row[at + c] >= row[at + best] {
                    best = c;
                }
            }
            classes.push(best);
            maxima.push(row[at + best]);
            if b < k {
                row[at - 1] = rng.random_range(0.0..0.5);
                far = far.max(row[at - 1]);
            }
        }
        let agree = classes.iter().all(|&c| c == classes[0]);
        let expected =
            agree && maxima.iter().all(|&m| m >= rule.min_confidence) && far <= rule.max_dist;
        let got = rule.skips(agreement(&row, q, k));
        assert_eq!(got, expected, "row {row:?}");
        if !agree {
            disagreeing += 1;
            assert!(!got);
        }
        skipped += got as usize;
    }
    println!("skipped {skipped} of 5000 rows, {disagreeing} rows disagreed");
    assert!(skipped > 100 && disagreeing > 100, "the cases must occur");
    // The mask over a matrix is the row rule.
    let x = features(300, q, k, seed);
    let mask = rule.mask(&x, cols, q, k);
    for (i, m) in mask.iter().enumerate() {
        assert_eq!(
            *m,
            rule.skips(agreement(&x[i * cols..(i + 1) * cols], q, k))
        );
    }
}

/// InferenceNet with a skip rule: skipped rows carry the point's own scores
/// c_t, the others exactly the network's output on them.
#[test]
fn skipped_rows_keep_their_scores_and_the_rest_equal_the_network() {
    use p2net_models::{
        Calibration, InferenceNet, InferenceOptions, Precision, SkipChoice, SkipMode, SkipRule,
        agreement,
    };
    let (q, k) = (20, 2);
    let seed = 31;
    println!("seed {seed}");
    let fp32 = net(q, k, &[32, 64], seed);
    let cols = fp32.input_dim();
    let n = 700;
    let mut x = features(n, q, k, seed);
    // Every other row: the neighbours' scores equal the point's own, so
    // that the rule has rows to skip.
    let own = k * (q + 5) + 1;
    for i in (0..n).step_by(2) {
        let row = &mut x[i * cols..(i + 1) * cols];
        let mine: Vec<f32> = row[own..own + q].to_vec();
        for j in 0..k {
            row[j * (q + 5) + 5..j * (q + 5) + 5 + q].copy_from_slice(&mine);
        }
    }
    let rule = SkipRule {
        min_confidence: 0.2,
        max_dist: 0.6,
    };
    let mut ranges = ActivationRanges::zeros(&fp32);
    ranges.observe(&fp32, &x, n).unwrap();
    let cal = Calibration {
        p2net_version: "test".into(),
        weights: "best.safetensors".into(),
        weights_checksum: "0".into(),
        sequences: vec![],
        frames: 0,
        points: 0,
        ranges,
        int8_agreement: None,
        int8_activation_max: Some(p2net_models::ACTIVATION_MAX),
        skip: SkipChoice {
            rule: Some(rule),
            full_miou: 0.5,
            tolerance: 0.001,
            min_agreement: 0.99,
            trials: vec![],
        },
    };
    // A calibration from before 7-bit activations still runs, and says
    // that its agreements are stale; a current one does not.
    let stale = |cal: &Calibration| {
        let opts = InferenceOptions {
            precision: Precision::Int8,
            skip: SkipMode::Off,
        };
        let inet = InferenceNet::new(fp32.clone(), k, Some(cal), &opts).unwrap();
        inet.notes().iter().any(|n| n.contains("8-bit activations"))
    };
    let old = Calibration {
        int8_activation_max: None,
        ..cal.clone()
    };
    assert!(stale(&old) && !stale(&cal));
    for precision in [Precision::Fp32, Precision::Bf16, Precision::Int8] {
        let opts = InferenceOptions {
            precision,
            skip: SkipMode::Auto,
        };
        let inet = InferenceNet::new(fp32.clone(), k, Some(&cal), &opts).unwrap();
        let plain = InferenceNet::new(
            fp32.clone(),
            k,
            Some(&cal),
            &InferenceOptions {
                precision,
                skip: SkipMode::Off,
            },
        )
        .unwrap();
        let r = inet.refine(&x, n, cols).unwrap();
        let all = plain.refine(&x, n, cols).unwrap();
        assert_eq!(all.skipped, 0);
        let mut skipped = 0;
        for i in 0..n {
            let row = &x[i * cols..(i + 1) * cols];
            let got = &r.probs[i * q..(i + 1) * q];
            if rule.skips(agreement(row, q, k)) {
                skipped += 1;
                assert_eq!(got, &row[own..own + q]);
            } else {
                // Rows go through the network in other blocks, which must
                // not change a row's result.
                assert_eq!(got, &all.probs[i * q..(i + 1) * q], "row {i}");
            }
        }
        assert_eq!(r.skipped, skipped);
        println!("{}: skipped {skipped} of {n}", inet.precision_name());
        assert!(skipped > 20 && skipped < n - 20, "{skipped}");
    }
    // int8 without calibration is refused; auto falls back.
    let err = InferenceNet::new(
        fp32.clone(),
        k,
        None,
        &InferenceOptions {
            precision: Precision::Int8,
            skip: SkipMode::Off,
        },
    )
    .unwrap_err();
    assert!(err.to_string().contains("p2net calibrate"), "{err}");
    let auto = InferenceNet::new(
        fp32,
        k,
        None,
        &InferenceOptions {
            precision: Precision::Auto,
            skip: SkipMode::Auto,
        },
    )
    .unwrap();
    assert!(!auto.precision_name().starts_with("int8"));
    assert!(auto.skip_rule().is_none());
    println!("auto without calibration: {}", auto.precision_name());
}

/// The two largest of a logit row, largest first.
fn top_two(row: &[f32]) -> (f32, f32) {
    let mut v = row.to_vec();
    v.sort_by(|a, b| b.total_cmp(a));
    (v[0], v[1])
}

/// int8 runs again in bf16 (AMX) or float32 (elsewhere) exactly the rows
/// whose two largest int8 logits lie within RECHECK_MARGIN: those rows get
/// the recheck network's logits bit for bit, the others keep int8's, and
/// the count says how many.
#[test]
fn near_ties_are_rerun_in_bf16_and_only_they() {
    let (q, k) = (20, 2);
    let seed = 17;
    println!("seed {seed}");
    // The last layer's weights scaled up and its bias zeroed: a random
    // network's logits differ by a few thousandths, mostly through the
    // bias, so every row would be a near tie (139 of 900 are with this).
    let fp32 = {
        let small = net(q, k, &NetConfig::PAPER_HIDDEN, seed);
        let mut layers = small.layers().to_vec();
        let last = layers.last_mut().unwrap();
        last.weight.iter_mut().for_each(|w| *w *= 100.0);
        last.bias.fill(0.0);
        FoldedNet::new(layers)
    };
    let n = 900;
    let cols = fp32.input_dim();
    let x = features(n, q, k, seed);
    let mut ranges = ActivationRanges::zeros(&fp32);
    ranges.observe(&fp32, &x, n).unwrap();
    for kernel in [Kernel::Portable, Kernel::best(Reduced::Int8)] {
        let checked = QuantNet::int8(&fp32, &ranges, kernel).unwrap();
        let plain = checked.clone().without_recheck();
        let twin = checked.recheck_net().expect("int8 has a recheck");
        let want_twin = if kernel == Kernel::Amx {
            "bf16"
        } else {
            "fp32"
        };
        assert_eq!(checked.recheck_precision(), Some(want_twin), "{kernel:?}");
        let int8 = plain.predict_logits(&x, n, cols).unwrap();
        let again = twin.predict_logits(&x, n, cols).unwrap();
        let got = checked.predict_logits(&x, n, cols).unwrap();
        let mut close = 0;
        for i in 0..n {
            let (a, b) = top_two(&int8[i * q..(i + 1) * q]);
            let want = if a - b < QuantNet::RECHECK_MARGIN {
                close += 1;
                &again[i * q..(i + 1) * q]
            } else {
                &int8[i * q..(i + 1) * q]
            };
            let row = &got[i * q..(i + 1) * q];
            assert!(
                row.iter()
                    .zip(want)
                    .all(|(u, v)| u.to_bits() == v.to_bits()),
                "{kernel:?} row {i}: margin {}",
                a - b
            );
        }
        assert!(close > 20 && close < n, "{close} near ties of {n}");
        let rows: Vec<u32> = (0..n as u32).rev().step_by(3).collect();
        let (probs, counted) = checked
            .predict_proba_counted(&x, n, cols, Some(&rows))
            .unwrap();
        let expected = rows
            .iter()
            .filter(|&&r| {
                let (a, b) = top_two(&int8[r as usize * q..(r as usize + 1) * q]);
                a - b < QuantNet::RECHECK_MARGIN
            })
            .count();
        assert_eq!(counted, expected, "{kernel:?}");
        assert_eq!(probs.len(), rows.len() * q);
        println!("{kernel:?}: {close} of {n} rows rerun in {want_twin}");
    }
}

/// int8 with every layer named for bf16 is the bf16 network bit for bit
/// (the layer boundaries pass unscaled bf16 activations), and a layer the
/// network does not have is refused.
#[test]
fn int8_with_every_layer_in_bf16_is_bf16() {
    let (q, k) = (20, 2);
    let seed = 19;
    println!("seed {seed}");
    let fp32 = net(q, k, &[64, 96, 32], seed);
    let n = 300;
    let cols = fp32.input_dim();
    let x = features(n, q, k, seed);
    let mut ranges = ActivationRanges::zeros(&fp32);
    ranges.observe(&fp32, &x, n).unwrap();
    for kernel in [Kernel::Portable, Kernel::best(Reduced::Int8)] {
        let all = QuantNet::int8_except(&fp32, &ranges, &[1, 2, 3], kernel)
            .unwrap()
            .without_recheck();
        let a = all.predict_logits(&x, n, cols).unwrap();
        let b = QuantNet::bf16(&fp32, kernel)
            .predict_logits(&x, n, cols)
            .unwrap();
        assert!(
            a.iter().zip(&b).all(|(u, v)| u.to_bits() == v.to_bits()),
            "{kernel:?}"
        );
        // One bf16 layer between int8 ones stays close to float32.
        let mixed = QuantNet::int8_except(&fp32, &ranges, &[2], kernel)
            .unwrap()
            .without_recheck()
            .predict_logits(&x, n, cols)
            .unwrap();
        let reference = fp32.predict_logits(&x, n, cols).unwrap();
        let (err, same) = compare(&mixed, &reference, q);
        println!("{kernel:?}: int8 with bf16 layer 2 vs fp32: error {err:.3}, argmax {same}");
        assert!(err < 0.05 && same > 0.95, "{err} {same}");
    }
    let err = QuantNet::int8_except(&fp32, &ranges, &[4], Kernel::Portable).unwrap_err();
    assert!(err.to_string().contains("layer 4"), "{err}");
}
