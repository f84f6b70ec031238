//! Every kernel tier this CPU has against the portable (scalar) reference:
//! int8 logits bit for bit (the first bf16 layer's sums added in the same
//! order, integer sums exact, the same epilogue), the float32 recheck's
//! rows bit for bit, and the labels of `P2NET_CPU=scalar` / `avx2` equal to
//! the native tier's (the tiers passed explicitly, not through the
//! environment). A tier this CPU lacks is reported on stderr as
//! `skipped: <test>: ...` (not captured by the test harness).
//! AMX adds its first layer's bf16 sums in another order: it is compared
//! within a tolerance in p2net-models' `tests/quant.rs`, not here.

use p2net_cpu::CpuTier;
use p2net_infer::{ActivationRanges, FoldedNet, Kernel, QuantNet, Reduced};
use p2net_testkit::tier_or_skip;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod support;
use support::{argmax, random_folded_net};

/// A random folded network of the given widths, drawn from `seed`.
fn net(widths: &[usize], seed: u64) -> FoldedNet {
    random_folded_net(widths, &mut ChaCha8Rng::seed_from_u64(seed))
}

fn features(n: usize, cols: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n * cols)
        .map(|i| match i % 5 {
            0 => 0.0,
            1 => rng.random_range(0.0..1.0),
            _ => rng.random_range(-2.0..2.0),
        })
        .collect()
}

