//! Reduced-precision P²Net inference: int8 and bf16 forms of a
//! [`FoldedNet`], run with Intel AMX tiles, AVX-512 VNNI or AVX2 by the CPU's
//! tier (`p2net_cpu`, `P2NET_CPU`), and with a portable (slow, same
//! arithmetic) reference kernel anywhere.
//!
//! **int8.** The first layer runs in bf16 with float32 sums (1 % of the
//! multiply-adds; its inputs are signed offsets and distances of very
//! different ranges, which bf16's relative precision keeps and a single
//! int8 scale would not); its epilogue writes u8 activations of 7 bits
//! ([`ACTIVATION_MAX`]: exact `vpmaddubsw` on AVX2). Every later
//! layer multiplies u8 activations by i8 weights into i32 (exact), then
//! requantises in one fused step: `u8 = clamp(round(acc * mul[j] +
//! add[j]), 0, 127)`, which is bias, ReLU and the next layer's scale
//! together. Activations get one scale per channel, from the channel's
//! largest value on calibration features ([`ActivationRanges`], made by
//! `p2net calibrate`); the input scales are folded into the next layer's
//! weights before those are quantised with one scale per output column, so
//! per-channel activation scales cost nothing at run time. The last layer
//! dequantises to float32 logits. Integer products are exact and the
//! epilogue is one fused multiply-add and a round-to-nearest-even, so the
//! AMX and the portable kernels differ only where the bf16 first layer's
//! float32 sums (added in another order) round to another u8 (tested).
//! The AVX2 and AVX-512 VNNI kernels add the first layer's sums in the
//! portable kernel's order, so their int8 logits are the portable ones bit
//! for bit (tested, activations of 127 against weights of ±127 included:
//! `vpmaddubsw`'s largest pair sums, see `gemm_x86`).
//!
//! **The near-tie recheck** runs in bf16 on AMX and in float32 elsewhere
//! (no bf16 hardware): a float32 twin of the network with fused
//! multiply-adds in a fixed order, the same bits on the portable and the
//! AVX2 kernels.
//! The first layer was float32 (`gemm`) before: 15 % of the int8 network's
//! time (perf), for 1 % of its work.
//!
//! **bf16.** Every layer takes bf16 activations and weights with float32
//! accumulation; bias and ReLU in float32, then rounded to bf16 (nearest
//! even). Needs no calibration.
//!
//! Rows go through the network in blocks of [`QuantNet::BLOCK_ROWS`] (all
//! layers of a block while its activations stay in L2), blocks spread over
//! the rayon threads, as in the float32 host path.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::amx;
use crate::error::{ModelError, Result};
use crate::folded::{FoldedLayer, FoldedNet};
use crate::head::ScoreHead;

mod aligned;
#[cfg(target_arch = "x86_64")]
mod gemm_x86;
mod kernels;
use aligned::AlignedBytes;
use kernels::{layer_amx, layer_portable, layer_rten, layer_x86, to_bf16_row};

pub use p2net_cpu::CpuTier;

/// The largest int8 activation: u7, not u8, on every tier. With 7 bits,
/// AVX2's `vpmaddubsw` pair sums cannot saturate (see `gemm_x86`), so
/// that kernel is exact and 1.2-1.4x faster than the exact u8 forms
/// (AMD EPYC, Zen 3); every tier quantises alike, so they agree bit for
/// bit. Calibrations from before record it as absent
/// ([`crate::Calibration::int8_activation_max`]).
pub const ACTIVATION_MAX: u8 = 127;

/// A reduced precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Reduced {
    Bf16,
    Int8,
}

impl Reduced {
    pub fn name(self) -> &'static str {
        match self {
            Reduced::Bf16 => "bf16",
            Reduced::Int8 => "int8",
        }
    }
}

/// Which kernel runs the reduced-precision layers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// Intel AMX tiles (`tdpbusd` / `tdpbf16ps`).
    Amx,
    /// AVX-512 VNNI (`vpdpbusd`) for the int8 layers, AVX2 for the float
    /// ones.
    Avx512Vnni,
    /// AVX-VNNI (`vpdpbusd` on 256-bit registers, VEX) for the int8
    /// layers, AVX2 for the float ones: the `avx2` tier on CPUs that have it
    /// (Alder Lake and later, Zen 5).
    AvxVnni,
    /// AVX2 and FMA (`vpmaddubsw` for int8, `vfmadd` for float).
    Avx2,
    /// rten-gemm's u8 x i8 kernels (its own dispatch: NEON, dot product or
    /// i8mm on aarch64) for the int8 layers, the portable kernel for the
    /// float ones: the `neon` tier's int8. Runs on any CPU (on x86 through
    /// rten-gemm's x86 kernels, which is how it is tested here).
    RtenGemm,
    /// Plain Rust, the reference of the others (any CPU; slow).
    Portable,
}

