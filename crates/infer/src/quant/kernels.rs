//! The per-layer kernels of [`super::QuantNet`]: AMX tiles, AVX-512 VNNI
//! and AVX2 ([`super::gemm_x86`]) and the portable reference with the same
//! arithmetic, the bf16 conversion of the feature rows and the fused
//! epilogue (bias, ReLU, requantisation), each in AVX-512, AVX2 and plain
//! Rust with the same bits (tested).

#[cfg(test)]
use super::AlignedBytes;
use super::{ACTIVATION_MAX, Kernel, Kind, Out, TileLayer, bf16_to_f32, f32_to_bf16};
#[cfg(target_arch = "x86_64")]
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
        assert!(
            layer.kind != Kind::F32,
            "AMX runs int8 and bf16 layers only"
        );
        let e = layer.kind.bytes();
        let lda = layer.k_pad * e;
        let k_tiles = lda / 64;
        assert!(input.len() >= rows_pad * lda);
        let out_e = match layer.out {
            Out::U8 => 1,
            Out::Bf16 => 2,
            Out::F32 | Out::F32Relu => 4,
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
                    if layer.kind == Kind::Int8 {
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

/// One layer on AVX2 (`Kernel::Avx2`), AVX-VNNI (`Kernel::AvxVnni`) or
/// AVX-512 VNNI (`Kernel::Avx512Vnni`) (the latter two for int8 layers;
/// their float layers run on AVX2): 32 x 32 blocks of
/// accumulators, then the AVX2 epilogue. `wide_f32` is scratch.
pub(super) fn layer_x86(
    layer: &TileLayer,
    input: &[u8],
    rows_pad: usize,
    output: &mut [u8],
    kernel: Kernel,
    c: &mut [u8; 4096],
    wide_f32: &mut Vec<f32>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        use super::gemm_x86 as g;
        let e = layer.kind.bytes();
        let lda = layer.k_pad * e;
        assert!(input.len() >= rows_pad * lda);
        assert!(output.len() >= rows_pad * layer.n_pad * layer.out.bytes());
        assert!(kernel != Kernel::Amx && kernel != Kernel::Portable);
        let cp = c.as_mut_ptr();
        for m0 in (0..rows_pad).step_by(32) {
            let a = &input[m0 * lda..(m0 + 32) * lda];
            // bf16 activations widened to float32 once per block: the
            // float kernel then broadcasts each from memory (one load)
            // instead of shifting it into place (four instructions), for
            // the same values and so the same sums.
            if layer.kind == Kind::Bf16 {
                wide_f32.clear();
                wide_f32.extend(
                    a.chunks_exact(2)
                        .map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16)),
                );
            }
            // Columns past n_used stay unwritten: the next layer's x86
            // kernel reads only its k_used (<= this n_used) columns.
            let k = layer.k_used;
            for n0 in (0..layer.n_used).step_by(32) {
                // SAFETY: `a` is 32 rows of lda bytes; the packed weights
                // hold n_pad / 16 groups of k_pad bytes x 16 (int8) and
                // plain_f32 k_pad x n_pad floats (n0 + 32 <= n_pad); c is
                // 4096 writable bytes, 64-byte aligned (CBlock). The
                // kernels' features were checked when the kernel was chosen
                // (Kernel::available).
                unsafe {
                    match layer.kind {
                        Kind::Int8 if kernel == Kernel::Avx512Vnni => {
                            let b0 = layer.packed[(n0 / 16) * layer.k_pad * 16..].as_ptr();
                            let b1 = layer.packed[(n0 / 16 + 1) * layer.k_pad * 16..].as_ptr();
                            g::u8i8_vnni_avx512(a.as_ptr(), lda, b0, b1, k / 4, cp as *mut i32);
                        }
                        Kind::Int8 if kernel == Kernel::AvxVnni => {
                            let b0 = layer.packed[(n0 / 16) * layer.k_pad * 16..].as_ptr();
                            let b1 = layer.packed[(n0 / 16 + 1) * layer.k_pad * 16..].as_ptr();
                            g::u8i8_avxvnni(a.as_ptr(), lda, b0, b1, k / 4, cp as *mut i32);
                        }
                        Kind::Int8 => {
                            // Activations are u7 (ACTIVATION_MAX): every
                            // epilogue writing them clamps there.
                            let b0 = layer.packed[(n0 / 16) * layer.k_pad * 16..].as_ptr();
                            let b1 = layer.packed[(n0 / 16 + 1) * layer.k_pad * 16..].as_ptr();
                            g::u7i8_avx2(a.as_ptr(), lda, b0, b1, k / 4, cp as *mut i32);
                        }
                        Kind::Bf16 => g::float_block_avx2::<false>(
                            wide_f32.as_ptr() as *const u8,
                            layer.k_pad,
                            layer.plain_f32[n0..].as_ptr(),
                            layer.n_pad,
                            k,
                            cp as *mut f32,
                        ),
                        Kind::F32 => g::float_block_avx2::<false>(
                            a.as_ptr(),
                            layer.k_pad,
                            layer.plain_f32[n0..].as_ptr(),
                            layer.n_pad,
                            k,
                            cp as *mut f32,
                        ),
                    }
                    epilogue_avx2(layer, c, m0, n0, output);
                }
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (layer, input, rows_pad, output, kernel, c, wide_f32);
        unreachable!("the x86 kernels exist only on x86_64");
    }
}

/// A layer's i8 weights packed for rten-gemm's kernel.
#[derive(Clone)]
pub(super) struct RtenB(rten_gemm::PackedBMatrix<i8>);

impl std::fmt::Debug for RtenB {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RtenB(packed)")
    }
}

