//! x86 SIMD kernels of one 32 x 32 block of a quantised layer's
//! accumulators (std only, no other crate: this file is also compiled on
//! its own by the kernel comparisons).
//!
//! Every kernel writes `c`, 32 rows x 32 columns of 4-byte accumulators,
//! row-major, exactly as [`super::kernels`]' portable reference computes
//! them:
//! - int8 (`u8` activations x `i8` weights -> `i32`): integer sums are
//!   exact in any order, so every kernel gives the same bits;
//! - float (bf16 or f32 activations x f32 weights -> f32): one fused
//!   multiply-add per `k`, in increasing `k` from +0, the portable kernel's
//!   order (for bf16 inputs the products are exact, so its `s += a * w` is
//!   the same as the fused one).
//!
//! The int8 weights of a 16-column group are packed as AMX's B tiles:
//! `[k / 4][16 columns][4 k]` bytes (64 bytes per 4 k). `vpmaddubsw`
//! (u8 x i8, pairs summed into saturating i16) cannot take the pair sums of
//! u8 up to 255 and i8 up to 127 (2 x 255 x 127 = 64,770 > 32,767), so
//! [`u8i8_split_avx2`] splits every activation into its low 7 bits and its
//! top bit (`a = (a & 127) + (a & 128)`: pair sums at most 32,258 and
//! 32,512), each product exact; [`u8i8_widen_avx2`] widens both sides to
//! i16 and multiplies with `vpmaddwd` (exact i32 pair sums) on weights
//! packed `[k / 2][16][2]` i16. [`u8i8_vnni_avx512`] uses AVX-512 VNNI's
//! `vpdpbusd` (four u8 x i8 products summed into i32, exact).

#![cfg(target_arch = "x86_64")]
#![allow(dead_code)]

use std::arch::x86_64::*;

/// Rows per register tile.
const MR: usize = 4;

/// `c = A B` for a 32 x 32 block, int8, with `vpmaddubsw` on the split
/// activations. `a`: 32 rows of `4 * k_groups` bytes, `lda` bytes apart;
/// `b0`, `b1`: the two 16-column groups, `64 * k_groups` bytes each.
///
/// # Safety
/// AVX2 present; the pointers readable (`a`, `b0`, `b1`) and writable
/// (`c`: 1024 i32) for the sizes above.
#[target_feature(enable = "avx2")]
pub unsafe fn u8i8_split_avx2(
    a: *const u8,
    lda: usize,
    b0: *const u8,
    b1: *const u8,
    k_groups: usize,
    c: *mut i32,
) {
    // SAFETY: (whole body) every access is within the sizes documented.
    unsafe {
        let lo7 = _mm256_set1_epi8(0x7f);
        let hi1 = _mm256_set1_epi8(0x80u8 as i8);
        let ones = _mm256_set1_epi16(1);
        for (cs, b) in [b0, b1].into_iter().enumerate() {
            for r0 in (0..32).step_by(MR) {
                let mut acc = [[_mm256_setzero_si256(); 2]; MR];
                for g in 0..k_groups {
                    let w0 = _mm256_loadu_si256(b.add(g * 64) as *const __m256i);
                    let w1 = _mm256_loadu_si256(b.add(g * 64 + 32) as *const __m256i);
                    for (r, acc) in acc.iter_mut().enumerate() {
                        let p = a.add((r0 + r) * lda + 4 * g) as *const i32;
                        let av = _mm256_set1_epi32(p.read_unaligned());
                        let lo = _mm256_and_si256(av, lo7);
                        let hi = _mm256_and_si256(av, hi1);
                        for (acc, w) in acc.iter_mut().zip([w0, w1]) {
                            let pl = _mm256_madd_epi16(_mm256_maddubs_epi16(lo, w), ones);
                            let ph = _mm256_madd_epi16(_mm256_maddubs_epi16(hi, w), ones);
                            *acc = _mm256_add_epi32(*acc, _mm256_add_epi32(pl, ph));
                        }
                    }
                }
                for (r, acc) in acc.iter().enumerate() {
                    let dst = c.add((r0 + r) * 32 + cs * 16);
                    _mm256_storeu_si256(dst as *mut __m256i, acc[0]);
                    _mm256_storeu_si256(dst.add(8) as *mut __m256i, acc[1]);
                }
            }
        }
    }
}

