//! Row-wise softmax of the networks' logits, the one used by every CPU
//! inference path (P²Net at every precision, the base segmenters).
//!
//! The exponentials are most of its cost: glibc's `expf`, called once per
//! value, was about 5 % of the int8 network's time per frame (perf). The
//! reduced-precision path ([`softmax_rows_fast`]) computes them 16 at a
//! time on CPUs with AVX-512, within 2 ulp of the exact value (tested
//! against float64 `exp`); the fp32 reference and the segmenters keep
//! `f32::exp` ([`softmax_rows`]), so their probabilities stay bit for bit
//! those of earlier versions.

/// Below this, `exp` gives a subnormal float: flushed to 0 instead, since
/// subnormal arithmetic is slow on x86 and a trained network's confident
/// rows push many classes there (such probabilities are < 1.2e-38 anyway).
pub(crate) const EXP_FLUSH: f32 = -87.0;

/// Softmax of every `q`-value row of `data`, in place, with `f32::exp`.
pub(crate) fn softmax_rows(data: &mut [f32], q: usize) {
    softmax_with(data, q, exp_flushed_scalar);
}

/// [`softmax_rows`] with the vectorised exponential where the CPU has
/// AVX-512 (probabilities within a few ulp of [`softmax_rows`]').
pub(crate) fn softmax_rows_fast(data: &mut [f32], q: usize) {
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
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx512f") {
        // SAFETY: AVX-512 F was just detected.
        unsafe { exp_flushed_avx512(data) };
        return;
    }
    exp_flushed_scalar(data);
}

fn exp_flushed_scalar(data: &mut [f32]) {
    for v in data.iter_mut() {
        *v = if *v < EXP_FLUSH { 0.0 } else { v.exp() };
    }
}

/// `x = n ln 2 + r` with `|r| <= ln 2 / 2`, `exp(r)` by its Taylor
/// polynomial of degree 7 (truncation below 5e-9 relative), times `2^n`
/// with `vscalefps`.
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

    #[test]
    fn exp_within_two_ulp_of_float64_and_flushed_below_the_threshold() {
        // [-87, 0] in steps of 9.7e-5, and the edges.
        let mut xs: Vec<f32> = (0..=87_000_000u32)
            .step_by(97)
            .map(|i| -(i as f32) * 1e-6)
            .collect();
        xs.extend([
            0.0, -0.0, -1e-30, EXP_FLUSH, -86.999, -87.001, -100.0, -1e30,
        ]);
        xs.push(f32::NEG_INFINITY);
        let mut got = xs.clone();
        exp_flushed(&mut got);
        let mut scalar = xs.clone();
        exp_flushed_scalar(&mut scalar);
        let mut worst = 0;
        for ((&x, &g), &s) in xs.iter().zip(&got).zip(&scalar) {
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
        assert_eq!(got[xs.len() - 9], 1.0, "exp(0) is exactly 1");
        eprintln!("worst error {worst} ulp over {} values", xs.len());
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