impl Kernel {
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Amx => "AMX",
            Kernel::Avx512Vnni => "AVX-512 VNNI",
            Kernel::AvxVnni => "AVX-VNNI",
            Kernel::Avx2 => "AVX2",
            Kernel::RtenGemm => "rten-gemm",
            Kernel::Portable => "portable",
        }
    }

    /// [`Kernel::name`] for the user; rten-gemm's with the kernel of its own
    /// that its CPU detection chose (`rten-gemm aarch64-u8i8i32-i8mm`).
    pub fn describe(self) -> String {
        match self {
            Kernel::RtenGemm => format!("rten-gemm {}", kernels::rten_kernel_name()),
            other => other.name().to_string(),
        }
    }

    /// Whether this CPU (whatever `P2NET_CPU` says) runs the kernel for
    /// `precision`.
    pub fn available(self, precision: Reduced) -> bool {
        match self {
            Kernel::Amx => Self::amx_available(precision),
            Kernel::Avx512Vnni => CpuTier::Avx512.supported() && p2net_cpu::features().avx512vnni,
            Kernel::AvxVnni => {
                CpuTier::Avx2.supported()
                    && p2net_cpu::features().avxvnni
                    && precision == Reduced::Int8
            }
            Kernel::Avx2 => CpuTier::Avx2.supported(),
            Kernel::RtenGemm => precision == Reduced::Int8,
            Kernel::Portable => true,
        }
    }

    /// The fastest kernel of `tier` for `precision` on this CPU: bf16
    /// only on AMX (elsewhere it runs in float32 arithmetic on AVX2);
    /// AVX-512 VNNI for int8 where the CPU has it, else AVX-VNNI where it
    /// has that, else AVX2; rten-gemm for int8 on `neon`.
    pub fn for_tier(tier: CpuTier, precision: Reduced) -> Kernel {
        let amx = tier >= CpuTier::Amx && Self::amx_available(precision);
        let vnni = tier >= CpuTier::Avx512 && Kernel::Avx512Vnni.available(precision);
        if amx {
            Kernel::Amx
        } else if vnni && precision == Reduced::Int8 {
            Kernel::Avx512Vnni
        } else if tier >= CpuTier::Avx2 && Kernel::AvxVnni.available(precision) {
            Kernel::AvxVnni
        } else if tier >= CpuTier::Avx2 && CpuTier::Avx2.supported() {
            Kernel::Avx2
        } else if tier == CpuTier::Neon && precision == Reduced::Int8 {
            Kernel::RtenGemm
        } else {
            Kernel::Portable
        }
    }

    /// Whether this CPU (and OS) can run `precision` on AMX. Setting the
    /// environment variable `P2NET_NO_AMX` (to anything) says no, as a CPU
    /// without AMX would.
    pub fn amx_available(precision: Reduced) -> bool {
        if std::env::var_os("P2NET_NO_AMX").is_some() {
            return false;
        }
        let s = amx::support();
        match precision {
            Reduced::Int8 => s.int8,
            Reduced::Bf16 => s.bf16,
        }
    }

    /// The kernel of the tier this process runs (`p2net_cpu::selected`:
    /// `P2NET_CPU` honoured; the native tier where it was refused, which
    /// the programs report before they get here).
    pub fn best(precision: Reduced) -> Kernel {
        Self::for_tier(p2net_cpu::selected_or_native(), precision)
    }
}

/// The largest value of every hidden layer's (post-ReLU) output channel on
/// calibration features: `max[l][j]` for hidden layer `l` (0 = the first
/// layer's output), channel `j`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActivationRanges {
    pub max: Vec<Vec<f32>>,
    /// Rows the ranges were measured on.
    pub rows: u64,
}

impl ActivationRanges {
    /// Ranges of zero, of the shape of `net`'s hidden layers.
    pub fn zeros(net: &FoldedNet) -> ActivationRanges {
        let layers = net.layers();
        ActivationRanges {
            max: layers[..layers.len() - 1]
                .iter()
                .map(|l| vec![0.0; l.d_out])
                .collect(),
            rows: 0,
        }
    }

    /// Widens these ranges by `features` (`n x F`) run through `net` in
    /// float32.
    pub fn observe(&mut self, net: &FoldedNet, features: &[f32], n: usize) -> Result<()> {
        let observed = net.hidden_maxima(features, n)?;
        if observed.len() != self.max.len() {
            return Err(ModelError::Input(
                "activation ranges of another network shape".into(),
            ));
        }
        for (acc, new) in self.max.iter_mut().zip(observed) {
            for (a, b) in acc.iter_mut().zip(new) {
                *a = a.max(b);
            }
        }
        self.rows += n as u64;
        Ok(())
    }

    fn check(&self, net: &FoldedNet) -> Result<()> {
        let layers = net.layers();
        let fits = self.max.len() + 1 == layers.len()
            && self.max.iter().zip(layers).all(|(m, l)| m.len() == l.d_out);
        let finite = self
            .max
            .iter()
            .flatten()
            .all(|v| v.is_finite() && *v >= 0.0);
        if !fits {
            return Err(ModelError::Input(
                "calibration ranges do not fit the network's layer widths".into(),
            ));
        }
        if !finite {
            return Err(ModelError::Input(
                "calibration ranges hold a negative or non-finite value".into(),
            ));
        }
        Ok(())
    }
}