/// The one rten-gemm executor (its kernel chosen once, at first use, by
/// rten-gemm's own CPU detection). Leaked: it is `Sync` but not `Send`,
/// which a `OnceLock` of it would need; a reference to it is both.
fn rten_executor() -> &'static rten_gemm::GemmExecutor<u8, i8, i32> {
    type Executor = rten_gemm::GemmExecutor<u8, i8, i32>;
    static EXECUTOR: std::sync::OnceLock<&'static Executor> = std::sync::OnceLock::new();
    EXECUTOR.get_or_init(|| Box::leak(Box::new(Executor::default())))
}

/// The name of the kernel rten-gemm runs on this CPU.
pub(super) fn rten_kernel_name() -> &'static str {
    rten_executor().kernel_name()
}

/// One int8 layer through rten-gemm (`Kernel::RtenGemm`): the exact i32
/// sums of all `rows_pad` rows into `acc` (row-major), then the portable
/// epilogue per 32 x 32 block, so the portable kernel's bits. rten-gemm's
/// sums are exact: its aarch64 kernels widen or use `udot` (no saturation,
/// `may_saturate()` false), and its AVX2 kernel's `vpmaddubsw` pair sums
/// cannot saturate on u7 activations (`ACTIVATION_MAX`).
pub(super) fn layer_rten(
    layer: &TileLayer,
    input: &[u8],
    rows_pad: usize,
    output: &mut [u8],
    acc: &mut Vec<i32>,
) {
    use rten_gemm::{GemmInputA, GemmInputB, GemmOptions};
    use rten_tensor::NdTensorView;
    assert_eq!(
        layer.kind,
        Kind::Int8,
        "rten-gemm runs the int8 layers only"
    );
    let (k, n) = (layer.k_pad, layer.n_pad);
    let exec = rten_executor();
    let b = layer.rten_b.get_or_init(|| {
        RtenB(exec.prepack_b(NdTensorView::from_data([k, n], &layer.plain_i8[..])))
    });
    // No zeroing: with beta 0 (the default) rten-gemm writes every output
    // without reading it.
    acc.resize(rows_pad * n, 0);
    let a = NdTensorView::from_data([rows_pad, k], &input[..rows_pad * k]);
    exec.gemm(
        acc,
        GemmInputA::Unpacked(a),
        GemmInputB::Packed(&b.0),
        GemmOptions::default(),
    )
    .expect("rten-gemm: the shapes of a layer agree by construction");
    let mut c = [0u8; 4096];
    for m0 in (0..rows_pad).step_by(32) {
        for n0 in (0..n).step_by(32) {
            for r in 0..32 {
                let sums = &acc[(m0 + r) * n + n0..][..32];
                for (j, v) in sums.iter().enumerate() {
                    c[(r * 32 + j) * 4..][..4].copy_from_slice(&v.to_le_bytes());
                }
            }
            epilogue_scalar(layer, &c, m0, n0, output);
        }
    }
}

