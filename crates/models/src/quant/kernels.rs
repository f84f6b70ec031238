//! The per-layer kernels of [`super::QuantNet`]: AMX tiles and the
//! portable fallback with the same arithmetic, the bf16 conversion of the
//! feature rows and the fused epilogue (bias, ReLU, requantisation), each
//! in AVX-512 and in plain Rust with the same bits (tested).

#[cfg(test)]
use super::AlignedBytes;
use super::{Kernel, Out, Reduced, TileLayer, bf16_to_f32, elem_bytes, f32_to_bf16};
use crate::amx;

/// One layer on AMX: `input` is `rows_pad x k_pad` elements, `output`
/// gets `rows_pad x n_pad` elements of the layer's output kind.
pub(super) fn layer_amx(
    layer: &TileLayer,
    input: &[u8],
    rows_pad: usize,
    output: &mut [u8],
    c: &mut [u8; 4096],
) {
    #[cfg(target_arch = "x86_64")]
    {
        let e = elem_bytes(layer.kind);
        let lda = layer.k_pad * e;
        let k_tiles = lda / 64;
        assert!(input.len() >= rows_pad * lda);
        let out_e = match layer.out {
            Out::U8 => 1,
            Out::Bf16 => 2,
            Out::F32 => 4,
        };
        assert!(output.len() >= rows_pad * layer.n_pad * out_e);
        // Rows outside, columns inside: the block's 32 rows of A stay in L1
        // while the weights stream from L2 (4-5 % faster than the other
        // order, A/B in one run).
        for m0 in (0..rows_pad).step_by(32) {
            for n0 in (0..layer.n_pad).step_by(32) {
                let b0 = layer.packed[(n0 / 16) * k_tiles * 1024..].as_ptr();
                let b1 = layer.packed[(n0 / 16 + 1) * k_tiles * 1024..].as_ptr();
                // SAFETY: bounds asserted above: 32 rows of lda bytes
                // from row m0, two column groups of k_tiles tiles; c is
                // 4096 writable bytes.
                unsafe {
                    let a = input.as_ptr().add(m0 * lda);
                    if layer.kind == Reduced::Int8 {
                        amx::block_32x32::<true>(a, lda, b0, b1, k_tiles, c.as_mut_ptr());
                    } else {
                        amx::block_32x32::<false>(a, lda, b0, b1, k_tiles, c.as_mut_ptr());
                    }
                }
                epilogue(layer, c, m0, n0, output);
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (layer, input, rows_pad, output, c);
        unreachable!("Kernel::Amx exists only on x86_64");
    }
}

/// One layer in plain Rust: the accumulators of each 32 x 32 block are
/// computed exactly as AMX does for int8 (i32) and in float32 for bf16,
/// then the same epilogue runs.
pub(super) fn layer_portable(layer: &TileLayer, input: &[u8], rows_pad: usize, output: &mut [u8]) {
    let e = elem_bytes(layer.kind);
    let k = layer.k_pad;
    let mut c = [0u8; 4096];
    let mut acc_i = vec![0i32; 32 * layer.n_pad];
    let mut acc_f = vec![0.0f32; 32 * layer.n_pad];
    for m0 in (0..rows_pad).step_by(32) {
        match layer.kind {
            Reduced::Int8 => {
                acc_i.fill(0);
                for r in 0..32 {
                    let row = &input[(m0 + r) * k..(m0 + r + 1) * k];
                    let acc = &mut acc_i[r * layer.n_pad..(r + 1) * layer.n_pad];
                    for (kk, &a) in row.iter().enumerate() {
                        if a == 0 {
                            continue;
                        }
                        let w = &layer.plain_i8[kk * layer.n_pad..(kk + 1) * layer.n_pad];
                        for (s, &wv) in acc.iter_mut().zip(w) {
                            *s += a as i32 * wv as i32;
                        }
                    }
                }
            }
            Reduced::Bf16 => {
                acc_f.fill(0.0);
                for r in 0..32 {
                    let row = &input[(m0 + r) * k * e..(m0 + r + 1) * k * e];
                    let acc = &mut acc_f[r * layer.n_pad..(r + 1) * layer.n_pad];
                    for kk in 0..k {
                        let a = bf16_to_f32(u16::from_le_bytes([row[2 * kk], row[2 * kk + 1]]));
                        if a == 0.0 {
                            continue;
                        }
                        let w = &layer.plain_bf16[kk * layer.n_pad..(kk + 1) * layer.n_pad];
                        for (s, &wv) in acc.iter_mut().zip(w) {
                            *s += a * bf16_to_f32(wv);
                        }
                    }
                }
            }
        }
        for n0 in (0..layer.n_pad).step_by(32) {
            for r in 0..32 {
                for j in 0..32 {
                    let v = match layer.kind {
                        Reduced::Int8 => acc_i[r * layer.n_pad + n0 + j].to_le_bytes(),
                        Reduced::Bf16 => acc_f[r * layer.n_pad + n0 + j].to_le_bytes(),
                    };
                    c[(r * 32 + j) * 4..(r * 32 + j) * 4 + 4].copy_from_slice(&v);
                }
            }
            epilogue_scalar(layer, &c, m0, n0, output);
        }
    }
}

/// One feature row as bf16 (little-endian bytes) into `out`, zero-padded
/// to `out`'s width.
pub(super) fn to_bf16_row(src: &[f32], out: &mut [u8], kernel: Kernel) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if kernel == Kernel::Amx {
        // SAFETY: Kernel::Amx implies AVX-512 F/BW/VL/BF16 (amx::support()).
        done = unsafe { to_bf16_avx512(src, out) };
    }
    let _ = kernel;
    for (c, &v) in src.iter().enumerate().skip(done) {
        out[2 * c..2 * c + 2].copy_from_slice(&f32_to_bf16(v).to_le_bytes());
    }
    out[2 * src.len()..].fill(0);
}

/// The whole 16-lane part of [`to_bf16_row`]; returns how many it did.
/// `vcvtneps2bf16` rounds to nearest even and flushes subnormals to zero,
/// as [`f32_to_bf16`] does.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bf16")]
unsafe fn to_bf16_avx512(src: &[f32], out: &mut [u8]) -> usize {
    use std::arch::x86_64::*;
    let n = src.len().min(out.len() / 2) / 16 * 16;
    // SAFETY: every access is below n floats of src and 2n bytes of out.
    unsafe {
        for i in (0..n).step_by(16) {
            let v = _mm512_loadu_ps(src.as_ptr().add(i));
            let b: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(v));
            _mm256_storeu_si256(out.as_mut_ptr().add(2 * i) as *mut __m256i, b);
        }
    }
    n
}