/// Per-channel u7 scales of one hidden layer's output: `max / 127`; a
/// channel never seen above zero borrows the layer's median scale, so that a
/// value it does take at run time is not saturated at a tiny scale.
fn channel_scales(max: &[f32]) -> Vec<f32> {
    let mut live: Vec<f32> = max.iter().copied().filter(|&m| m > 0.0).collect();
    live.sort_by(f32::total_cmp);
    let top = ACTIVATION_MAX as f32;
    let fallback = live.get(live.len() / 2).copied().unwrap_or(1.0) / top;
    max.iter()
        .map(|&m| if m > 0.0 { m / top } else { fallback })
        .collect()
}

fn round_up(v: usize, to: usize) -> usize {
    v.div_ceil(to) * to
}

/// What a layer's epilogue writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Out {
    /// u8 activations (int8 hidden layers).
    U8,
    /// bf16 activations after ReLU (bf16 hidden layers).
    Bf16,
    /// float32 logits (the last layer).
    F32,
    /// float32 activations after ReLU (the float32 recheck's hidden layers).
    F32Relu,
}

impl Out {
    // Used by the x86 kernels and the tests only.
    #[cfg_attr(not(any(target_arch = "x86_64", test)), allow(dead_code))]
    fn bytes(self) -> usize {
        match self {
            Out::U8 => 1,
            Out::Bf16 => 2,
            Out::F32 | Out::F32Relu => 4,
        }
    }
}

/// The element type of a layer's input and weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// u8 activations, i8 weights, i32 sums.
    Int8,
    /// bf16 activations and weights, float32 sums.
    Bf16,
    /// float32 activations and weights (the recheck without bf16 hardware).
    F32,
}

impl Kind {
    /// Bytes of one input element.
    fn bytes(self) -> usize {
        match self {
            Kind::Int8 => 1,
            Kind::Bf16 => 2,
            Kind::F32 => 4,
        }
    }
}

/// One AMX layer: weights packed as B tiles, and the epilogue
/// `out = acc * mul[j] + add[j]` (then ReLU / rounding by `out`).
#[derive(Clone, Debug)]
struct TileLayer {
    /// The element type of the layer's input and weights.
    kind: Kind,
    /// Input width padded to whole 64-byte tiles (in elements).
    k_pad: usize,
    /// Output width padded to 32 (a pair of 16-column tiles) or to 64 for
    /// hidden layers (the next layer's `k_pad`).
    n_pad: usize,
    /// The input columns and output columns that can be non-zero: `d_in`
    /// rounded up to 4 (a VNNI group), `d_out` to 32 (a block). The AVX2
    /// and AVX-512 kernels stop there: the rest are zero weights, whose
    /// products add nothing (a float sum from +0 is never -0, so even the
    /// bits are the same), and a width-32 hidden layer padded to 64 would
    /// be half padding. AMX runs whole tiles, the portable kernel all of
    /// `k_pad` x `n_pad`.
    // Read by the x86 kernels only (elsewhere the portable kernel runs).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    k_used: usize,
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    n_used: usize,
    /// `[n_pad / 16][k_tiles][16 rows][64 bytes]` (int8 and bf16).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    packed: AlignedBytes,
    /// The same weights row-major `[k_pad][n_pad]`: i8 (int8), or float32
    /// (bf16: the bf16 values), for the portable and AVX2 kernels.
    plain_i8: Vec<i8>,
    plain_f32: Vec<f32>,
    mul: Vec<f32>,
    add: Vec<f32>,
    out: Out,
    /// int8: `plain_i8` packed for [`Kernel::RtenGemm`], on first use.
    rten_b: std::sync::OnceLock<kernels::RtenB>,
}

/// P²Net in int8 or bf16.
#[derive(Clone, Debug)]
pub struct QuantNet {
    precision: Reduced,
    kernel: Kernel,
    layers: Vec<TileLayer>,
    input_dim: usize,
    q: usize,
    /// int8: the bf16 (on AMX) or float32 (elsewhere) form of the same
    /// network, which runs again the rows whose two largest int8 logits lie
    /// within [`QuantNet::RECHECK_MARGIN`].
    recheck: Option<Box<QuantNet>>,
    /// int8: the float network, to make the recheck twin again for another
    /// kernel ([`QuantNet::with_kernel`]).
    source: Option<std::sync::Arc<FoldedNet>>,
    /// How the last layer's output becomes logits, as [`FoldedNet::head`].
    head: ScoreHead,
    /// The last layer's width (q, or a pool head's weights).
    output_width: usize,
}