/// `c = A B` for a 32 x 32 block, int8, widened to i16 and multiplied with
/// `vpmaddwd`. `a16`: 32 rows of `2 * k_pairs` i16 (the u8 activations
/// zero-extended), `lda16` i16 apart; `b0`, `b1`: the two 16-column groups
/// packed `[k_pairs][16][2]` i16 (see [`pack_i16`]).
///
/// # Safety
/// AVX2 present; the pointers readable / writable for those sizes (`c`:
/// 1024 i32).
#[target_feature(enable = "avx2")]
pub unsafe fn u8i8_widen_avx2(
    a16: *const i16,
    lda16: usize,
    b0: *const i16,
    b1: *const i16,
    k_pairs: usize,
    c: *mut i32,
) {
    // SAFETY: (whole body) every access is within the sizes documented.
    unsafe {
        for (cs, b) in [b0, b1].into_iter().enumerate() {
            for r0 in (0..32).step_by(MR) {
                let mut acc = [[_mm256_setzero_si256(); 2]; MR];
                for p in 0..k_pairs {
                    let w0 = _mm256_loadu_si256(b.add(p * 32) as *const __m256i);
                    let w1 = _mm256_loadu_si256(b.add(p * 32 + 16) as *const __m256i);
                    for (r, acc) in acc.iter_mut().enumerate() {
                        let at = a16.add((r0 + r) * lda16 + 2 * p) as *const i32;
                        let av = _mm256_set1_epi32(at.read_unaligned());
                        acc[0] = _mm256_add_epi32(acc[0], _mm256_madd_epi16(av, w0));
                        acc[1] = _mm256_add_epi32(acc[1], _mm256_madd_epi16(av, w1));
                    }
                }
                for (r, acc) in acc.iter().enumerate() {
                    let dst = c.add((r0 + r) * 32 + cs * 16);
                    _mm256_storeu_si256(dst as *mut __m256i, acc[0]);
                    _mm256_storeu_si256(dst.add(8) as *mut __m256i, acc[1]);
                }
            }
        }
    }
}

/// Row-major `[k_pad][n_pad]` i8 weights packed for [`u8i8_widen_avx2`]:
/// `[n_pad / 16][k_pad / 2][16][2]` i16.
pub fn pack_i16(plain: &[i8], k_pad: usize, n_pad: usize) -> Vec<i16> {
    let mut out = vec![0i16; k_pad * n_pad];
    for nt in 0..n_pad / 16 {
        for p in 0..k_pad / 2 {
            for n in 0..16 {
                for i in 0..2 {
                    let k = 2 * p + i;
                    out[((nt * (k_pad / 2) + p) * 16 + n) * 2 + i] =
                        plain[k * n_pad + nt * 16 + n] as i16;
                }
            }
        }
    }
    out
}

/// Zero-extends `src` (u8) into `dst` (i16), 32 at a time.
///
/// # Safety
/// AVX2 present; `dst.len() >= src.len()`.
#[target_feature(enable = "avx2")]
pub unsafe fn widen_u8(src: &[u8], dst: &mut [i16]) {
    assert!(dst.len() >= src.len());
    let n = src.len() / 16 * 16;
    // SAFETY: every access is below n bytes of src and n i16 of dst.
    unsafe {
        for i in (0..n).step_by(16) {
            let v = _mm_loadu_si128(src.as_ptr().add(i) as *const __m128i);
            _mm256_storeu_si256(
                dst.as_mut_ptr().add(i) as *mut __m256i,
                _mm256_cvtepu8_epi16(v),
            );
        }
    }
    for (d, &s) in dst[n..src.len()].iter_mut().zip(&src[n..]) {
        *d = s as i16;
    }
}