/// One layer in plain Rust, the reference of every other kernel: the
/// accumulators of each 32 x 32 block are computed exactly (i32) for int8,
/// in float32 in increasing `k` for bf16 (products exact, so as a fused
/// multiply-add) and with fused multiply-adds for f32, then the same
/// epilogue runs.
pub(super) fn layer_portable(layer: &TileLayer, input: &[u8], rows_pad: usize, output: &mut [u8]) {
    let e = layer.kind.bytes();
    let k = layer.k_pad;
    let mut c = [0u8; 4096];
    let mut acc_i = vec![0i32; 32 * layer.n_pad];
    let mut acc_f = vec![0.0f32; 32 * layer.n_pad];
    for m0 in (0..rows_pad).step_by(32) {
        match layer.kind {
            Kind::Int8 => {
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
            Kind::Bf16 | Kind::F32 => {
                acc_f.fill(0.0);
                for r in 0..32 {
                    let row = &input[(m0 + r) * k * e..(m0 + r + 1) * k * e];
                    let acc = &mut acc_f[r * layer.n_pad..(r + 1) * layer.n_pad];
                    for kk in 0..k {
                        let w = &layer.plain_f32[kk * layer.n_pad..(kk + 1) * layer.n_pad];
                        if layer.kind == Kind::Bf16 {
                            let a = bf16_to_f32(u16::from_le_bytes([row[2 * kk], row[2 * kk + 1]]));
                            if a == 0.0 {
                                continue;
                            }
                            for (s, &wv) in acc.iter_mut().zip(w) {
                                *s += a * wv;
                            }
                        } else {
                            let a = f32::from_le_bytes(row[4 * kk..4 * kk + 4].try_into().unwrap());
                            if a == 0.0 {
                                continue;
                            }
                            for (s, &wv) in acc.iter_mut().zip(w) {
                                *s = a.mul_add(wv, *s);
                            }
                        }
                    }
                }
            }
        }
        for n0 in (0..layer.n_pad).step_by(32) {
            for r in 0..32 {
                for j in 0..32 {
                    let v = match layer.kind {
                        Kind::Int8 => acc_i[r * layer.n_pad + n0 + j].to_le_bytes(),
                        Kind::Bf16 | Kind::F32 => acc_f[r * layer.n_pad + n0 + j].to_le_bytes(),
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
    #[cfg(target_arch = "x86_64")]
    let done = match kernel {
        // SAFETY: Kernel::Amx implies AVX-512 F/BW/VL/BF16 (amx::support()).
        Kernel::Amx => unsafe { to_bf16_avx512(src, out) },
        Kernel::Avx2 | Kernel::AvxVnni | Kernel::Avx512Vnni => {
            // SAFETY: these kernels are only chosen on CPUs with AVX2
            // (Kernel::available).
            unsafe { to_bf16_avx2(src, out) }
        }
        Kernel::RtenGemm | Kernel::Portable => 0,
    };
    // Elsewhere only the portable conversion exists.
    #[cfg(not(target_arch = "x86_64"))]
    let done = {
        let _ = kernel;
        0
    };
    for (c, &v) in src.iter().enumerate().skip(done) {
        out[2 * c..2 * c + 2].copy_from_slice(&f32_to_bf16(v).to_le_bytes());
    }
    out[2 * src.len()..].fill(0);
}

/// The whole 16-lane part of [`to_bf16_row`]; returns how many it did.
/// `vcvtneps2bf16` rounds to nearest even and flushes subnormals to zero,
/// as [`f32_to_bf16`] does.
///
/// # Safety
/// The CPU must have AVX-512 F, BW, VL and BF16.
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

/// float32 to bf16 bits (as [`f32_to_bf16`]) of 8 lanes, in the low 16
/// bits of each 32-bit lane.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn bf16_bits_avx2(v: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256i {
    use std::arch::x86_64::*;
    let bits = _mm256_castps_si256(v);
    let high = _mm256_srli_epi32::<16>(bits);
    // Round to nearest even.
    let odd = _mm256_and_si256(high, _mm256_set1_epi32(1));
    let rounded = _mm256_srli_epi32::<16>(_mm256_add_epi32(
        bits,
        _mm256_add_epi32(_mm256_set1_epi32(0x7fff), odd),
    ));
    // Zero exponent (zeros, subnormals): the sign alone.
    let exp = _mm256_and_si256(bits, _mm256_set1_epi32(0x7f80_0000));
    let tiny = _mm256_cmpeq_epi32(exp, _mm256_setzero_si256());
    let sign = _mm256_and_si256(high, _mm256_set1_epi32(0x8000));
    let r = _mm256_blendv_epi8(rounded, sign, tiny);
    // NaN: quieted, not rounded.
    let nan = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_UNORD_Q>(v, v));
    let quiet = _mm256_or_si256(high, _mm256_set1_epi32(0x40));
    _mm256_blendv_epi8(r, quiet, nan)
}

/// 16 float32 lanes (two vectors) as 16 bf16 (one 256-bit store's worth).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn bf16_pack_avx2(
    a: std::arch::x86_64::__m256,
    b: std::arch::x86_64::__m256,
) -> std::arch::x86_64::__m256i {
    use std::arch::x86_64::*;
    // packus works within 128-bit lanes: a0 b0 a1 b1, reordered to a0 a1 b0 b1.
    let p = _mm256_packus_epi32(bf16_bits_avx2(a), bf16_bits_avx2(b));
    _mm256_permute4x64_epi64::<0b11_01_10_00>(p)
}

/// The whole 16-lane part of [`to_bf16_row`] with AVX2; returns how many it
/// did.
///
/// # Safety
/// The CPU must have AVX2 (the `avx2` tier, `p2net_cpu`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn to_bf16_avx2(src: &[f32], out: &mut [u8]) -> usize {
    use std::arch::x86_64::*;
    let n = src.len().min(out.len() / 2) / 16 * 16;
    // SAFETY: every access is below n floats of src and 2n bytes of out.
    unsafe {
        for i in (0..n).step_by(16) {
            let a = _mm256_loadu_ps(src.as_ptr().add(i));
            let b = _mm256_loadu_ps(src.as_ptr().add(i + 8));
            let p = bf16_pack_avx2(a, b);
            _mm256_storeu_si256(out.as_mut_ptr().add(2 * i) as *mut __m256i, p);
        }
    }
    n
}

/// [`epilogue_scalar`] with AVX2 and FMA: the same operations (fused
/// multiply-add, clamp, round to nearest even), so the same bits.
///
/// # Safety
/// AVX2 and FMA present; `output` holds rows `m0..m0 + 32` of `n_pad`
/// elements of the layer's output kind, `n0 + 32 <= n_pad`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn epilogue_avx2(
    layer: &TileLayer,
    c: &[u8; 4096],
    m0: usize,
    n0: usize,
    output: &mut [u8],
) {
    use std::arch::x86_64::*;
    let n_pad = layer.n_pad;
    // SAFETY: (whole body) all pointers stay within c (4096 bytes),
    // layer.mul/add (n_pad >= n0 + 32) and output (asserted by the caller).
    unsafe {
        let zero = _mm256_setzero_ps();
        let top = _mm256_set1_ps(ACTIVATION_MAX as f32);
        let mul: [__m256; 4] =
            std::array::from_fn(|q| _mm256_loadu_ps(layer.mul.as_ptr().add(n0 + 8 * q)));
        let add: [__m256; 4] =
            std::array::from_fn(|q| _mm256_loadu_ps(layer.add.as_ptr().add(n0 + 8 * q)));
        for r in 0..32 {
            let v: [__m256; 4] = std::array::from_fn(|q| {
                let src = c.as_ptr().add((r * 32 + 8 * q) * 4);
                let acc = match layer.kind {
                    Kind::Int8 => _mm256_cvtepi32_ps(_mm256_loadu_si256(src as *const __m256i)),
                    Kind::Bf16 | Kind::F32 => _mm256_loadu_ps(src as *const f32),
                };
                _mm256_fmadd_ps(acc, mul[q], add[q])
            });
            let at = (m0 + r) * n_pad + n0;
            match layer.out {
                Out::U8 => {
                    // max(v, 0) turns NaN into 0, as the scalar clamp and
                    // cast do; clamped first, so no conversion overflows.
                    let i =
                        v.map(|v| _mm256_cvtps_epi32(_mm256_min_ps(_mm256_max_ps(v, zero), top)));
                    // 32 values in 0..=127: packs within 128-bit lanes, then
                    // the lanes put back in order.
                    let w01 = _mm256_packus_epi32(i[0], i[1]);
                    let w23 = _mm256_packus_epi32(i[2], i[3]);
                    let b = _mm256_packus_epi16(w01, w23);
                    let b =
                        _mm256_permutevar8x32_epi32(b, _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7));
                    _mm256_storeu_si256(output.as_mut_ptr().add(at) as *mut __m256i, b);
                }
                Out::Bf16 => {
                    for h in 0..2 {
                        let a = _mm256_max_ps(v[2 * h], zero);
                        let b = _mm256_max_ps(v[2 * h + 1], zero);
                        let p = bf16_pack_avx2(a, b);
                        let dst = output.as_mut_ptr().add((at + 16 * h) * 2);
                        _mm256_storeu_si256(dst as *mut __m256i, p);
                    }
                }
                Out::F32 | Out::F32Relu => {
                    for (q, v) in v.iter().enumerate() {
                        let v = if layer.out == Out::F32Relu {
                            _mm256_max_ps(*v, zero)
                        } else {
                            *v
                        };
                        _mm256_storeu_ps(output.as_mut_ptr().add((at + 8 * q) * 4) as *mut f32, v);
                    }
                }
            }
        }
    }
}