/// float32 to bf16, rounding to nearest even (NaN stays NaN), subnormals
/// flushed to (signed) zero, as `vcvtneps2bf16` does.
pub fn f32_to_bf16(v: f32) -> u16 {
    let bits = v.to_bits();
    if v.is_nan() {
        return ((bits >> 16) | 0x40) as u16;
    }
    if v.is_subnormal() {
        return ((bits >> 16) & 0x8000) as u16;
    }
    let round = 0x7fff + ((bits >> 16) & 1);
    (bits.wrapping_add(round) >> 16) as u16
}

pub fn bf16_to_f32(v: u16) -> f32 {
    f32::from_bits((v as u32) << 16)
}

/// Packs a row-major `[k_pad][n_pad]` matrix of `e`-byte elements (given as
/// little-endian bytes) into B tiles.
fn pack_tiles(plain: &[u8], k_pad: usize, n_pad: usize, e: usize) -> AlignedBytes {
    let per_group = 4 / e; // K elements in one 4-byte group
    let k_per_tile = 64 / e;
    let k_tiles = k_pad / k_per_tile;
    let mut packed = AlignedBytes::zeroed(n_pad / 16 * k_tiles * 1024);
    for nt in 0..n_pad / 16 {
        for kt in 0..k_tiles {
            let tile = &mut packed[(nt * k_tiles + kt) * 1024..][..1024];
            for r in 0..16 {
                for n in 0..16 {
                    for i in 0..per_group {
                        let k = kt * k_per_tile + r * per_group + i;
                        let col = nt * 16 + n;
                        let src = (k * n_pad + col) * e;
                        let dst = r * 64 + n * 4 + i * e;
                        tile[dst..dst + e].copy_from_slice(&plain[src..src + e]);
                    }
                }
            }
        }
    }
    packed
}

/// A layer in bf16 with the epilogue `acc * mul[j] + add[j]` (`mul`, `add`
/// of the layer's `d_out`). The input of a later layer is the previous
/// one's output, padded to 64 columns; the `first` layer's features only to
/// whole bf16 tile rows (32).
fn bf16_layer(layer: &FoldedLayer, first: bool, mul: &[f32], add: &[f32], out: Out) -> TileLayer {
    let k_pad = round_up(layer.d_in, if first { 32 } else { 64 });
    let n_pad = match out {
        Out::F32 => round_up(layer.d_out, 32),
        Out::U8 | Out::Bf16 | Out::F32Relu => round_up(layer.d_out, 64),
    };
    let mut plain = vec![0u16; k_pad * n_pad];
    for c in 0..layer.d_in {
        for j in 0..layer.d_out {
            plain[c * n_pad + j] = f32_to_bf16(layer.weight[c * layer.d_out + j]);
        }
    }
    let plain_f32 = plain.iter().map(|&v| bf16_to_f32(v)).collect();
    let mut mul_pad = vec![0.0f32; n_pad];
    mul_pad[..layer.d_out].copy_from_slice(mul);
    let mut add_pad = vec![0.0f32; n_pad];
    add_pad[..layer.d_out].copy_from_slice(add);
    let bytes: Vec<u8> = plain.iter().flat_map(|v| v.to_le_bytes()).collect();
    TileLayer {
        kind: Kind::Bf16,
        k_pad,
        n_pad,
        k_used: round_up(layer.d_in, 4),
        n_used: round_up(layer.d_out, 32),
        packed: pack_tiles(&bytes, k_pad, n_pad, 2),
        plain_i8: Vec::new(),
        plain_f32,
        mul: mul_pad,
        add: add_pad,
        out,
        rten_b: Default::default(),
    }
}

/// A layer in float32 (the recheck without bf16 hardware): `acc + bias`,
/// ReLU on hidden layers. Inputs padded as in [`bf16_layer`] (the first
/// layer's to 8 columns).
fn f32_layer(layer: &FoldedLayer, first: bool, hidden: bool) -> TileLayer {
    let k_pad = round_up(layer.d_in, if first { 8 } else { 64 });
    let n_pad = round_up(layer.d_out, if hidden { 64 } else { 32 });
    let mut plain = vec![0.0f32; k_pad * n_pad];
    for c in 0..layer.d_in {
        plain[c * n_pad..c * n_pad + layer.d_out]
            .copy_from_slice(&layer.weight[c * layer.d_out..(c + 1) * layer.d_out]);
    }
    let mut add = vec![0.0f32; n_pad];
    add[..layer.d_out].copy_from_slice(&layer.bias);
    TileLayer {
        kind: Kind::F32,
        k_pad,
        n_pad,
        k_used: round_up(layer.d_in, 4),
        n_used: round_up(layer.d_out, 32),
        packed: AlignedBytes::zeroed(0),
        plain_i8: Vec::new(),
        plain_f32: plain,
        mul: vec![1.0; n_pad],
        add,
        out: if hidden { Out::F32Relu } else { Out::F32 },
        rten_b: Default::default(),
    }
}

