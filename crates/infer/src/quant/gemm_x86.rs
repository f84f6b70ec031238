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
//! `[k / 4][16 columns][4 k]` bytes (64 bytes per 4 k). Activations are u7
//! (`0..=127`, [`super::ACTIVATION_MAX`]) on every tier, so that AVX2's
//! `vpmaddubsw` (u8 x i8, pairs summed into saturating i16) is exact:
//! pair sums are at most 2 x 127 x 127 = 32,258 < 32,767 (with u8 up to
//! 255 they reach 64,770, and the kernel had to split each activation or
//! widen both sides to i16 and use `vpmaddwd`: 1.2-1.4x slower, measured).
//! [`u7i8_avx2`] is that kernel; [`u8i8_avxvnni`] and [`u8i8_vnni_avx512`]
//! use AVX-VNNI's and AVX-512 VNNI's `vpdpbusd` (four u8 x i8 products
//! summed into i32, exact for any u8).

#![cfg(target_arch = "x86_64")]
#![allow(dead_code)]

use std::arch::x86_64::*;

/// A 256-bit int8 block kernel `$block` (the arguments and packing of
/// [`u7i8_avx2`]) and its tile `$tile`, which differ between kernels only
/// in `$step`: the multiply-add of one 4-k group, `acc` (8 i32 lanes) plus
/// the products of the four u8 in each lane of `av` by the four i8 of `w`.
/// Tiles of 6 rows x 16 columns: 12 accumulators, two weight registers and
/// one broadcast fill the 16 registers (4-row tiles ran 1.3-1.4x slower on
/// the AMD EPYC, Zen 3); 32 rows are five such tiles and one of 2.
macro_rules! int8_block_256 {
    (
        $(#[$meta:meta])*
        pub fn $block:ident, $tile:ident, $features:literal,
        |$acc:ident, $av:ident, $w:ident| $step:expr
    ) => {
        $(#[$meta])*
        #[target_feature(enable = $features)]
        pub unsafe fn $block(
            a: *const u8,
            lda: usize,
            b0: *const u8,
            b1: *const u8,
            k_groups: usize,
            c: *mut i32,
        ) {
            // SAFETY: (whole body) every access is within the sizes
            // documented.
            unsafe {
                for (cs, b) in [b0, b1].into_iter().enumerate() {
                    for r0 in (0..30).step_by(6) {
                        $tile::<6>(a, lda, b, k_groups, c, r0, cs);
                    }
                    $tile::<2>(a, lda, b, k_groups, c, 30, cs);
                }
            }
        }

        /// Rows `r0 .. r0 + R`, columns `16 cs .. 16 cs + 16` of the
        /// block kernel, `b` being that column group.
        ///
        /// # Safety
        /// As the block kernel, `r0 + R <= 32`, `cs < 2`.
        #[target_feature(enable = $features)]
        #[inline]
        unsafe fn $tile<const R: usize>(
            a: *const u8,
            lda: usize,
            b: *const u8,
            k_groups: usize,
            c: *mut i32,
            r0: usize,
            cs: usize,
        ) {
            // SAFETY: (whole body) every access is within the sizes
            // documented.
            unsafe {
                let mut acc = [[_mm256_setzero_si256(); 2]; R];
                for g in 0..k_groups {
                    let w0 = _mm256_loadu_si256(b.add(g * 64) as *const __m256i);
                    let w1 = _mm256_loadu_si256(b.add(g * 64 + 32) as *const __m256i);
                    for (r, acc) in acc.iter_mut().enumerate() {
                        let p = a.add((r0 + r) * lda + 4 * g) as *const i32;
                        let $av = _mm256_set1_epi32(p.read_unaligned());
                        for (acc, $w) in acc.iter_mut().zip([w0, w1]) {
                            let $acc = *acc;
                            *acc = $step;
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
    };
}

int8_block_256! {
    /// `c = A B` for a 32 x 32 block, int8, with `vpmaddubsw`: `a` holds 32
    /// rows of `4 * k_groups` activations in `0..=ACTIVATION_MAX` (127),
    /// `lda` bytes apart; `b0`, `b1` the two 16-column groups, `64 *
    /// k_groups` bytes each (AMX's B tile packing).
    ///
    /// # Safety
    /// AVX2 present; the pointers readable (`a`, `b0`, `b1`) and writable
    /// (`c`: 1024 i32) for the sizes above. An activation above 127 gives a
    /// wrong (saturated) sum, not undefined behaviour.
    pub fn u7i8_avx2, u7i8_tile_avx2, "avx2",
    // Pair sums of u7 x i8 are within i16 (|2 x 127 x 127| = 32,258), so
    // vpmaddubsw does not saturate: exact.
    |acc, av, w| _mm256_add_epi32(
        acc,
        _mm256_madd_epi16(_mm256_maddubs_epi16(av, w), _mm256_set1_epi16(1)),
    )
}

int8_block_256! {
    /// `c = A B` for a 32 x 32 block, int8, with AVX-VNNI's `vpdpbusd` on
    /// 256-bit registers (VEX: Alder Lake and later, Zen 5); the arguments
    /// and tiles of [`u7i8_avx2`] (one instruction for its three). Exact for
    /// any u8. Not measured (no such CPU here; the tier tests run it where
    /// there is one).
    ///
    /// # Safety
    /// AVX2 and AVX-VNNI present; the pointers as in [`u7i8_avx2`].
    pub fn u8i8_avxvnni, u8i8_tile_avxvnni, "avx2,avxvnni",
    |acc, av, w| _mm256_dpbusd_avx_epi32(acc, av, w)
}

/// `c = A B` for a 32 x 32 block, int8, with AVX-512 VNNI's `vpdpbusd`;
/// same arguments as [`u7i8_avx2`] (any u8 activations). Not measured (written for
/// CPUs with AVX-512 VNNI; the test of every tier runs it where one is).
///
/// # Safety
/// AVX-512 F and VNNI present; the pointers as in [`u7i8_avx2`].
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
