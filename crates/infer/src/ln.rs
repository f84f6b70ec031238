//! The floored log of scores, `ln(max(p, PRIOR_FLOOR))`, vectorised for the
//! reduced-precision path.
//!
//! A pool head takes the log of every score of every group of its feature
//! (11 groups x 20 classes per point with the default layout): glibc's
//! `logf`, called once per value, was 17 % of the int8 network's time per
//! frame on AVX2 (perf, AMD EPYC). [`log_scores_fast`] computes them 8 at a
//! time with AVX2 and FMA; the scalar tier runs the same polynomial with
//! `f32::mul_add` (fused, as the vector FMA is), so every tier gives the
//! same bits (tested) and `P2NET_CPU=scalar` the same labels. Within 2 ulp
//! of the exact log (tested against float64). The fp32 reference and
//! training keep `f32::ln` ([`crate::head::log_score`]), so their logits
//! stay bit for bit those of earlier versions.

use crate::head::PRIOR_FLOOR;

/// Cephes' `logf` polynomial for `ln(1 + f) - f + f^2 / 2` over
/// `f = m - 1`, `m` in `[sqrt(1/2), sqrt(2))`, highest power first.
/// (Cephes' digits as published; each rounds to its float32.)
#[allow(clippy::excessive_precision)]
const POLY: [f32; 9] = [
    7.037_683_6e-2,
    -1.151_461_03e-1,
    1.167_699_87e-1,
    -1.242_014_08e-1,
    1.424_932_28e-1,
    -1.666_805_77e-1,
    2.000_071_48e-1,
    -2.499_999_4e-1,
    3.333_333_1e-1,
];
/// `ln 2` split in two: the high part exact in a few bits, so that
/// `e * LN2_HI` is exact for every exponent.
const LN2_HI: f32 = 355.0 / 512.0;
const LN2_LO: f32 = -2.121_944_4e-4;
const SQRT_HALF: f32 = std::f32::consts::FRAC_1_SQRT_2;

/// `ln(max(p, PRIOR_FLOOR))` by the polynomial, in scalar code: the
/// reference of the vector kernel, bit for bit. `p` finite (scores).
#[inline]
pub(crate) fn ln_floored_poly(p: f32) -> f32 {
    let x = p.max(PRIOR_FLOOR);
    let bits = x.to_bits();
    // x = m 2^e with m in [1, 2); then m in [sqrt(1/2), sqrt(2)).
    let mut e = ((bits >> 23) as i32 - 127) as f32;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    if m > 2.0 * SQRT_HALF {
        m *= 0.5;
        e += 1.0;
    }
    let f = m - 1.0;
    let z = f * f;
    let mut poly = POLY[0];
    for &c in &POLY[1..] {
        poly = poly.mul_add(f, c);
    }
    let mut y = f * z * poly;
    y = e.mul_add(LN2_LO, y);
    y = (-0.5f32).mul_add(z, y);
    let r = f + y;
    e.mul_add(LN2_HI, r)
}

/// `dst[i] = ln(max(src[i], PRIOR_FLOOR))` for finite scores, by the CPU
/// tier (`p2net_cpu`, `P2NET_CPU` honoured): AVX2 + FMA 8 at a time where
/// the tier has them, else the scalar polynomial; the same bits either way.
pub(crate) fn log_scores_fast(src: &[f32], dst: &mut [f32]) {
    log_scores_on(src, dst, p2net_cpu::selected_or_native());
}

/// [`log_scores_fast`] on the kernel of `tier` (which this CPU must run).
pub(crate) fn log_scores_on(src: &[f32], dst: &mut [f32], tier: p2net_cpu::CpuTier) {
    assert_eq!(src.len(), dst.len());
    assert!(tier.supported(), "this CPU has no {tier} tier");
    #[cfg(target_arch = "x86_64")]
    if tier >= p2net_cpu::CpuTier::Avx2 {
        // SAFETY: every tier from AVX2 up has AVX2 and FMA (p2net_cpu),
        // and the tier is supported (asserted).
        unsafe { log_scores_avx2(src, dst) };
        return;
    }
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = ln_floored_poly(s);
    }
}

/// [`log_scores_on`] 8 lanes at a time.
///
/// # Safety
/// The CPU must have AVX2 and FMA (the `avx2` tier, `p2net_cpu`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn log_scores_avx2(src: &[f32], dst: &mut [f32]) {
    use std::arch::x86_64::*;
    let mut d8 = dst.chunks_exact_mut(8);
    let mut s8 = src.chunks_exact(8);
    for (d, s) in (&mut d8).zip(&mut s8) {
        // SAFETY: d and s are 8 floats each.
        unsafe { _mm256_storeu_ps(d.as_mut_ptr(), ln8(_mm256_loadu_ps(s.as_ptr()))) };
    }
    let (d, s) = (d8.into_remainder(), s8.remainder());
    if !s.is_empty() {
        let mut lanes = [1.0f32; 8];
        lanes[..s.len()].copy_from_slice(s);
        // SAFETY: lanes is 8 floats.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), ln8(_mm256_loadu_ps(lanes.as_ptr()))) };
        d.copy_from_slice(&lanes[..s.len()]);
    }
}