/// `c = A B` for a 32 x 32 block, int8, with AVX-512 VNNI's `vpdpbusd`;
/// same arguments as [`u8i8_split_avx2`]. Not measured (written for
/// CPUs with AVX-512 VNNI; the test of every tier runs it where one is).
///
/// # Safety
/// AVX-512 F and VNNI present; the pointers as in [`u8i8_split_avx2`].
#[target_feature(enable = "avx512f,avx512vnni")]
pub unsafe fn u8i8_vnni_avx512(
    a: *const u8,
    lda: usize,
    b0: *const u8,
    b1: *const u8,
    k_groups: usize,
    c: *mut i32,
) {
    const R: usize = 8;
    // SAFETY: (whole body) every access is within the sizes documented.
    unsafe {
        for r0 in (0..32).step_by(R) {
            let mut acc = [[_mm512_setzero_si512(); 2]; R];
            for g in 0..k_groups {
                let w0 = _mm512_loadu_si512(b0.add(g * 64) as *const _);
                let w1 = _mm512_loadu_si512(b1.add(g * 64) as *const _);
                for (r, acc) in acc.iter_mut().enumerate() {
                    let p = a.add((r0 + r) * lda + 4 * g) as *const i32;
                    let av = _mm512_set1_epi32(p.read_unaligned());
                    acc[0] = _mm512_dpbusd_epi32(acc[0], av, w0);
                    acc[1] = _mm512_dpbusd_epi32(acc[1], av, w1);
                }
            }
            for (r, acc) in acc.iter().enumerate() {
                let dst = c.add((r0 + r) * 32);
                _mm512_storeu_si512(dst as *mut _, acc[0]);
                _mm512_storeu_si512(dst.add(16) as *mut _, acc[1]);
            }
        }
    }
}

/// `c = A W` for a 32 x 32 block in float32 with one fused multiply-add
/// per `k` in increasing order: `a` holds 32 rows of `k` activations
/// (`BF16`: bf16 bits, else f32), `lda` elements apart; `w` the row-major
/// weights from column `n0` on, `ldw` floats apart.
///
/// # Safety
/// AVX2 and FMA present; `a` readable for 32 rows of `k` elements, `w` for
/// `k` rows of 32 floats, `c` writable for 1024 floats.
#[target_feature(enable = "avx2,fma")]
pub unsafe fn float_block_avx2<const BF16: bool>(
    a: *const u8,
    lda: usize,
    w: *const f32,
    ldw: usize,
    k: usize,
    c: *mut f32,
) {
    // Tiles of 6 rows x 16 columns: 12 accumulators keep both FMA pipes
    // busy through the FMA latency (4 x 16 had 8, and ran at about half
    // the gemm crate's rate); 32 rows are five such tiles and one of 2.
    // Each sum is still one FMA per k in increasing order: the same bits.
    // SAFETY: (whole body) every access is within the sizes documented.
    unsafe {
        for cs in 0..2 {
            for r0 in (0..30).step_by(6) {
                float_tile_avx2::<BF16, 6>(a, lda, w, ldw, k, c, r0, cs);
            }
            float_tile_avx2::<BF16, 2>(a, lda, w, ldw, k, c, 30, cs);
        }
    }
}

/// Rows `r0 .. r0 + R`, columns `16 cs .. 16 cs + 16` of
/// [`float_block_avx2`].
///
/// # Safety
/// As [`float_block_avx2`], `r0 + R <= 32`, `cs < 2`.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
#[inline]
unsafe fn float_tile_avx2<const BF16: bool, const R: usize>(
    a: *const u8,
    lda: usize,
    w: *const f32,
    ldw: usize,
    k: usize,
    c: *mut f32,
    r0: usize,
    cs: usize,
) {
    // SAFETY: (whole body) every access is within the sizes documented.
    unsafe {
        let elem = if BF16 { 2 } else { 4 };
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        for kk in 0..k {
            let wr = w.add(kk * ldw + cs * 16);
            let w0 = _mm256_loadu_ps(wr);
            let w1 = _mm256_loadu_ps(wr.add(8));
            for (r, acc) in acc.iter_mut().enumerate() {
                let p = a.add(((r0 + r) * lda + kk) * elem);
                let v = if BF16 {
                    f32::from_bits(((p as *const u16).read_unaligned() as u32) << 16)
                } else {
                    (p as *const f32).read_unaligned()
                };
                let av = _mm256_set1_ps(v);
                acc[0] = _mm256_fmadd_ps(av, w0, acc[0]);
                acc[1] = _mm256_fmadd_ps(av, w1, acc[1]);
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            let dst = c.add((r0 + r) * 32 + cs * 16);
            _mm256_storeu_ps(dst, acc[0]);
            _mm256_storeu_ps(dst.add(8), acc[1]);
        }
    }
}