/// The kernels of every tier up to `amx` except AMX itself (its bf16 first
/// layer rounds differently): (tier, kernel) for int8. The `neon` tier's
/// kernel, rten-gemm, runs on every CPU (its own dispatch; on x86 its x86
/// kernels), so it is tested here under the tier every CPU has.
fn int8_kernels() -> Vec<(CpuTier, Kernel)> {
    vec![
        (CpuTier::Avx2, Kernel::Avx2),
        (CpuTier::Avx2, Kernel::AvxVnni),
        (CpuTier::Avx512, Kernel::Avx512Vnni),
        (CpuTier::Scalar, Kernel::RtenGemm),
    ]
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// int8 logits (without the recheck), and probabilities with it, bit for
/// bit the portable kernel's on every x86 tier this CPU has and through
/// rten-gemm; the paper's
/// layer shapes, a deep network, the default network (171 -> 32 -> 20:
/// the x86 kernels stop at a width-32 layer's 32 columns, the portable one
/// runs its padding to 64) and odd widths; row counts that are no
/// multiple of a block.
#[test]
fn int8_every_tier_equals_scalar_bit_for_bit() {
    for (widths, n) in [
        (vec![71, 128, 256, 128, 20], 700usize),
        (vec![71, 128, 1024, 512, 256, 128, 20], 300),
        (vec![171, 32, 20], 500),
        (vec![66, 32, 36, 20], 400),
    ] {
        let fp32 = net(&widths, 3);
        let x = features(n, widths[0], 4);
        let mut ranges = ActivationRanges::zeros(&fp32);
        ranges.observe(&fp32, &x, n).unwrap();
        let scalar = QuantNet::int8(&fp32, &ranges, Kernel::Portable).unwrap();
        let want_logits = scalar
            .clone()
            .without_recheck()
            .predict_logits(&x, n, widths[0])
            .unwrap();
        let (want_probs, want_rechecked) = scalar
            .predict_proba_counted(&x, n, widths[0], None)
            .unwrap();
        assert_eq!(scalar.recheck_precision(), Some("fp32"));
        for (tier, kernel) in int8_kernels() {
            let name = format!(
                "quant_tiers::int8_every_tier_equals_scalar[{}]",
                kernel.name()
            );
            if tier_or_skip(tier, &name).is_none() {
                continue;
            }
            if !kernel.available(Reduced::Int8) {
                p2net_testkit::skip(
                    p2net_testkit::Group::CpuTier,
                    &name,
                    &format!("this CPU has no {}", kernel.name()),
                );
                continue;
            }
            let fast = scalar.clone().with_kernel(kernel).unwrap();
            let logits = fast
                .clone()
                .without_recheck()
                .predict_logits(&x, n, widths[0])
                .unwrap();
            assert_eq!(
                bits(&logits),
                bits(&want_logits),
                "{widths:?} {kernel:?}: logits"
            );
            let (probs, rechecked) = fast.predict_proba_counted(&x, n, widths[0], None).unwrap();
            assert_eq!(rechecked, want_rechecked, "{kernel:?}: rechecked rows");
            // The softmax of the x86 tiers uses the vectorised exp (within
            // 2 ulp); labels and recheck rows must match exactly.
            for (a, b) in probs.chunks(20).zip(want_probs.chunks(20)) {
                assert_eq!(argmax(a), argmax(b), "{kernel:?}");
                for (u, v) in a.iter().zip(b) {
                    assert!((u - v).abs() <= 1e-6, "{u} vs {v}");
                }
            }
        }
    }
}

/// The float32 recheck twin (and the bf16 network) on AVX2: the portable
/// kernel's bits; the paper's shapes and the default network's (a width-32
/// hidden layer, which the AVX2 kernel runs without its padding).
#[test]
fn float_layers_every_tier_equal_scalar_bit_for_bit() {
    let Some(_) = tier_or_skip(
        CpuTier::Avx2,
        "quant_tiers::float_layers_every_tier_equal_scalar",
    ) else {
        return;
    };
    for widths in [vec![71, 128, 256, 128, 20], vec![171, 32, 20]] {
        let cols = widths[0];
        let fp32 = net(&widths, 5);
        let n = 333;
        let x = features(n, cols, 6);
        let slow = QuantNet::bf16(&fp32, Kernel::Portable);
        let fast = slow.clone().with_kernel(Kernel::Avx2).unwrap();
        assert_eq!(
            bits(&fast.predict_logits(&x, n, cols).unwrap()),
            bits(&slow.predict_logits(&x, n, cols).unwrap()),
            "{widths:?}: bf16 network"
        );
        // The int8 nets with their float32 recheck twins: the same rows
        // rechecked, the same labels.
        let mut ranges = ActivationRanges::zeros(&fp32);
        ranges.observe(&fp32, &x, n).unwrap();
        let s8 = QuantNet::int8(&fp32, &ranges, Kernel::Portable).unwrap();
        let f8 = s8.clone().with_kernel(Kernel::Avx2).unwrap();
        let (a, ra) = s8.predict_proba_counted(&x, n, cols, None).unwrap();
        let (b, rb) = f8.predict_proba_counted(&x, n, cols, None).unwrap();
        assert_eq!(ra, rb, "{widths:?}");
        let la: Vec<usize> = a.chunks(20).map(argmax).collect();
        let lb: Vec<usize> = b.chunks(20).map(argmax).collect();
        assert_eq!(la, lb, "{widths:?}");
        // The recheck twins themselves, bit for bit.
        let (ts, tf) = (s8.recheck_net().unwrap(), f8.recheck_net().unwrap());
        assert_eq!(
            bits(&tf.predict_logits(&x, n, cols).unwrap()),
            bits(&ts.predict_logits(&x, n, cols).unwrap()),
            "{widths:?}: float32 recheck twin"
        );
        // With the float32 recheck, int8's labels are nearly float32's.
        let want = fp32.predict_logits(&x, n, cols).unwrap();
        let lw: Vec<usize> = want.chunks(20).map(argmax).collect();
        let agree = la.iter().zip(&lw).filter(|(p, q)| p == q).count();
        assert!(agree * 100 >= n * 98, "{widths:?}: {agree} of {n}");
    }
}

/// `P2NET_CPU=scalar` and `P2NET_CPU=avx2` give the native tier's int8
/// labels (the tiers' kernels passed explicitly, as the override would
/// pick them).
#[test]
fn scalar_and_avx2_overrides_give_the_native_labels() {
    let widths = [71, 128, 256, 128, 20];
    let fp32 = net(&widths, 9);
    let n = 1000;
    let x = features(n, 71, 10);
    let mut ranges = ActivationRanges::zeros(&fp32);
    ranges.observe(&fp32, &x, n).unwrap();
    let labels = |tier: CpuTier| -> Vec<usize> {
        let kernel = Kernel::for_tier(tier, Reduced::Int8);
        let q = QuantNet::int8(&fp32, &ranges, kernel).unwrap();
        q.predict_proba(&x, n, 71)
            .unwrap()
            .chunks(20)
            .map(argmax)
            .collect()
    };
    assert_eq!(
        Kernel::for_tier(CpuTier::Scalar, Reduced::Int8),
        Kernel::Portable
    );
    // aarch64: int8 through rten-gemm, bf16 (no kernel there) portable.
    assert_eq!(
        Kernel::for_tier(CpuTier::Neon, Reduced::Int8),
        Kernel::RtenGemm
    );
    assert_eq!(
        Kernel::for_tier(CpuTier::Neon, Reduced::Bf16),
        Kernel::Portable
    );

    let native = labels(p2net_cpu::native());
    eprintln!(
        "native tier {}: {}; the neon tier's int8 kernel: {}",
        p2net_cpu::native(),
        p2net_cpu::describe(),
        Kernel::RtenGemm.describe()
    );
    assert_eq!(labels(CpuTier::Scalar), native, "P2NET_CPU=scalar");
    // The neon tier's kernel (rten-gemm) runs on any CPU: here through its
    // x86 kernels, on aarch64 through its NEON ones.
    assert_eq!(labels(CpuTier::Neon), native, "the neon tier's int8 kernel");
    if tier_or_skip(
        CpuTier::Avx2,
        "quant_tiers::scalar_and_avx2_overrides[avx2]",
    )
    .is_some()
    {
        let avx2 = if Kernel::AvxVnni.available(Reduced::Int8) {
            Kernel::AvxVnni
        } else {
            Kernel::Avx2
        };
        assert_eq!(Kernel::for_tier(CpuTier::Avx2, Reduced::Int8), avx2);
        assert_eq!(labels(CpuTier::Avx2), native, "P2NET_CPU=avx2");
    }
    // A kernel the CPU lacks is refused, not run.
    for k in [
        Kernel::Amx,
        Kernel::Avx512Vnni,
        Kernel::Avx2,
        Kernel::RtenGemm,
    ] {
        let q = QuantNet::int8(&fp32, &ranges, Kernel::Portable).unwrap();
        assert_eq!(
            q.with_kernel(k).is_ok(),
            k.available(Reduced::Int8),
            "{k:?}"
        );
    }
}