impl QuantNet {
    /// Rows per block (a multiple of 32).
    pub const BLOCK_ROWS: usize = 256;

    /// int8 rows whose two largest logits differ by less than this are run
    /// again in bf16. int8's rounding moves the logits by a few hundredths,
    /// so only near ties change their argmax: on the demo's simulated 64 x
    /// 2048 bench frames int8 alone gave 98.75 % / 99.19 % of float32's
    /// labels (P²Net behind PointNet++ / PointNet), and with this margin
    /// 99.73 % / 99.79 %, rerunning 4.0 % / 2.1 % of the rows (bf16 alone:
    /// 99.92 %, at 1.8 times int8's time per row); 8-bit activations then.
    /// With 7-bit ones: the recommended network 99.966 %, the paper-width
    /// one 99.372 % (0.2 would give 99.804 % rerunning 8.4 %).
    pub const RECHECK_MARGIN: f32 = 0.1;

    /// The int8 form of `net` with activation scales from `ranges`.
    pub fn int8(net: &FoldedNet, ranges: &ActivationRanges, kernel: Kernel) -> Result<QuantNet> {
        Self::int8_except(net, ranges, &[], kernel)
    }

    /// [`QuantNet::int8`] with the layers listed in `bf16_layers` (0 =
    /// the first, always bf16) in bf16 instead: a layer before a bf16 one
    /// writes bf16 (unscaled) activations, a bf16 layer before an int8 one
    /// writes u8 at the next layer's scale, as the first layer does.
    pub fn int8_except(
        net: &FoldedNet,
        ranges: &ActivationRanges,
        bf16_layers: &[usize],
        kernel: Kernel,
    ) -> Result<QuantNet> {
        ranges.check(net)?;
        let layers = net.layers();
        let last = layers.len() - 1;
        if last == 0 {
            return Err(ModelError::Input(
                "int8 needs a network with a hidden layer".into(),
            ));
        }
        if let Some(&l) = bf16_layers.iter().find(|&&l| l > last) {
            return Err(ModelError::Input(format!(
                "layer {l} named for bf16 in a network of {} layers",
                last + 1
            )));
        }
        let is_int8 = |l: usize| l > 0 && l <= last && !bf16_layers.contains(&l);
        let scales: Vec<Vec<f32>> = ranges.max.iter().map(|m| channel_scales(m)).collect();
        let mut tiles = Vec::with_capacity(layers.len());
        for (l, layer) in layers.iter().enumerate() {
            let hidden = l < last;
            // What this layer's epilogue writes: u8 at the next layer's
            // input scale, bf16 activations, or the logits.
            let out = match (hidden, is_int8(l + 1)) {
                (false, _) => Out::F32,
                (true, true) => Out::U8,
                (true, false) => Out::Bf16,
            };
            let s_out = |j: usize| match out {
                Out::U8 => scales[l][j] as f64,
                Out::Bf16 | Out::F32 | Out::F32Relu => 1.0,
            };
            if !is_int8(l) {
                let mul: Vec<f32> = (0..layer.d_out).map(|j| 1.0 / s_out(j) as f32).collect();
                let add: Vec<f32> = layer.bias.iter().zip(&mul).map(|(b, m)| b * m).collect();
                tiles.push(bf16_layer(layer, l == 0, &mul, &add, out));
                continue;
            }
            // The input is u8 at the previous layer's scales: folded into
            // the weights before they are quantised per output column.
            let s_in = &scales[l - 1];
            let k_pad = round_up(layer.d_in, 64);
            let n_pad = if hidden {
                round_up(layer.d_out, 64)
            } else {
                round_up(layer.d_out, 32)
            };
            let mut plain = vec![0i8; k_pad * n_pad];
            let mut mul = vec![0.0f32; n_pad];
            let mut add = vec![0.0f32; n_pad];
            for j in 0..layer.d_out {
                let folded: Vec<f64> = (0..layer.d_in)
                    .map(|c| layer.weight[c * layer.d_out + j] as f64 * s_in[c] as f64)
                    .collect();
                let amax = folded.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
                let sw = if amax > 0.0 { amax / 127.0 } else { 1.0 };
                for (c, &v) in folded.iter().enumerate() {
                    plain[c * n_pad + j] = (v / sw).round_ties_even().clamp(-127.0, 127.0) as i8;
                }
                mul[j] = (sw / s_out(j)) as f32;
                add[j] = (layer.bias[j] as f64 / s_out(j)) as f32;
            }
            let bytes: Vec<u8> = plain.iter().map(|&v| v as u8).collect();
            tiles.push(TileLayer {
                kind: Kind::Int8,
                k_pad,
                n_pad,
                k_used: round_up(layer.d_in, 4),
                n_used: round_up(layer.d_out, 32),
                packed: pack_tiles(&bytes, k_pad, n_pad, 1),
                plain_i8: plain,
                plain_f32: Vec::new(),
                mul,
                add,
                out,
                rten_b: Default::default(),
            });
        }
        Ok(QuantNet {
            precision: Reduced::Int8,
            kernel,
            layers: tiles,
            input_dim: net.input_dim(),
            q: net.num_classes(),
            recheck: Some(Box::new(QuantNet::recheck_twin(net, kernel))),
            source: Some(std::sync::Arc::new(net.clone())),
            head: net.head().clone(),
            output_width: net.output_width(),
        })
    }

