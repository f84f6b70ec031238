//! Row-wise softmax, the one of the project: of the networks' logits on
//! every CPU inference path (P²Net at every precision, the base
//! segmenters) and of score files that hold logits ([`crate::read_scores`]).
//!
//! The exponentials are most of its cost: glibc's `expf`, called once per
//! value, was about 5 % of the int8 network's time per frame (perf). The
//! reduced-precision path ([`softmax_rows_fast`]) computes them 16 at a
//! time with AVX-512 or 8 at a time with AVX2 and FMA, by the CPU tier
//! (`p2net_cpu`, `P2NET_CPU`), within 2 ulp of the exact value (tested
//! against float64 `exp` on every tier the CPU has); the fp32 reference and the segmenters keep
//! `f32::exp` ([`softmax_rows`]), so their probabilities stay bit for bit
//! those of earlier versions.

/// Below this, `exp` gives a subnormal float: flushed to 0 instead, since
/// subnormal arithmetic is slow on x86 and a trained network's confident
/// rows push many classes there (such probabilities are < 1.2e-38 anyway).
pub(crate) const EXP_FLUSH: f32 = -87.0;

/// Softmax of every `q`-value row of `data`, in place, with `f32::exp`.
pub fn softmax_rows(data: &mut [f32], q: usize) {
    softmax_with(data, q, exp_flushed_scalar);
}

/// [`softmax_rows`] with the vectorised exponential where the CPU has
/// AVX-512 (probabilities within a few ulp of [`softmax_rows`]').
pub fn softmax_rows_fast(data: &mut [f32], q: usize) {
    softmax_with(data, q, exp_flushed);
}

fn softmax_with(data: &mut [f32], q: usize, exp: fn(&mut [f32])) {
    if q == 0 {
        return;
    }
    for row in data.chunks_exact_mut(q) {
        let m = row.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        for v in row.iter_mut() {
            *v -= m;
        }
    }
    exp(data);
    for row in data.chunks_exact_mut(q) {
        let s: f32 = row.iter().sum();
        let inv = 1.0 / s;
        for v in row.iter_mut() {
            *v *= inv;
        }
    }
}

/// `exp(x)` of every value (all `<= 0` here), 0 below [`EXP_FLUSH`].
fn exp_flushed(data: &mut [f32]) {
    exp_flushed_on(data, p2net_cpu::selected_or_native());
}

/// [`exp_flushed`] on the kernel of `tier` (which this CPU must run).
fn exp_flushed_on(data: &mut [f32], tier: p2net_cpu::CpuTier) {
    use p2net_cpu::CpuTier;
    assert!(tier.supported(), "this CPU has no {tier} tier");
    #[cfg(target_arch = "x86_64")]
    match tier {
        // SAFETY: the tier is supported (asserted), which implies AVX-512 F.
        CpuTier::Avx512 | CpuTier::Amx => unsafe { exp_flushed_avx512(data) },
        // SAFETY: likewise AVX2 and FMA.
        CpuTier::Avx2 => unsafe { exp_flushed_avx2(data) },
        CpuTier::Scalar | CpuTier::Neon => exp_flushed_scalar(data),
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = CpuTier::Scalar;
        exp_flushed_scalar(data);
    }
}

fn exp_flushed_scalar(data: &mut [f32]) {
    for v in data.iter_mut() {
        *v = if *v < EXP_FLUSH { 0.0 } else { v.exp() };
    }
}

/// `x = n ln 2 + r` with `|r| <= ln 2 / 2`, `exp(r)` by its Taylor
/// polynomial of degree 7 (truncation below 5e-9 relative), times `2^n`
/// with `vscalefps`.
///
/// # Safety
/// The CPU must have AVX-512 F (the `avx512` tier, `p2net_cpu`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn exp_flushed_avx512(data: &mut [f32]) {
    use std::arch::x86_64::*;
    let mut chunks = data.chunks_exact_mut(16);
    for c in &mut chunks {
        // SAFETY: c is 16 floats.
        unsafe {
            let x = _mm512_loadu_ps(c.as_ptr());
            _mm512_storeu_ps(c.as_mut_ptr(), exp16(x));
        }
    }
    let tail = chunks.into_remainder();
    if !tail.is_empty() {
        let mask: __mmask16 = (1u32 << tail.len()).wrapping_sub(1) as u16;
        // SAFETY: masked lanes beyond the tail are neither read nor written.
        unsafe {
            let x = _mm512_maskz_loadu_ps(mask, tail.as_ptr());
            _mm512_mask_storeu_ps(tail.as_mut_ptr(), mask, exp16(x));
        }
    }
}