/// Writes one 32 x 32 block of accumulators `c` (row-major, 4 bytes each)
/// at rows `m0..m0+32`, columns `n0..n0+32` of `output` (AMX's: it
/// exists on x86 only).
#[cfg(target_arch = "x86_64")]
fn epilogue(layer: &TileLayer, c: &[u8; 4096], m0: usize, n0: usize, output: &mut [u8]) {
    // SAFETY: Kernel::Amx implies AVX-512 F/BW/VL (and BF16 for bf16),
    // checked by amx::support().
    unsafe { epilogue_avx512(layer, c, m0, n0, output) }
}

/// [`epilogue`] with AVX-512.
///
/// # Safety
/// The CPU must have AVX-512 F, BW, VL and BF16 (implied by AMX,
/// `amx::support`).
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
    // SAFETY: (whole body) all pointers stay within c (4096 bytes),
    // layer.mul/add (n_pad >= n0 + 32) and output (rows_pad x n_pad
    // elements, asserted by the caller).
    unsafe {
        let zero = _mm512_setzero_ps();
        let top = _mm512_set1_ps(ACTIVATION_MAX as f32);
        for half in 0..2 {
            let j = n0 + 16 * half;
            let mul = _mm512_loadu_ps(layer.mul.as_ptr().add(j));
            let add = _mm512_loadu_ps(layer.add.as_ptr().add(j));
            for r in 0..32 {
                let src = c.as_ptr().add((r * 32 + 16 * half) * 4);
                let acc = match layer.kind {
                    Kind::Int8 => _mm512_cvtepi32_ps(_mm512_loadu_si512(src as *const _)),
                    Kind::Bf16 | Kind::F32 => _mm512_loadu_ps(src as *const f32),
                };
                let v = _mm512_fmadd_ps(acc, mul, add);
                let at = (m0 + r) * n_pad + j;
                match layer.out {
                    Out::U8 => {
                        // Clamped (max first: NaN becomes 0, as the scalar
                        // clamp and cast do), rounded, narrowed.
                        let v = _mm512_min_ps(_mm512_max_ps(v, zero), top);
                        let i = _mm512_cvtps_epi32(v);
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
                    Out::F32Relu => {
                        let v = _mm512_max_ps(v, zero);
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
                Kind::Int8 => i32::from_le_bytes(raw) as f32,
                Kind::Bf16 | Kind::F32 => f32::from_le_bytes(raw),
            };
            let v = acc.mul_add(layer.mul[j], layer.add[j]);
            let at = (m0 + r) * n_pad + j;
            match layer.out {
                Out::U8 => output[at] = v.clamp(0.0, ACTIVATION_MAX as f32).round_ties_even() as u8,
                Out::Bf16 => {
                    let b = f32_to_bf16(v.max(0.0)).to_le_bytes();
                    output[at * 2..at * 2 + 2].copy_from_slice(&b);
                }
                Out::F32 => output[at * 4..at * 4 + 4].copy_from_slice(&v.to_le_bytes()),
                Out::F32Relu => {
                    output[at * 4..at * 4 + 4].copy_from_slice(&v.max(0.0).to_le_bytes());
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use p2net_cpu::CpuTier;
    use p2net_testkit::tier_or_skip;

    fn bf16_row_cases() -> Vec<f32> {
        let mut src: Vec<f32> = vec![
            f32::from_bits(1),
            -f32::from_bits(0x7fffff),
            f32::MIN_POSITIVE,
            -0.0,
            1.0 + 1.0 / 256.0,
            1.0 + 3.0 / 256.0,
            f32::MAX,
            -1e-30,
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -f32::MAX,
            0.0,
            -(1.0 + 1.0 / 256.0),
            f32::from_bits(0x7f80_0001),
        ];
        src.extend((0..63).map(|i| (i as f32 - 31.0) * 0.173_f32.powi(i % 7)));
        src
    }

    /// The vectorised conversions of a feature row give the scalar bits,
    /// subnormals, ties, NaN and signed zeros included, on every tier.
    #[test]
    fn bf16_rows_vectorized_equal_scalar() {
        let src = bf16_row_cases();
        let width = 2 * 96;
        let mut slow = vec![0x55u8; width];
        to_bf16_row(&src, &mut slow, Kernel::Portable);
        for (tier, kernel) in [(CpuTier::Avx2, Kernel::Avx2), (CpuTier::Amx, Kernel::Amx)] {
            let name = format!("quant::kernels::bf16_rows_vectorized_equal_scalar[{tier}]");
            if tier_or_skip(tier, &name).is_none() {
                continue;
            }
            let mut fast = vec![0xaau8; width];
            to_bf16_row(&src, &mut fast, kernel);
            assert_eq!(fast, slow, "{kernel:?}");
        }
    }

    fn epilogue_cases() -> Vec<(Kind, Out)> {
        vec![
            (Kind::Int8, Out::U8),
            (Kind::Int8, Out::F32),
            (Kind::Int8, Out::Bf16),
            (Kind::Bf16, Out::Bf16),
            (Kind::Bf16, Out::U8),
            (Kind::F32, Out::F32Relu),
            (Kind::F32, Out::F32),
            (Kind::F32, Out::U8),
        ]
    }

    /// A layer of `kind` writing `out`, 64 columns, and a block of
    /// accumulators far outside the u8 range, with ties and NaN.
    fn epilogue_layer(kind: Kind, out: Out) -> (TileLayer, [u8; 4096]) {
        let n_pad = 64;
        let mul: Vec<f32> = (0..n_pad).map(|j| 0.5 + 0.37 * j as f32).collect();
        let add: Vec<f32> = (0..n_pad).map(|j| j as f32 * 3.0 - 90.0).collect();
        let layer = TileLayer {
            kind,
            k_pad: 64,
            n_pad,
            k_used: 64,
            n_used: n_pad,
            packed: AlignedBytes::zeroed(0),
            plain_i8: Vec::new(),
            plain_f32: Vec::new(),
            mul,
            add,
            out,
            rten_b: Default::default(),
        };
        let mut c = [0u8; 4096];
        for (i, v) in c.chunks_exact_mut(4).enumerate() {
            let x = (i as i32 - 512) * 7;
            let bytes = match kind {
                // A few accumulators whose result overflows i32 when
                // converted: they must saturate to ACTIVATION_MAX.
                Kind::Int8 if i % 61 == 0 => (i32::MAX - i as i32).to_le_bytes(),
                Kind::Int8 => x.to_le_bytes(),
                // Halves give rounding ties; every 97th is NaN.
                _ if i % 97 == 0 => f32::NAN.to_le_bytes(),
                _ if i % 89 == 0 => 3e38f32.to_le_bytes(),
                _ => (x as f32 * 0.5).to_le_bytes(),
            };
            v.copy_from_slice(&bytes);
        }
        (layer, c)
    }

    /// The AVX2 and AVX-512 epilogues write the scalar one's bits for every
    /// output kind, accumulators far outside the u8 range, ties and NaN
    /// included.
    #[test]
    fn epilogue_vectorized_equals_scalar() {
        for tier in [CpuTier::Avx2, CpuTier::Amx] {
            let name = format!("quant::kernels::epilogue_vectorized_equals_scalar[{tier}]");
            if tier_or_skip(tier, &name).is_none() {
                continue;
            }
            for (kind, out) in epilogue_cases() {
                if tier == CpuTier::Amx && kind == Kind::F32 {
                    continue;
                }
                let (layer, c) = epilogue_layer(kind, out);
                let n_pad = layer.n_pad;
                let bytes = 32 * n_pad * 4;
                // Off x86 no tier runs here (tier_or_skip), so `fast` stays unwritten.
                #[cfg_attr(not(target_arch = "x86_64"), allow(unused_mut))]
                let (mut fast, mut slow) = (vec![0xaau8; bytes], vec![0x55u8; bytes]);
                for n0 in [0, 32] {
                    #[cfg(target_arch = "x86_64")]
                    match tier {
                        // SAFETY: tier_or_skip found AVX2 and FMA.
                        CpuTier::Avx2 => unsafe { epilogue_avx2(&layer, &c, 0, n0, &mut fast) },
                        // SAFETY: the AMX tier implies AVX-512 F/BW/VL/BF16.
                        _ => unsafe { epilogue_avx512(&layer, &c, 0, n0, &mut fast) },
                    }
                    epilogue_scalar(&layer, &c, 0, n0, &mut slow);
                }
                let e = out.bytes();
                assert_eq!(
                    fast[..32 * n_pad * e],
                    slow[..32 * n_pad * e],
                    "{tier}: {kind:?} -> {out:?}"
                );
                if out == Out::U8 {
                    let row = &slow[..32 * n_pad];
                    assert!(
                        row.contains(&0) && row.contains(&ACTIVATION_MAX),
                        "clamping exercised"
                    );
                    assert!(row.iter().all(|&v| v <= ACTIVATION_MAX), "u7 activations");
                }
            }
        }
    }

    /// An int8 layer at the edge of `vpmaddubsw`'s i16 pair sums: u7
    /// activations of 127 against weights of +127 and -127 in whole
    /// columns (pair sums of +-32,258, the largest u7 x i8 has; column sums
    /// far beyond i16), and mixtures: every x86 kernel and rten-gemm's
    /// give the portable kernel's accumulators and outputs bit for bit.
    #[test]
    fn int8_layer_largest_pair_sums_equal_scalar() {
        let (k_pad, n_pad, rows) = (192usize, 64usize, 64usize);
        let mut plain = vec![0i8; k_pad * n_pad];
        for k in 0..k_pad {
            for n in 0..n_pad {
                plain[k * n_pad + n] = match (k + n) % 5 {
                    0 | 1 => 127,
                    2 | 3 => -127,
                    _ => ((k * 7 + n * 3) % 255) as i8,
                };
            }
        }
        // Columns 0..8 all +127, 8..16 all -127: sums far beyond i16.
        for k in 0..k_pad {
            for n in 0..16 {
                plain[k * n_pad + n] = if n < 8 { 127 } else { -127 };
            }
        }
        let bytes: Vec<u8> = plain.iter().map(|&v| v as u8).collect();
        let top = ACTIVATION_MAX;
        let mut input = vec![top; rows * k_pad];
        for (i, v) in input.iter_mut().enumerate().skip(32 * k_pad) {
            *v = match i % 7 {
                0 => 0,
                1 => 64,
                2 => 1,
                _ => top - (i % 3) as u8,
            };
        }
        for out in [Out::F32, Out::U8] {
            let layer = TileLayer {
                kind: Kind::Int8,
                k_pad,
                n_pad,
                k_used: k_pad,
                n_used: n_pad,
                packed: super::super::pack_tiles(&bytes, k_pad, n_pad, 1),
                plain_i8: plain.clone(),
                plain_f32: Vec::new(),
                // Logits: the accumulators themselves (exact in f32 here).
                mul: vec![if out == Out::F32 { 1.0 } else { 1e-4 }; n_pad],
                add: vec![0.0; n_pad],
                out,
                rten_b: Default::default(),
            };
            let size = rows * n_pad * out.bytes();
            let mut slow = vec![0x55u8; size];
            layer_portable(&layer, &input, rows, &mut slow);
            if out == Out::F32 {
                let acc = |r: usize, j: usize| {
                    f32::from_le_bytes(slow[(r * n_pad + j) * 4..][..4].try_into().unwrap())
                };
                let edge = (top as usize * 127 * k_pad) as f32;
                assert_eq!(acc(0, 0), edge, "exact sums");
                assert_eq!(acc(0, 8), -edge);
            }
            // rten-gemm (the neon tier's int8) runs anywhere: here through
            // its x86 kernels, whose AVX2 one is `vpmaddubsw` too.
            let mut rten = vec![0xaau8; size];
            layer_rten(&layer, &input, rows, &mut rten, &mut Vec::new());
            assert_eq!(rten, slow, "rten-gemm, {out:?}");
            let variants = [
                (CpuTier::Avx2, Kernel::Avx2, "avx2"),
                (CpuTier::Avx2, Kernel::AvxVnni, "avx-vnni"),
                (CpuTier::Avx512, Kernel::Avx512Vnni, "avx512 vnni"),
            ];
            for (tier, kernel, what) in variants {
                let name = format!("quant::kernels::int8_layer_largest_pair_sums[{what}]");
                if tier_or_skip(tier, &name).is_none() {
                    continue;
                }
                if !kernel.available(super::super::Reduced::Int8) {
                    let why = format!("this CPU has no {}", kernel.name());
                    p2net_testkit::skip(p2net_testkit::Group::CpuTier, &name, &why);
                    continue;
                }
                let mut fast = vec![0xaau8; size];
                let (mut c, mut wide_f32) = ([0u8; 4096], Vec::new());
                layer_x86(
                    &layer,
                    &input,
                    rows,
                    &mut fast,
                    kernel,
                    &mut c,
                    &mut wide_f32,
                );
                assert_eq!(fast, slow, "{what}, {out:?}");
            }
        }
    }
}