    /// The same network without the recheck of near ties (int8 on every
    /// row; for comparisons and tests).
    pub fn without_recheck(mut self) -> QuantNet {
        self.recheck = None;
        self.source = None;
        self
    }

    /// The recheck of an int8 network on `kernel`: bf16 on AMX, float32
    /// elsewhere (no bf16 hardware).
    fn recheck_twin(net: &FoldedNet, kernel: Kernel) -> QuantNet {
        let mut twin = QuantNet::bf16(net, kernel);
        if kernel != Kernel::Amx {
            let layers = net.layers();
            let last = layers.len() - 1;
            twin.layers = layers
                .iter()
                .enumerate()
                .map(|(l, layer)| f32_layer(layer, l == 0, l < last))
                .collect();
        }
        twin
    }

    /// The network the near ties are run again in (bf16 on AMX, float32
    /// elsewhere), if any.
    pub fn recheck_net(&self) -> Option<&QuantNet> {
        self.recheck.as_deref()
    }

    /// What the near ties are run again in: "bf16", "fp32", or `None`
    /// (no recheck).
    pub fn recheck_precision(&self) -> Option<&'static str> {
        let twin = self.recheck.as_ref()?;
        Some(match twin.layers[0].kind {
            Kind::F32 => "fp32",
            _ => "bf16",
        })
    }

    /// The bf16 form of `net`.
    pub fn bf16(net: &FoldedNet, kernel: Kernel) -> QuantNet {
        let layers = net.layers();
        let last = layers.len() - 1;
        let tiles = layers
            .iter()
            .enumerate()
            .map(|(l, layer)| {
                let out = if l < last { Out::Bf16 } else { Out::F32 };
                bf16_layer(layer, l == 0, &vec![1.0; layer.d_out], &layer.bias, out)
            })
            .collect();
        QuantNet {
            precision: Reduced::Bf16,
            kernel,
            layers: tiles,
            input_dim: net.input_dim(),
            q: net.num_classes(),
            recheck: None,
            source: None,
            head: net.head().clone(),
            output_width: net.output_width(),
        }
    }

    pub fn precision(&self) -> Reduced {
        self.precision
    }

    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// The same network on another kernel (for comparisons and tests).
    pub fn with_kernel(mut self, kernel: Kernel) -> Result<QuantNet> {
        if !kernel.available(self.precision) {
            return Err(ModelError::Device(format!(
                "this CPU (or OS) has no {} for {}",
                kernel.name(),
                self.precision.name()
            )));
        }
        self.kernel = kernel;
        if let Some(net) = &self.source {
            self.recheck = Some(Box::new(QuantNet::recheck_twin(net, kernel)));
        } else if let Some(twin) = self.recheck.take() {
            self.recheck = Some(Box::new(twin.with_kernel(kernel)?));
        }
        Ok(self)
    }

    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    pub fn num_classes(&self) -> usize {
        self.q
    }

    /// Raw logits, row-major `n x q`.
    pub fn predict_logits(&self, features: &[f32], n: usize, cols: usize) -> Result<Vec<f32>> {
        Ok(self.run(features, n, cols, None, false)?.0)
    }

    /// Softmax probabilities, row-major `n x q`.
    pub fn predict_proba(&self, features: &[f32], n: usize, cols: usize) -> Result<Vec<f32>> {
        Ok(self.run(features, n, cols, None, true)?.0)
    }

    /// Softmax probabilities of the listed rows of the `n x cols` feature
    /// matrix only, `rows.len() x q` in the order given. The rows are read
    /// in place, block by block (no packed copy of the selection).
    pub fn predict_proba_rows(
        &self,
        features: &[f32],
        n: usize,
        cols: usize,
        rows: &[u32],
    ) -> Result<Vec<f32>> {
        Ok(self.predict_proba_counted(features, n, cols, Some(rows))?.0)
    }

    /// Softmax probabilities of the listed rows (all rows for `None`), and
    /// how many of them int8 ran again in bf16 (near ties).
    pub fn predict_proba_counted(
        &self,
        features: &[f32],
        n: usize,
        cols: usize,
        rows: Option<&[u32]>,
    ) -> Result<(Vec<f32>, usize)> {
        if let Some(&bad) = rows.into_iter().flatten().find(|&&r| r as usize >= n) {
            return Err(ModelError::Input(format!(
                "row {bad} selected from a feature matrix of {n} rows"
            )));
        }
        self.run(features, n, cols, rows, true)
    }

    /// The logits (softmax probabilities with `probs`) of `rows` (all for
    /// `None`), and how many rows the bf16 recheck ran again.
    fn run(
        &self,
        features: &[f32],
        n: usize,
        cols: usize,
        rows: Option<&[u32]>,
        probs: bool,
    ) -> Result<(Vec<f32>, usize)> {
        if cols != self.input_dim || features.len() != n * cols {
            return Err(ModelError::Input(format!(
                "feature matrix of {} floats as {n} x {cols}; the network takes {} columns",
                features.len(),
                self.input_dim
            )));
        }
        let q = self.q;
        let block = Self::BLOCK_ROWS;
        // Activations are at most 4 bytes wide (the float32 recheck);
        // `widest` counts 2-byte elements.
        let widest = self
            .layers
            .iter()
            .map(|l| l.k_pad.max(l.n_pad) * l.kind.bytes().max(2))
            .max()
            .unwrap_or(128)
            / 2;
        let logits_bytes = block * self.layers.last().map_or(64, |l| l.n_pad) * 4;
        let m = rows.map_or(n, |r| r.len());
        let mut out = vec![0.0f32; m * q];
        // Each block's near ties are found while its logits are in cache,
        // before its softmax; their rows are run again below.
        let close: Vec<u32> = out
            .par_chunks_mut(block * q)
            .enumerate()
            .flat_map_iter(|(b, out)| {
                let count = out.len() / q;
                let start = b * block;
                Scratch::with(block * widest * 2, logits_bytes, |s| {
                    match rows {
                        None => self.input_bf16(&features[start * cols..], count, |r| r, s),
                        Some(rows) => {
                            let rows = &rows[start..start + count];
                            self.input_bf16(features, count, |r| rows[r] as usize, s);
                        }
                    }
                    let w = self.output_width;
                    let row = |r: usize| match rows {
                        None => start + r,
                        Some(rows) => rows[start + r] as usize,
                    };
                    if self.head.in_place() {
                        self.block_forward(count, s, out);
                        self.head.logits_in_place_fast(out, q, features, cols, row);
                    } else {
                        let mut net = vec![0.0f32; count * w];
                        self.block_forward(count, s, &mut net);
                        self.head.logits_fast(&net, out, q, features, cols, row);
                    }
                });
                let close: Vec<u32> = match self.recheck {
                    None => Vec::new(),
                    Some(_) => out
                        .chunks_exact(q)
                        .enumerate()
                        .filter(|(_, logits)| top_two_margin(logits) < Self::RECHECK_MARGIN)
                        .map(|(i, _)| (start + i) as u32)
                        .collect(),
                };
                if probs {
                    p2net_kitti::softmax_rows_fast(out, q);
                }
                close
            })
            .collect();
        if let Some(twin) = &self.recheck
            && !close.is_empty()
        {
            let source: Vec<u32> = match rows {
                None => close.clone(),
                Some(rows) => close.iter().map(|&i| rows[i as usize]).collect(),
            };
            let (again, _) = twin.run(features, n, cols, Some(&source), probs)?;
            for (k, &i) in close.iter().enumerate() {
                let i = i as usize;
                out[i * q..(i + 1) * q].copy_from_slice(&again[k * q..(k + 1) * q]);
            }
        }
        Ok((out, close.len()))
    }

    /// The first layer's input: feature rows `row(0..count)` of `x`
    /// (`cols` floats each) as bf16 (float32 for a float32 layer) into
    /// `s.a`, padded with zeros to the layer's `k_pad` columns and to whole
    /// 32-row tile pairs.
    fn input_bf16(&self, x: &[f32], count: usize, row: impl Fn(usize) -> usize, s: &mut Scratch) {
        let cols = self.input_dim;
        let k_pad = self.layers[0].k_pad;
        let e = self.layers[0].kind.bytes();
        let rows_pad = round_up(count, 32);
        let dst = &mut s.a[..rows_pad * k_pad * e];
        dst[count * k_pad * e..].fill(0);
        for r in 0..count {
            let src = &x[row(r) * cols..][..cols];
            let out = &mut dst[r * k_pad * e..(r + 1) * k_pad * e];
            if e == 4 {
                for (o, v) in out.chunks_exact_mut(4).zip(src) {
                    o.copy_from_slice(&v.to_le_bytes());
                }
                out[cols * 4..].fill(0);
            } else {
                to_bf16_row(src, out, self.kernel);
            }
        }
    }

    /// All layers of one block of `count <= BLOCK_ROWS` rows whose input
    /// [`QuantNet::input_bf16`] put in `s.a`; the logits into `out`.
    fn block_forward(&self, count: usize, s: &mut Scratch, out: &mut [f32]) {
        // Rows rounded up to whole 32-row tile pairs; the extra rows are zeros.
        let rows_pad = round_up(count, 32);
        let (mut src, mut dst) = (&mut s.a, &mut s.b);
        #[cfg(target_arch = "x86_64")]
        if self.kernel == Kernel::Amx {
            // SAFETY: Kernel::Amx is only set after amx_available().
            unsafe { amx::configure() };
        }
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            let target: &mut [u8] = if i == last {
                &mut s.logits
            } else {
                &mut dst[..]
            };
            match self.kernel {
                Kernel::Amx => layer_amx(layer, src, rows_pad, target, &mut s.c.0),
                Kernel::Avx2 | Kernel::AvxVnni | Kernel::Avx512Vnni => layer_x86(
                    layer,
                    src,
                    rows_pad,
                    target,
                    self.kernel,
                    &mut s.c.0,
                    &mut s.wide_f32,
                ),
                Kernel::RtenGemm if layer.kind == Kind::Int8 => {
                    layer_rten(layer, src, rows_pad, target, &mut s.acc_i32);
                }
                Kernel::RtenGemm | Kernel::Portable => layer_portable(layer, src, rows_pad, target),
            }
            std::mem::swap(&mut src, &mut dst);
        }
        #[cfg(target_arch = "x86_64")]
        if self.kernel == Kernel::Amx {
            // SAFETY: as above.
            unsafe { amx::release() };
        }
        let last = &self.layers[last];
        let w = self.output_width;
        for r in 0..count {
            for j in 0..w {
                let at = (r * last.n_pad + j) * 4;
                out[r * w + j] =
                    f32::from_le_bytes(s.logits[at..at + 4].try_into().expect("4 bytes"));
            }
        }
    }
}