/// 8 lanes of [`ln_floored_poly`]: the same operations in the same order.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn ln8(p: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let x = _mm256_max_ps(p, _mm256_set1_ps(PRIOR_FLOOR));
    let bits = _mm256_castps_si256(x);
    let e = _mm256_cvtepi32_ps(_mm256_sub_epi32(
        _mm256_srli_epi32::<23>(bits),
        _mm256_set1_epi32(127),
    ));
    let m = _mm256_castsi256_ps(_mm256_or_si256(
        _mm256_and_si256(bits, _mm256_set1_epi32(0x007f_ffff)),
        _mm256_set1_epi32(0x3f80_0000),
    ));
    let big = _mm256_cmp_ps::<_CMP_GT_OQ>(m, _mm256_set1_ps(2.0 * SQRT_HALF));
    let m = _mm256_blendv_ps(m, _mm256_mul_ps(m, _mm256_set1_ps(0.5)), big);
    let e = _mm256_blendv_ps(e, _mm256_add_ps(e, _mm256_set1_ps(1.0)), big);
    let f = _mm256_sub_ps(m, _mm256_set1_ps(1.0));
    let z = _mm256_mul_ps(f, f);
    let mut poly = _mm256_set1_ps(POLY[0]);
    for &c in &POLY[1..] {
        poly = _mm256_fmadd_ps(poly, f, _mm256_set1_ps(c));
    }
    let mut y = _mm256_mul_ps(_mm256_mul_ps(f, z), poly);
    y = _mm256_fmadd_ps(e, _mm256_set1_ps(LN2_LO), y);
    y = _mm256_fmadd_ps(_mm256_set1_ps(-0.5), z, y);
    let r = _mm256_add_ps(f, y);
    _mm256_fmadd_ps(e, _mm256_set1_ps(LN2_HI), r)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scores from 0 to 1 (every float exponent of the range, and dense
    /// near 1 and near the floor), some beyond 1, and a fixed-seed sample.
    fn values() -> Vec<f32> {
        let mut v: Vec<f32> = (0..=200_000).map(|i| i as f32 / 200_000.0).collect();
        v.extend((0..20_000).map(|i| 1e-4 + i as f32 * 1e-8));
        v.extend((0..20_000).map(|i| 1.0 - i as f32 * 3e-8));
        v.extend((0..2000).map(|i| 1.0 + i as f32 * 0.01));
        v.extend([0.0, -1.0, 1e-30, f32::MIN_POSITIVE, 7e3, 1e30, f32::MAX]);
        let seed = 5u64;
        println!("seed {seed}");
        let mut s = seed;
        v.extend((0..50_000).map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        }));
        v
    }

    /// Distance in units in the last place of `want` (float32).
    fn ulps(got: f32, want: f64) -> f64 {
        let w = want as f32;
        let ulp = (f32::from_bits(w.abs().to_bits() + 1) - w.abs()) as f64;
        (got as f64 - want).abs() / ulp
    }

    #[test]
    fn the_polynomial_is_within_2_ulp_of_the_float64_log() {
        let mut worst = (0.0f64, 0.0f32);
        for p in values() {
            let want = (p.max(PRIOR_FLOOR) as f64).ln();
            let u = ulps(ln_floored_poly(p), want);
            if u > worst.0 {
                worst = (u, p);
            }
        }
        assert!(worst.0 <= 2.0, "{} ulp at p = {:e}", worst.0, worst.1);
    }

    /// Every tier this CPU has gives the scalar polynomial's bits, tails of
    /// every length included; the tiers it lacks are reported as skipped.
    #[test]
    fn every_tier_gives_the_scalar_polynomials_bits() {
        use p2net_cpu::CpuTier;
        use p2net_testkit::tier_or_skip;
        let v = values();
        let want: Vec<u32> = v.iter().map(|&p| ln_floored_poly(p).to_bits()).collect();
        for tier in [CpuTier::Scalar, CpuTier::Avx2, CpuTier::Avx512] {
            let name = format!("ln::every_tier_gives_the_scalar_polynomials_bits[{tier}]");
            let Some(tier) = tier_or_skip(tier, &name) else {
                continue;
            };
            for len in [v.len(), 1, 7, 8, 9, 20, 23] {
                let mut out = vec![0.0f32; len];
                log_scores_on(&v[..len], &mut out, tier);
                let got: Vec<u32> = out.iter().map(|x| x.to_bits()).collect();
                assert_eq!(got, want[..len], "{tier}, {len} values");
            }
        }
    }
}
