//! Counter-based randomness: every ray draws its noise from a hash of
//! (sequence seed, frame, ray index), so the output does not depend on how
//! rayon schedules the rays.

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's finaliser: a good 64-bit mixing function.
pub(crate) fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of one sequence: a hash of the dataset seed and the sequence id,
/// so that sequences differ from each other and from other seeds.
pub fn sequence_seed(seed: u64, sequence: &str) -> u64 {
    let mut h = mix(seed ^ 0x5EED_0F5E_0000_0001);
    for b in sequence.bytes() {
        h = mix(h.wrapping_add(GOLDEN) ^ b as u64);
    }
    h
}

/// A tiny SplitMix64 stream keyed by a few integers.
pub(crate) struct HashRng(u64);

impl HashRng {
    pub(crate) fn new(key: u64, a: u64, b: u64) -> HashRng {
        HashRng(mix(
            mix(key ^ a.wrapping_mul(GOLDEN)) ^ b.wrapping_mul(0xD6E8_FEB8_6659_FD93)
        ))
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GOLDEN);
        mix(self.0)
    }

    /// Uniform in [0, 1).
    pub(crate) fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Standard normal (Box-Muller).
    pub(crate) fn normal(&mut self) -> f32 {
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }

    /// Approximately standard normal, cheap (no transcendental functions):
    /// the sum of four uniforms (Irwin-Hall), scaled to unit variance;
    /// tails end at 3.46 sigma.
    pub(crate) fn normal_fast(&mut self) -> f32 {
        let h = self.next_u64();
        let sum: u32 = (0..4).map(|k| ((h >> (16 * k)) & 0xFFFF) as u32).sum();
        (sum as f32 * (1.0 / 65536.0) - 2.0) * 3f32.sqrt()
    }
}

/// A deterministic value in [-1, 1] for a lattice vertex.
pub(crate) fn lattice_noise(key: u64, i: i64, j: i64) -> f32 {
    let h = mix(
        key ^ mix((i as u64).wrapping_mul(GOLDEN) ^ (j as u64).wrapping_mul(0xA24B_AED4_963E_E407))
    );
    (h >> 40) as f32 * (2.0 / (1u64 << 24) as f32) - 1.0
}