/// One 32 x 32 block of 4-byte accumulators, where `tilestored` puts it.
#[repr(C, align(64))]
struct CBlock([u8; 4096]);

/// The largest logit minus the second largest (NaN with a NaN logit,
/// infinite with fewer than two).
fn top_two_margin(logits: &[f32]) -> f32 {
    let (mut first, mut second) = (f32::NEG_INFINITY, f32::NEG_INFINITY);
    for &v in logits {
        if v.is_nan() {
            return f32::NAN;
        }
        if v > first {
            second = first;
            first = v;
        } else if v > second {
            second = v;
        }
    }
    first - second
}

/// Per-thread buffers of one block, tile-aligned ([`AlignedBytes`]).
struct Scratch {
    a: AlignedBytes,
    b: AlignedBytes,
    logits: AlignedBytes,
    c: Box<CBlock>,
    /// 32 rows of bf16 activations widened to float32 (the AVX2 bf16
    /// layers).
    wide_f32: Vec<f32>,
    /// A block's int8 sums (rten-gemm writes them row-major).
    acc_i32: Vec<i32>,
}

thread_local! {
    /// Each thread's buffers, kept between calls: allocating and zeroing
    /// them per rayon task cost more than the rows of a small call (the
    /// bf16 recheck of a few thousand rows).
    static SCRATCH: std::cell::Cell<Option<Scratch>> = const { std::cell::Cell::new(None) };
}