/// [`exp_flushed_avx512`] with AVX2 and FMA, 8 lanes at a time: the same
/// reduction and polynomial; `2^n` made by hand in the exponent bits
/// (`n >= -126` for every `x >= EXP_FLUSH`, so `2^n` is a normal float).
///
/// # Safety
/// The CPU must have AVX2 and FMA (the `avx2` tier, `p2net_cpu`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn exp_flushed_avx2(data: &mut [f32]) {
    use std::arch::x86_64::*;
    let mut chunks = data.chunks_exact_mut(8);
    for c in &mut chunks {
        // SAFETY: c is 8 floats.
        unsafe {
            let x = _mm256_loadu_ps(c.as_ptr());
            _mm256_storeu_ps(c.as_mut_ptr(), exp8(x));
        }
    }
    let tail = chunks.into_remainder();
    if !tail.is_empty() {
        let mut lanes = [0.0f32; 8];
        lanes[..tail.len()].copy_from_slice(tail);
        // SAFETY: lanes is 8 floats.
        unsafe {
            let x = _mm256_loadu_ps(lanes.as_ptr());
            _mm256_storeu_ps(lanes.as_mut_ptr(), exp8(x));
        }
        let n = tail.len();
        tail.copy_from_slice(&lanes[..n]);
    }
}

/// 8 lanes of [`exp_flushed_avx2`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn exp8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
        x,
        _mm256_set1_ps(EXP_LOG2E),
    ));
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(EXP_LN2_HI), x);
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(EXP_LN2_LO), r);
    let mut p = _mm256_set1_ps(EXP_TAYLOR[7]);
    for c in EXP_TAYLOR[..7].iter().rev() {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(*c));
    }
    // 2^n: (n + 127) in the exponent field. Lanes below EXP_FLUSH (where
    // n may be out of range) are zeroed below.
    let pow2 = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
        _mm256_cvtps_epi32(n),
        _mm256_set1_epi32(127),
    )));
    let e = _mm256_mul_ps(p, pow2);
    // Zero where x < EXP_FLUSH (NaN stays NaN: the compare is true).
    let keep = _mm256_cmp_ps::<_CMP_NLT_UQ>(x, _mm256_set1_ps(EXP_FLUSH));
    _mm256_and_ps(e, keep)
}

// The AVX2 exp's constants (x86 only).
#[cfg(target_arch = "x86_64")]
const EXP_LOG2E: f32 = std::f32::consts::LOG2_E;
// ln 2 split so that n * LN2_HI is exact for |n| < 2^11.
#[cfg(target_arch = "x86_64")]
const EXP_LN2_HI: f32 = 0.693_145_75;
#[cfg(target_arch = "x86_64")]
const EXP_LN2_LO: f32 = 1.428_606_8e-6;
#[cfg(target_arch = "x86_64")]
const EXP_TAYLOR: [f32; 8] = [
    1.0,
    1.0,
    0.5,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5040.0,
];