/// Writes one 32 x 32 block of accumulators `c` (row-major, 4 bytes each)
/// at rows `m0..m0+32`, columns `n0..n0+32` of `output`.
fn epilogue(layer: &TileLayer, c: &[u8; 4096], m0: usize, n0: usize, output: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: Kernel::Amx implies AVX-512 F/BW/VL (and BF16 for bf16),
        // checked by amx::support().
        unsafe { epilogue_avx512(layer, c, m0, n0, output) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    epilogue_scalar(layer, c, m0, n0, output)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512bf16")]
unsafe fn epilogue_avx512(
    layer: &TileLayer,
    c: &[u8; 4096],
    m0: usize,
    n0: usize,
    output: &mut [u8],
) {
    use std::arch::x86_64::*;
    let n_pad = layer.n_pad;
    // SAFETY (whole body): all pointers stay within c (4096 bytes),
    // layer.mul/add (n_pad >= n0 + 32) and output (rows_pad x n_pad
    // elements, asserted by the caller).
    unsafe {
        let zero = _mm512_setzero_ps();
        for half in 0..2 {
            let j = n0 + 16 * half;
            let mul = _mm512_loadu_ps(layer.mul.as_ptr().add(j));
            let add = _mm512_loadu_ps(layer.add.as_ptr().add(j));
            for r in 0..32 {
                let src = c.as_ptr().add((r * 32 + 16 * half) * 4);
                let acc = match layer.kind {
                    Reduced::Int8 => _mm512_cvtepi32_ps(_mm512_loadu_si512(src as *const _)),
                    Reduced::Bf16 => _mm512_loadu_ps(src as *const f32),
                };
                let v = _mm512_fmadd_ps(acc, mul, add);
                let at = (m0 + r) * n_pad + j;
                match layer.out {
                    Out::U8 => {
                        // Rounded, then narrowed with unsigned saturation:
                        // the same as clamping to [0, 255] first.
                        let i = _mm512_cvtps_epi32(_mm512_max_ps(v, zero));
                        let b = _mm512_cvtusepi32_epi8(i);
                        _mm_storeu_si128(output.as_mut_ptr().add(at) as *mut __m128i, b);
                    }
                    Out::Bf16 => {
                        let v = _mm512_max_ps(v, zero);
                        let b: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(v));
                        _mm256_storeu_si256(output.as_mut_ptr().add(at * 2) as *mut __m256i, b);
                    }
                    Out::F32 => {
                        _mm512_storeu_ps(output.as_mut_ptr().add(at * 4) as *mut f32, v);
                    }
                }
            }
        }
    }
}

/// The epilogue in plain Rust: the same operations as the AVX-512 one
/// (fused multiply-add, round to nearest even, clamp), so the same bits.
fn epilogue_scalar(layer: &TileLayer, c: &[u8; 4096], m0: usize, n0: usize, output: &mut [u8]) {
    let n_pad = layer.n_pad;
    for r in 0..32 {
        for jj in 0..32 {
            let j = n0 + jj;
            let raw: [u8; 4] = c[(r * 32 + jj) * 4..(r * 32 + jj) * 4 + 4]
                .try_into()
                .expect("4 bytes");
            let acc = match layer.kind {
                Reduced::Int8 => i32::from_le_bytes(raw) as f32,
                Reduced::Bf16 => f32::from_le_bytes(raw),
            };
            let v = acc.mul_add(layer.mul[j], layer.add[j]);
            let at = (m0 + r) * n_pad + j;
            match layer.out {
                Out::U8 => output[at] = v.clamp(0.0, 255.0).round_ties_even() as u8,
                Out::Bf16 => {
                    let b = f32_to_bf16(v.max(0.0)).to_le_bytes();
                    output[at * 2..at * 2 + 2].copy_from_slice(&b);
                }
                Out::F32 => output[at * 4..at * 4 + 4].copy_from_slice(&v.to_le_bytes()),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX-512 conversion of a feature row gives the scalar bits,
    /// subnormals, ties and signed zeros included.
    #[test]
    fn bf16_rows_vectorized_equal_scalar() {
        if !Kernel::amx_available(Reduced::Bf16) {
            println!("no AMX bf16 on this CPU: nothing to compare");
            return;
        }
        let mut src: Vec<f32> = vec![
            f32::from_bits(1),
            -f32::from_bits(0x7fffff),
            f32::MIN_POSITIVE,
            -0.0,
            1.0 + 1.0 / 256.0,
            1.0 + 3.0 / 256.0,
            f32::MAX,
            -1e-30,
        ];
        src.extend((0..63).map(|i| (i as f32 - 31.0) * 0.173_f32.powi(i % 7)));
        let width = 2 * 96;
        let (mut fast, mut slow) = (vec![0xaau8; width], vec![0x55u8; width]);
        to_bf16_row(&src, &mut fast, Kernel::Amx);
        to_bf16_row(&src, &mut slow, Kernel::Portable);
        assert_eq!(fast, slow);
    }

    /// The AVX-512 epilogue writes the scalar one's bits for every output
    /// kind, accumulators far outside the u8 range, ties and NaN included.
    #[test]
    fn epilogue_vectorized_equals_scalar() {
        if !Kernel::amx_available(Reduced::Int8) {
            println!("no AMX on this CPU: the AVX-512 epilogue is never used");
            return;
        }
        let n_pad = 64;
        let mul: Vec<f32> = (0..n_pad).map(|j| 0.5 + 0.37 * j as f32).collect();
        let add: Vec<f32> = (0..n_pad).map(|j| j as f32 * 3.0 - 90.0).collect();
        for (kind, out) in [
            (Reduced::Int8, Out::U8),
            (Reduced::Int8, Out::F32),
            (Reduced::Int8, Out::Bf16),
            (Reduced::Bf16, Out::Bf16),
            (Reduced::Bf16, Out::U8),
        ] {
            let layer = TileLayer {
                kind,
                k_pad: 64,
                n_pad,
                packed: AlignedBytes::zeroed(0),
                plain_i8: Vec::new(),
                plain_bf16: Vec::new(),
                mul: mul.clone(),
                add: add.clone(),
                out,
            };
            let mut c = [0u8; 4096];
            for (i, v) in c.chunks_exact_mut(4).enumerate() {
                let x = (i as i32 - 512) * 7;
                let bytes = match kind {
                    Reduced::Int8 => x.to_le_bytes(),
                    // Halves give rounding ties; every 97th is NaN.
                    Reduced::Bf16 if i % 97 == 0 => f32::NAN.to_le_bytes(),
                    Reduced::Bf16 => (x as f32 * 0.5).to_le_bytes(),
                };
                v.copy_from_slice(&bytes);
            }
            let bytes = 32 * n_pad * 4;
            let (mut fast, mut slow) = (vec![0xaau8; bytes], vec![0x55u8; bytes]);
            for n0 in [0, 32] {
                // SAFETY: amx_available() implies AVX-512 F/BW/VL/BF16.
                unsafe { epilogue_avx512(&layer, &c, 0, n0, &mut fast) };
                epilogue_scalar(&layer, &c, 0, n0, &mut slow);
            }
            let e = match out {
                Out::U8 => 1,
                Out::Bf16 => 2,
                Out::F32 => 4,
            };
            assert_eq!(
                fast[..32 * n_pad * e],
                slow[..32 * n_pad * e],
                "{kind:?} -> {out:?}"
            );
            if out == Out::U8 {
                let row = &slow[..32 * n_pad];
                assert!(row.contains(&0) && row.contains(&255), "clamping exercised");
            }
        }
    }
}