impl Scratch {
    fn new(activation_bytes: usize, logits_bytes: usize) -> Scratch {
        Scratch {
            a: AlignedBytes::zeroed(activation_bytes),
            b: AlignedBytes::zeroed(activation_bytes),
            logits: AlignedBytes::zeroed(logits_bytes),
            c: Box::new(CBlock([0; 4096])),
            wide_f32: Vec::new(),
            acc_i32: Vec::new(),
        }
    }

    /// Runs `f` with this thread's buffers, grown to at least these sizes.
    /// The buffers are taken out of the thread's slot while `f` runs, so
    /// that a nested call gets buffers of its own: rten-gemm runs rayon
    /// work inside `f`, and a worker waiting there takes another block of
    /// the same `run`, which calls this again on the same thread (a
    /// `RefCell` borrow held across `f` panicked then, now and then).
    fn with<R>(
        activation_bytes: usize,
        logits_bytes: usize,
        f: impl FnOnce(&mut Scratch) -> R,
    ) -> R {
        let mut scratch = SCRATCH
            .take()
            .filter(|s| s.a.len() >= activation_bytes && s.logits.len() >= logits_bytes)
            .unwrap_or_else(|| Scratch::new(activation_bytes, logits_bytes));
        let result = f(&mut scratch);
        SCRATCH.set(Some(scratch));
        result
    }
}

#[cfg(test)]
mod tests {
    use super::Scratch;

    /// A call nested in another on the same thread (what rten-gemm's rayon
    /// work leads to) gets buffers of its own and leaves the outer's alone.
    #[test]
    fn scratch_calls_nest() {
        Scratch::with(64, 64, |outer| {
            outer.a[0] = 7;
            let inner_first = Scratch::with(64, 64, |inner| {
                let first = inner.a[0];
                inner.a[0] = 9;
                first
            });
            assert_eq!(inner_first, 0, "the nested call got the outer's buffers");
            assert_eq!(outer.a[0], 7);
        });
        // The buffers are kept for the next call on this thread.
        let again = Scratch::with(64, 64, |s| s.a[0]);
        assert!(again == 7 || again == 9, "{again}");
    }
}