/// 16 lanes of [`exp_flushed_avx512`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn exp16(x: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split so that n * LN2_HI is exact for |n| < 2^11.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const C: [f32; 8] = [
        1.0,
        1.0,
        0.5,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
    ];
    let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
        _mm512_mul_ps(x, _mm512_set1_ps(LOG2E)),
    );
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_HI), x);
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_LO), r);
    let mut p = _mm512_set1_ps(C[7]);
    for c in C[..7].iter().rev() {
        p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(*c));
    }
    let e = _mm512_scalef_ps(p, n);
    // Zero where x < EXP_FLUSH (NaN stays NaN: the compare is false).
    let keep = _mm512_cmp_ps_mask::<_CMP_NLT_UQ>(x, _mm512_set1_ps(EXP_FLUSH));
    _mm512_maskz_mov_ps(keep, e)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place between two positive floats.
    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    /// Every tier this CPU has (the ones it lacks say skipped).
    #[test]
    fn exp_within_two_ulp_of_float64_and_flushed_below_the_threshold() {
        use p2net_cpu::CpuTier;
        use p2net_testkit::tier_or_skip;
        for tier in [CpuTier::Avx2, CpuTier::Avx512] {
            let name = format!("softmax::exp_within_two_ulp[{tier}]");
            if let Some(tier) = tier_or_skip(tier, &name) {
                exp_within_two_ulp_on(tier);
            }
        }
    }

    fn exp_within_two_ulp_on(tier: p2net_cpu::CpuTier) {
        // [-87, 0] in steps of 9.7e-5, and the edges.
        let mut xs: Vec<f32> = (0..=87_000_000u32)
            .step_by(97)
            .map(|i| -(i as f32) * 1e-6)
            .collect();
        xs.extend([
            0.0, -0.0, -1e-30, EXP_FLUSH, -86.999, -87.001, -100.0, -1e30,
        ]);
        xs.push(f32::NEG_INFINITY);
        xs.extend([f32::NAN, -3.5, -1.25, -0.5]);
        let mut got = xs.clone();
        exp_flushed_on(&mut got, tier);
        let mut scalar = xs.clone();
        exp_flushed_scalar(&mut scalar);
        let mut worst = 0;
        for ((&x, &g), &s) in xs.iter().zip(&got).zip(&scalar) {
            if x.is_nan() {
                assert!(g.is_nan() && s.is_nan(), "exp(NaN) = {g}");
                continue;
            }
            if x < EXP_FLUSH {
                assert_eq!(g, 0.0, "exp({x}) should be flushed");
                assert_eq!(s, 0.0, "scalar exp({x}) should be flushed");
                continue;
            }
            let exact = (x as f64).exp() as f32;
            let d = ulps(g, exact);
            worst = worst.max(d);
            assert!(d <= 2, "exp({x}) = {g}, exact {exact}: {d} ulp");
            assert!(ulps(s, exact) <= 1, "scalar exp({x}) = {s}, exact {exact}");
        }
        assert_eq!(got[xs.len() - 13], 1.0, "exp(0) is exactly 1");
        eprintln!("{tier}: worst error {worst} ulp over {} values", xs.len());
    }

    #[test]
    fn rows_sum_to_one_and_match_float64_softmax() {
        // Fixed pseudo-random logits (seed 7): rows of 20, and a ragged
        // tail of 16-wide vectors (3 rows of 7).
        let mut state = 7u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 200.0
        };
        for q in [20usize, 7] {
            let rows = if q == 20 { 513 } else { 3 };
            let logits: Vec<f32> = (0..rows * q).map(|_| next()).collect();
            let mut probs = logits.clone();
            softmax_rows_fast(&mut probs, q);
            let mut reference = logits.clone();
            softmax_rows(&mut reference, q);
            for ((l, p), r) in logits
                .chunks(q)
                .zip(probs.chunks(q))
                .zip(reference.chunks(q))
            {
                for (&a, &b) in p.iter().zip(r) {
                    assert!(
                        (a - b).abs() <= 4.0 * f32::EPSILON * b.max(1e-30),
                        "{a} vs {b}"
                    );
                }
                let m = l.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b as f64));
                let e: Vec<f64> = l.iter().map(|&v| (v as f64 - m).exp()).collect();
                let s: f64 = e.iter().sum();
                for (pe, &pv) in e.iter().zip(p) {
                    assert!((pe / s - pv as f64).abs() <= 1e-6, "{} vs {pv}", pe / s);
                }
                let sum: f64 = p.iter().map(|&v| v as f64).sum();
                assert!((sum - 1.0).abs() < 1e-5, "row sums to {sum}");
            }
        }
    }
}
