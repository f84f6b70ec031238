//! An exact nearest-neighbour kd-tree for one LiDAR frame, made for the
//! one query P²Net runs most: the single nearest point of each of ~120k
//! queries that arrive in scan order.
//!
//! kiddo's `ImmutableKdTree` (still used for the k-nearest queries of the
//! baselines and variants) scans its leaves with scalar code on stable Rust
//! and starts every search from scratch. This tree differs in three ways,
//! each chosen for that query stream:
//! - leaves of up to [`LEAF`] points stored as x, y, z columns, scanned 16
//!   points at a time with AVX-512 or 8 at a time with AVX2, by the tier
//!   `p2net_cpu` selected (`P2NET_CPU` honoured), the same answers bit for
//!   bit on every tier (tested against brute force);
//! - every split cuts the widest side of its cell at the median of its
//!   points, so cells stay compact on the ground plane and on walls;
//! - a search may start from a hint: the point found for the previous query
//!   of the same run (scan order makes it close), whose distance bounds the
//!   search from the first step. The answer is exact either way.
//!
//! Pruning uses the incremental cell distance of Arya and Mount (per axis,
//! the offset from the query to the cell), tighter than the split plane.

use rayon::prelude::*;

/// Most points in one leaf (two AVX-512 vectors).
pub const LEAF: usize = 32;

/// Far cells whose lower bound is within this factor of the best distance
/// are still searched: the bound is computed in float32 and may round a
/// little above the true one.
const SLACK: f32 = 1.0 + 1e-6;

/// Deepest search stack: one entry per level at most.
const MAX_LEVELS: usize = 40;

pub(crate) struct LeafTree {
    /// Split levels: `2^levels` leaves, nodes `0..2^levels - 1` in
    /// Eytzinger order (children of `i` at `2i + 1`, `2i + 2`).
    levels: u32,
    axis: Vec<u8>,
    split: Vec<f32>,
    /// Leaf `l` holds slots `leaf_start[l]..leaf_start[l + 1]`.
    leaf_start: Vec<u32>,
    /// Coordinates by slot (points in leaf order), in columns.
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// The caller's index of the point in each slot.
    index: Vec<u32>,
    /// The slot of each caller's index (`index` inverted).
    slot_of: Vec<u32>,
    /// The leaf scan: scalar, AVX2 or AVX-512 (never above the CPU's);
    /// off x86 always scalar, so not read there.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    scan: Scan,
}

/// Which leaf scan runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Scan {
    Scalar,
    Avx2,
    Avx512,
}

impl Scan {
    /// The scan of a tier (AMX machines scan with AVX-512).
    pub(crate) fn of(tier: p2net_cpu::CpuTier) -> Scan {
        use p2net_cpu::CpuTier;
        match tier {
            CpuTier::Scalar | CpuTier::Neon => Scan::Scalar,
            CpuTier::Avx2 => Scan::Avx2,
            CpuTier::Avx512 | CpuTier::Amx => Scan::Avx512,
        }
    }
}

/// A point and its caller's index, while building.
#[derive(Clone, Copy)]
struct Item {
    p: [f32; 3],
    i: u32,
}

/// The best point so far: squared distance and slot.
#[derive(Clone, Copy)]
struct Best {
    d2: f32,
    slot: u32,
}

impl LeafTree {
    /// Builds the tree over `points` (at least one, at most `u32::MAX`).
    pub(crate) fn build(points: &[[f32; 3]]) -> LeafTree {
        assert!(!points.is_empty() && u32::try_from(points.len()).is_ok());
        let n = points.len();
        let mut levels = 0u32;
        while n.div_ceil(1 << levels) > LEAF {
            levels += 1;
        }
        assert!((levels as usize) < MAX_LEVELS);
        // Points travel with their indices, so that the splits read and
        // move contiguous memory.
        let mut items: Vec<Item> = points
            .iter()
            .enumerate()
            .map(|(i, &p)| Item { p, i: i as u32 })
            .collect();
        let (axis, split) = split_levels(&mut items, levels);
        let mut leaf_start = vec![0u32];
        for m in cell_sizes(n, levels) {
            leaf_start.push(leaf_start[leaf_start.len() - 1] + m);
        }
        let column = |a: usize| items.iter().map(|it| it.p[a]).collect();
        LeafTree {
            levels,
            axis,
            split,
            leaf_start,
            x: column(0),
            y: column(1),
            z: column(2),
            index: items.iter().map(|it| it.i).collect(),
            slot_of: {
                let mut slot_of = vec![0u32; n];
                for (slot, it) in items.iter().enumerate() {
                    slot_of[it.i as usize] = slot as u32;
                }
                slot_of
            },
            scan: Scan::of(p2net_cpu::selected_or_native()),
        }
    }

    /// The same tree scanning its leaves as `tier` does (for tests and
    /// comparisons); `None` where this CPU lacks the tier.
    #[cfg(test)]
    pub(crate) fn with_tier(mut self, tier: p2net_cpu::CpuTier) -> Option<LeafTree> {
        if !tier.supported() {
            return None;
        }
        self.scan = Scan::of(tier);
        Some(self)
    }

    /// The nearest point of every query: its index and squared distance,
    /// written into `index` and `dist2`. Each query starts from the previous
    /// one's answer, so consecutive queries should be close in space.
    pub(crate) fn nearest_run(&self, queries: &[[f32; 3]], index: &mut [u32], dist2: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        match self.scan {
            // SAFETY: Scan::Avx512 is only set for a tier the CPU runs
            // (p2net_cpu), which implies AVX-512 F.
            Scan::Avx512 => unsafe { self.nearest_run_avx512(queries, index, dist2) },
            // SAFETY: likewise, the AVX2 tier implies AVX2.
            Scan::Avx2 => unsafe { self.nearest_run_avx2(queries, index, dist2) },
            Scan::Scalar => self.nearest_run_with::<SCALAR>(queries, index, dist2),
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.nearest_run_with::<SCALAR>(queries, index, dist2);
    }

    /// [`LeafTree::nearest_run_with`] compiled for AVX-512.
    ///
    /// # Safety
    /// The CPU must have AVX-512 F (the `avx512` tier, `p2net_cpu`).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn nearest_run_avx512(
        &self,
        queries: &[[f32; 3]],
        index: &mut [u32],
        dist2: &mut [f32],
    ) {
        self.nearest_run_with::<AVX512>(queries, index, dist2);
    }

    /// [`LeafTree::nearest_run_with`] compiled for AVX2.
    ///
    /// # Safety
    /// The CPU must have AVX2 (the `avx2` tier, `p2net_cpu`).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn nearest_run_avx2(&self, queries: &[[f32; 3]], index: &mut [u32], dist2: &mut [f32]) {
        self.nearest_run_with::<AVX2>(queries, index, dist2);
    }

    #[inline(always)]
    fn nearest_run_with<const SCAN: u8>(
        &self,
        queries: &[[f32; 3]],
        index: &mut [u32],
        dist2: &mut [f32],
    ) {
        let mut hint: Option<u32> = None;
        for ((q, i), d) in queries.iter().zip(index.iter_mut()).zip(dist2.iter_mut()) {
            let start = match hint {
                Some(slot) => Best {
                    d2: self.dist2(q, slot as usize),
                    slot,
                },
                None => Best {
                    d2: f32::INFINITY,
                    slot: u32::MAX,
                },
            };
            let best = self.search::<SCAN>(q, start);
            hint = Some(best.slot);
            *i = self.index[best.slot as usize];
            *d = best.d2;
        }
    }

    #[inline(always)]
    fn dist2(&self, q: &[f32; 3], s: usize) -> f32 {
        let (dx, dy, dz) = (q[0] - self.x[s], q[1] - self.y[s], q[2] - self.z[s]);
        dx * dx + dy * dy + dz * dz
    }

    #[inline(always)]
    fn search<const SCAN: u8>(&self, q: &[f32; 3], mut best: Best) -> Best {
        self.descend::<SCAN, Best>(q, &mut best);
        best
    }

    /// The depth-first search shared by every query: near child first,
    /// far cells pushed when their lower bound (incremental per-axis
    /// offsets) is within the collector's bound, each reached leaf handed to
    /// the collector's scan.
    #[inline(always)]
    fn descend<const SCAN: u8, C: Collector>(&self, q: &[f32; 3], found: &mut C) {
        let first_leaf = (1usize << self.levels) - 1;
        let mut stack = [(0u32, 0.0f32, [0.0f32; 3]); MAX_LEVELS];
        let mut sp = 0;
        let (mut node, mut rd, mut off) = (0usize, 0.0f32, [0.0f32; 3]);
        loop {
            while node < first_leaf {
                let a = self.axis[node] as usize;
                let diff = q[a] - self.split[node];
                let (near, far) = if diff < 0.0 {
                    (2 * node + 1, 2 * node + 2)
                } else {
                    (2 * node + 2, 2 * node + 1)
                };
                let far_rd = rd - off[a] * off[a] + diff * diff;
                if far_rd <= found.bound() * SLACK {
                    let mut o = off;
                    o[a] = diff;
                    stack[sp] = (far as u32, far_rd, o);
                    sp += 1;
                }
                node = near;
            }
            let leaf = node - first_leaf;
            let (s, e) = (
                self.leaf_start[leaf] as usize,
                self.leaf_start[leaf + 1] as usize,
            );
            found.scan::<SCAN>(self, q, s, e);
            loop {
                if sp == 0 {
                    return;
                }
                sp -= 1;
                let (n, r, o) = stack[sp];
                if r <= found.bound() * SLACK {
                    (node, rd, off) = (n as usize, r, o);
                    break;
                }
            }
        }
    }

    /// The `k` nearest points of every query, nearest first (ties: the
    /// lower caller index first): `index[i * k..][..k]` and `dist2` alike.
    /// A tree of fewer than `k` points repeats its farthest one. The same
    /// answers on every scan tier (the same distances; tested against brute
    /// force).
    pub(crate) fn nearest_k_run(
        &self,
        queries: &[[f32; 3]],
        k: usize,
        index: &mut [u32],
        dist2: &mut [f32],
    ) {
        assert!(k > 0 && index.len() == queries.len() * k && dist2.len() == index.len());
        #[cfg(target_arch = "x86_64")]
        match self.scan {
            // SAFETY: as in nearest_run.
            Scan::Avx512 => unsafe { self.nearest_k_avx512(queries, k, index, dist2) },
            // SAFETY: as in nearest_run.
            Scan::Avx2 => unsafe { self.nearest_k_avx2(queries, k, index, dist2) },
            Scan::Scalar => self.nearest_k_with::<SCALAR>(queries, k, index, dist2),
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.nearest_k_with::<SCALAR>(queries, k, index, dist2);
    }

    /// [`LeafTree::nearest_k_with`] compiled for AVX-512.
    ///
    /// # Safety
    /// The CPU must have AVX-512 F (the `avx512` tier, `p2net_cpu`).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn nearest_k_avx512(
        &self,
        queries: &[[f32; 3]],
        k: usize,
        index: &mut [u32],
        dist2: &mut [f32],
    ) {
        self.nearest_k_with::<AVX512>(queries, k, index, dist2);
    }

    /// [`LeafTree::nearest_k_with`] compiled for AVX2.
    ///
    /// # Safety
    /// The CPU must have AVX2 (the `avx2` tier, `p2net_cpu`).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn nearest_k_avx2(
        &self,
        queries: &[[f32; 3]],
        k: usize,
        index: &mut [u32],
        dist2: &mut [f32],
    ) {
        self.nearest_k_with::<AVX2>(queries, k, index, dist2);
    }

    #[inline(always)]
    fn nearest_k_with<const SCAN: u8>(
        &self,
        queries: &[[f32; 3]],
        k: usize,
        index: &mut [u32],
        dist2: &mut [f32],
    ) {
        let mut found = KBest::new(k);
        let mut previous: Option<&[u32]> = None;
        for ((q, idx), d2) in queries
            .iter()
            .zip(index.chunks_exact_mut(k))
            .zip(dist2.chunks_exact_mut(k))
        {
            // The previous query's k neighbours (distinct, or all the
            // points of a smaller tree) bound this one's k-th distance:
            // the search starts with that bound instead of infinity.
            let hint = previous.map(|near| {
                near.iter()
                    .map(|&i| self.dist2(q, self.slot_of[i as usize] as usize))
                    .fold(0.0f32, f32::max)
            });
            found.clear(hint);
            self.descend::<SCAN, KBest>(q, &mut found);
            let keys = found.sorted();
            let last = keys.len() - 1;
            for r in 0..k {
                let key = keys[r.min(last)];
                idx[r] = key as u32;
                d2[r] = f32::from_bits((key >> 32) as u32);
            }
            previous = Some(idx);
        }
    }

    /// Squared distances from `q` to slots `j..j + lanes` (`lanes` <= 8),
    /// infinity in the lanes beyond.
    ///
    /// # Safety
    /// The CPU must have AVX2 (the `avx2` tier, `p2net_cpu`). Slots `j..j + lanes` must
    /// lie inside the columns.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn dist_avx2(&self, q: &[f32; 3], j: usize, lanes: usize) -> std::arch::x86_64::__m256 {
        use std::arch::x86_64::*;
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        // All ones in the lanes below `lanes`.
        let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(lanes as i32), lane);
        // SAFETY: maskload reads only the lanes j..j + lanes, which the
        // caller keeps inside the columns.
        unsafe {
            let dx = _mm256_sub_ps(
                _mm256_set1_ps(q[0]),
                _mm256_maskload_ps(self.x.as_ptr().add(j), mask),
            );
            let dy = _mm256_sub_ps(
                _mm256_set1_ps(q[1]),
                _mm256_maskload_ps(self.y.as_ptr().add(j), mask),
            );
            let dz = _mm256_sub_ps(
                _mm256_set1_ps(q[2]),
                _mm256_maskload_ps(self.z.as_ptr().add(j), mask),
            );
            let d = _mm256_add_ps(
                _mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)),
                _mm256_mul_ps(dz, dz),
            );
            _mm256_blendv_ps(_mm256_set1_ps(f32::INFINITY), d, _mm256_castsi256_ps(mask))
        }
    }

    /// Squared distances from `q` to slots `j..j + lanes` (`lanes` <= 16),
    /// infinity in the lanes beyond.
    ///
    /// # Safety
    /// The CPU must have AVX-512 F (the `avx512` tier, `p2net_cpu`). Slots `j..j + lanes`
    /// must lie inside the columns.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn dist_avx512(
        &self,
        q: &[f32; 3],
        j: usize,
        lanes: usize,
    ) -> std::arch::x86_64::__m512 {
        use std::arch::x86_64::*;
        let mask: __mmask16 = ((1u32 << lanes) - 1) as u16;
        // SAFETY: the masked loads read only lanes j..j + lanes, which the
        // caller keeps inside the columns.
        unsafe {
            let dx = _mm512_sub_ps(
                _mm512_set1_ps(q[0]),
                _mm512_maskz_loadu_ps(mask, self.x.as_ptr().add(j)),
            );
            let dy = _mm512_sub_ps(
                _mm512_set1_ps(q[1]),
                _mm512_maskz_loadu_ps(mask, self.y.as_ptr().add(j)),
            );
            let dz = _mm512_sub_ps(
                _mm512_set1_ps(q[2]),
                _mm512_maskz_loadu_ps(mask, self.z.as_ptr().add(j)),
            );
            let d = _mm512_add_ps(
                _mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)),
                _mm512_mul_ps(dz, dz),
            );
            _mm512_mask_mov_ps(_mm512_set1_ps(f32::INFINITY), mask, d)
        }
    }

    #[inline(always)]
    fn scan_scalar(&self, q: &[f32; 3], s: usize, e: usize, best: &mut Best) {
        for slot in s..e {
            let d = self.dist2(q, slot);
            if d < best.d2 {
                *best = Best {
                    d2: d,
                    slot: slot as u32,
                };
            }
        }
    }

    /// [`LeafTree::scan_scalar`] 16 slots at a time: the same arithmetic,
    /// so the same distances; the lowest slot wins a tie within the leaf.
    ///
    /// # Safety
    /// The CPU must have AVX-512 F (the `avx512` tier, `p2net_cpu`). `s..e` must lie inside
    /// the columns.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn scan_avx512(&self, q: &[f32; 3], s: usize, e: usize, best: &mut Best) {
        use std::arch::x86_64::*;
        let mut j = s;
        while j < e {
            // SAFETY: lanes j..j + 16 clipped to the leaf's end.
            let d = unsafe { self.dist_avx512(q, j, (e - j).min(16)) };
            let closer = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(d, _mm512_set1_ps(best.d2));
            if closer != 0 {
                let m = _mm512_reduce_min_ps(d);
                let at = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(d, _mm512_set1_ps(m));
                *best = Best {
                    d2: m,
                    slot: (j + at.trailing_zeros() as usize) as u32,
                };
            }
            j += 16;
        }
    }

    /// [`LeafTree::scan_scalar`] 8 slots at a time with AVX2: the same
    /// arithmetic (subtract, multiply, add; no fused multiply-add), so the
    /// same distances; the lowest slot wins a tie within the leaf.
    ///
    /// # Safety
    /// The CPU must have AVX2 (the `avx2` tier, `p2net_cpu`). `s..e` must lie inside the
    /// columns.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn scan_avx2(&self, q: &[f32; 3], s: usize, e: usize, best: &mut Best) {
        use std::arch::x86_64::*;
        let mut j = s;
        while j < e {
            // SAFETY: lanes j..j + 8 clipped to the leaf's end.
            let d = unsafe { self.dist_avx2(q, j, (e - j).min(8)) };
            let closer = _mm256_cmp_ps::<_CMP_LT_OQ>(d, _mm256_set1_ps(best.d2));
            if _mm256_movemask_ps(closer) != 0 {
                // The smallest lane: min over halves, pairs, neighbours.
                let m = _mm256_min_ps(d, _mm256_permute2f128_ps::<1>(d, d));
                let m = _mm256_min_ps(m, _mm256_permute_ps::<0b01_00_11_10>(m));
                let m = _mm256_min_ps(m, _mm256_permute_ps::<0b10_11_00_01>(m));
                let at = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(d, m));
                *best = Best {
                    d2: _mm256_cvtss_f32(m),
                    slot: (j + at.trailing_zeros() as usize) as u32,
                };
            }
            j += 8;
        }
    }
}

/// What a search collects as it reaches leaves: the nearest point
/// ([`Best`]) or the k nearest ([`KBest`]).
trait Collector {
    /// Cells and points farther than this (squared) cannot change the
    /// answer.
    fn bound(&self) -> f32;
    /// Takes what slots `s..e` (one leaf) offer, scanning as `SCAN` says.
    fn scan<const SCAN: u8>(&mut self, tree: &LeafTree, q: &[f32; 3], s: usize, e: usize);
}

impl Collector for Best {
    #[inline(always)]
    fn bound(&self) -> f32 {
        self.d2
    }

    #[inline(always)]
    fn scan<const SCAN: u8>(&mut self, tree: &LeafTree, q: &[f32; 3], s: usize, e: usize) {
        #[cfg(target_arch = "x86_64")]
        match SCAN {
            // SAFETY: AVX512 is only passed by nearest_run_avx512; s..e
            // is a leaf of at most LEAF slots.
            AVX512 => unsafe { tree.scan_avx512(q, s, e, self) },
            // SAFETY: AVX2 is only passed by nearest_run_avx2; as above.
            AVX2 => unsafe { tree.scan_avx2(q, s, e, self) },
            _ => tree.scan_scalar(q, s, e, self),
        }
        #[cfg(not(target_arch = "x86_64"))]
        tree.scan_scalar(q, s, e, self);
    }
}

/// The k nearest so far. Each candidate is one key, its squared distance's
/// bits above its caller index: squared distances are never negative, so
/// the keys order as (distance, index) do. Candidates within the bound are
/// appended as a leaf offers them, and cut back to the k smallest after
/// each leaf ([`KBest::settle`]): faster than keeping them sorted by
/// insertion (40 against 35 ms for the 8 spatial neighbours of a 129k-point
/// frame, `nn` bench, AMD EPYC).
struct KBest {
    k: usize,
    keys: Vec<u64>,
    /// Keys at or above this are not among the k nearest: the k-th
    /// smallest once k are held, before that the hint's or `u64::MAX`.
    bound: u64,
}

impl KBest {
    fn new(k: usize) -> KBest {
        KBest {
            k,
            keys: Vec::with_capacity(k + LEAF),
            bound: u64::MAX,
        }
    }

    /// Starts a query; with `within`, a squared distance known to hold
    /// the k nearest (ties at it included).
    fn clear(&mut self, within: Option<f32>) {
        self.keys.clear();
        self.bound = within.map_or(u64::MAX, |d| KBest::key(d, u32::MAX));
    }

    #[inline(always)]
    fn key(d: f32, i: u32) -> u64 {
        ((d.to_bits() as u64) << 32) | i as u64
    }

    /// Takes the point of caller index `i` at squared distance `d` if it
    /// may be among the k nearest.
    #[inline(always)]
    fn offer(&mut self, d: f32, i: u32) {
        let key = KBest::key(d, i);
        if key < self.bound {
            self.keys.push(key);
        }
    }

    /// Keeps the k smallest keys, and their largest as the bound.
    #[inline(always)]
    fn settle(&mut self) {
        if self.keys.len() > self.k {
            self.keys.select_nth_unstable(self.k - 1);
            self.keys.truncate(self.k);
        }
        if self.keys.len() == self.k {
            self.bound = *self.keys.iter().max().unwrap();
        }
    }

    /// The keys held, nearest first.
    fn sorted(&mut self) -> &[u64] {
        self.settle();
        self.keys.sort_unstable();
        &self.keys
    }
}

impl Collector for KBest {
    /// The k-th distance once k are held (a tie at it may still enter).
    #[inline(always)]
    fn bound(&self) -> f32 {
        if self.bound == u64::MAX {
            f32::INFINITY
        } else {
            f32::from_bits((self.bound >> 32) as u32)
        }
    }

    #[inline(always)]
    fn scan<const SCAN: u8>(&mut self, tree: &LeafTree, q: &[f32; 3], s: usize, e: usize) {
        #[cfg(target_arch = "x86_64")]
        match SCAN {
            AVX512 => {
                use std::arch::x86_64::*;
                let mut j = s;
                while j < e {
                    let lanes = (e - j).min(16);
                    // SAFETY: AVX512 is only passed by nearest_k_run_avx512;
                    // lanes j..j + 16 clipped to the leaf's end.
                    let d = unsafe { tree.dist_avx512(q, j, lanes) };
                    // SAFETY: as above (AVX-512 F). The lanes past the
                    // leaf's end are masked off: their infinity would pass
                    // an infinite bound.
                    let mut near = unsafe {
                        _mm512_cmp_ps_mask::<_CMP_LE_OQ>(d, _mm512_set1_ps(self.bound()))
                    } & ((1u32 << lanes) - 1) as u16;
                    if near != 0 {
                        let mut lanes = [0f32; 16];
                        // SAFETY: as above; 16 floats written.
                        unsafe { _mm512_storeu_ps(lanes.as_mut_ptr(), d) };
                        while near != 0 {
                            let l = near.trailing_zeros() as usize;
                            near &= near - 1;
                            self.offer(lanes[l], tree.index[j + l]);
                        }
                    }
                    j += 16;
                }
                self.settle();
                return;
            }
            AVX2 => {
                use std::arch::x86_64::*;
                let mut j = s;
                while j < e {
                    let lanes = (e - j).min(8);
                    // SAFETY: AVX2 is only passed by nearest_k_run_avx2;
                    // lanes j..j + 8 clipped to the leaf's end.
                    let d = unsafe { tree.dist_avx2(q, j, lanes) };
                    // SAFETY: as above (AVX). The lanes past the leaf's end
                    // are masked off: their infinity would pass an infinite
                    // bound.
                    let mut near = unsafe {
                        _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(
                            d,
                            _mm256_set1_ps(self.bound()),
                        ))
                    } & ((1i32 << lanes) - 1);
                    if near != 0 {
                        let mut lanes = [0f32; 8];
                        // SAFETY: as above; 8 floats written.
                        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), d) };
                        while near != 0 {
                            let l = near.trailing_zeros() as usize;
                            near &= near - 1;
                            self.offer(lanes[l], tree.index[j + l]);
                        }
                    }
                    j += 8;
                }
                self.settle();
                return;
            }
            _ => {}
        }
        for slot in s..e {
            let d = tree.dist2(q, slot);
            if d <= self.bound() {
                self.offer(d, tree.index[slot]);
            }
        }
        self.settle();
    }
}

/// The `SCAN` argument of the generic search.
const SCALAR: u8 = 0;
#[cfg(target_arch = "x86_64")]
const AVX2: u8 = 1;
#[cfg(target_arch = "x86_64")]
const AVX512: u8 = 2;

/// Splits every cell of one level at the median of the widest side of
/// its box, level by level. The root's box is the points' bounding box; a
/// child's is its parent's cut at the split (no pass over the points to
/// measure it). The cells of a level are disjoint ranges of `items`
/// (sizes as in [`cell_sizes`]) and are split in parallel. Returns each
/// inner node's axis and split value (Eytzinger order).
fn split_levels(items: &mut [Item], levels: u32) -> (Vec<u8>, Vec<f32>) {
    let mut axis = Vec::with_capacity((1 << levels) - 1);
    let mut split = Vec::with_capacity((1 << levels) - 1);
    let mut root = Cell {
        lo: [f32::INFINITY; 3],
        hi: [f32::NEG_INFINITY; 3],
    };
    for it in items.iter() {
        for a in 0..3 {
            root.lo[a] = root.lo[a].min(it.p[a]);
            root.hi[a] = root.hi[a].max(it.p[a]);
        }
    }
    let mut boxes = vec![root];
    for level in 0..levels {
        let mut cells = Vec::with_capacity(1 << level);
        let n = items.len();
        let mut rest: &mut [Item] = items;
        for m in cell_sizes(n, level) {
            let (cell, tail) = rest.split_at_mut(m as usize);
            cells.push(cell);
            rest = tail;
        }
        let cuts: Vec<(u8, f32)> = cells
            .into_par_iter()
            .zip(&boxes)
            .map(|(cell, b)| split_cell(cell, b))
            .collect();
        boxes = boxes
            .iter()
            .zip(&cuts)
            .flat_map(|(b, &(a, v))| {
                let (mut left, mut right) = (*b, *b);
                left.hi[a as usize] = v;
                right.lo[a as usize] = v;
                [left, right]
            })
            .collect();
        for (a, v) in cuts {
            axis.push(a);
            split.push(v);
        }
    }
    (axis, split)
}

/// The box of a cell while building.
#[derive(Clone, Copy)]
struct Cell {
    lo: [f32; 3],
    hi: [f32; 3],
}

/// Point counts of the `2^level` cells of a level: a cell of `m` points
/// gives `m / 2` (rounded down) to its left child.
fn cell_sizes(n: usize, level: u32) -> Vec<u32> {
    let mut sizes = vec![n as u32];
    for _ in 0..level {
        sizes = sizes.iter().flat_map(|&m| [m / 2, m - m / 2]).collect();
    }
    sizes
}

/// Reorders `cell` so that its first half lies at or below the returned
/// split value on the returned axis (the widest side of `b`) and the
/// second half at or above it.
fn split_cell(cell: &mut [Item], b: &Cell) -> (u8, f32) {
    let a = (0..3)
        .max_by(|&u, &v| (b.hi[u] - b.lo[u]).total_cmp(&(b.hi[v] - b.lo[v])))
        .unwrap_or(0);
    let mid = cell.len() / 2;
    cell.select_nth_unstable_by(mid, |u, v| u.p[a].total_cmp(&v.p[a]));
    (a as u8, cell[mid].p[a])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exhaustive search: the smallest squared distance, computed as the
    /// tree computes it.
    fn brute(points: &[[f32; 3]], q: &[f32; 3]) -> f32 {
        points
            .iter()
            .map(|p| {
                let (dx, dy, dz) = (q[0] - p[0], q[1] - p[1], q[2] - p[2]);
                dx * dx + dy * dy + dz * dz
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// A small fixed-seed generator (tests print their seeds).
    struct Lcg(u64);
    impl Lcg {
        fn unit(&mut self) -> f32 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    /// Both leaf scans give brute force's distance for every query, and the
    /// index they report is at that distance.
    fn check(points: &[[f32; 3]], queries: &[[f32; 3]], what: &str) {
        let trees = p2net_cpu::CpuTier::available()
            .into_iter()
            .filter_map(|t| LeafTree::build(points).with_tier(t));
        for tree in trees {
            let (mut idx, mut d2) = (vec![0u32; queries.len()], vec![0f32; queries.len()]);
            tree.nearest_run(queries, &mut idx, &mut d2);
            for (k, q) in queries.iter().enumerate() {
                let want = brute(points, q);
                assert_eq!(d2[k], want, "{what}, scan {:?}: query {k} {q:?}", tree.scan);
                let p = points[idx[k] as usize];
                assert_eq!(brute(&[p], q), want, "{what}: query {k}: index {}", idx[k]);
            }
        }
    }

    #[test]
    fn matches_brute_force_on_clouds_lines_duplicates_and_tiny_inputs() {
        for seed in [3u64, 4, 5] {
            println!("seed {seed}");
            let mut r = Lcg(seed);
            let n = 1 + (r.unit() * 5000.0) as usize;
            let cloud: Vec<[f32; 3]> = (0..n)
                .map(|_| {
                    [
                        r.unit() * 40.0 - 20.0,
                        r.unit() * 40.0 - 20.0,
                        r.unit() * 2.0,
                    ]
                })
                .collect();
            // Random order (no help from the hint) and a sorted, coherent run.
            let mut qs: Vec<[f32; 3]> = (0..1500)
                .map(|_| {
                    [
                        r.unit() * 50.0 - 25.0,
                        r.unit() * 50.0 - 25.0,
                        r.unit() * 4.0 - 1.0,
                    ]
                })
                .collect();
            check(&cloud, &qs, &format!("cloud of {n}, seed {seed}"));
            qs.sort_by(|a, b| a[0].total_cmp(&b[0]));
            check(&cloud, &qs, &format!("sorted queries, seed {seed}"));
            check(&cloud, &cloud, &format!("self queries, seed {seed}"));
        }
        let line: Vec<[f32; 3]> = (0..1000).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        let qs: Vec<[f32; 3]> = (0..300)
            .map(|i| [i as f32 * 0.037 - 1.0, 0.2, 0.0])
            .collect();
        check(&line, &qs, "points on a line");
        let same = vec![[1.0f32, 2.0, 3.0]; 777];
        check(&same, &qs, "777 identical points");
        let mut mixed = same.clone();
        mixed.extend(&line);
        check(&mixed, &qs, "identical points and a line");
        check(&[[0.5, 0.5, 0.5]], &qs, "one point");
        check(&line[..LEAF + 1], &qs, "one leaf and one point");
    }

    /// Every tier gives the scalar scan's answers, index and distance bit
    /// for bit; the tiers this CPU lacks are reported as skipped.
    #[test]
    fn every_tier_answers_as_the_scalar_scan() {
        use p2net_cpu::CpuTier;
        use p2net_testkit::tier_or_skip;
        let mut r = Lcg(11);
        let pts: Vec<[f32; 3]> = (0..20_000)
            .map(|_| {
                [
                    r.unit() * 60.0 - 30.0,
                    r.unit() * 60.0 - 30.0,
                    r.unit() * 3.0,
                ]
            })
            .collect();
        let mut qs: Vec<[f32; 3]> = (0..5000)
            .map(|_| {
                [
                    r.unit() * 60.0 - 30.0,
                    r.unit() * 60.0 - 30.0,
                    r.unit() * 3.0,
                ]
            })
            .collect();
        qs.extend_from_slice(&pts[..3000]);
        let run = |tree: &LeafTree| {
            let (mut idx, mut d2) = (vec![0u32; qs.len()], vec![0f32; qs.len()]);
            tree.nearest_run(&qs, &mut idx, &mut d2);
            (idx, d2.iter().map(|d| d.to_bits()).collect::<Vec<_>>())
        };
        let scalar = run(&LeafTree::build(&pts).with_tier(CpuTier::Scalar).unwrap());
        for tier in [CpuTier::Avx2, CpuTier::Avx512] {
            let name = format!("leaf_tree::every_tier_answers_as_the_scalar_scan[{tier}]");
            let Some(tier) = tier_or_skip(tier, &name) else {
                continue;
            };
            let tree = LeafTree::build(&pts).with_tier(tier).unwrap();
            assert_eq!(run(&tree), scalar, "{tier}");
        }
    }

    /// The k nearest by exhaustive search: (squared distance as the tree
    /// computes it, index), sorted, the farthest repeated up to k.
    fn brute_k(points: &[[f32; 3]], q: &[f32; 3], k: usize) -> Vec<(f32, u32)> {
        let mut all: Vec<(f32, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (brute(&[*p], q), i as u32))
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all.truncate(k);
        while all.len() < k {
            all.push(*all.last().unwrap());
        }
        all
    }

    /// Every tier's k nearest equal brute force's, order and ties
    /// included (ties to the lower index); the tiers this CPU lacks are
    /// reported as skipped.
    #[test]
    fn k_nearest_match_brute_force_on_every_tier() {
        use p2net_cpu::CpuTier;
        use p2net_testkit::tier_or_skip;
        let seed = 21u64;
        println!("seed {seed}");
        let mut r = Lcg(seed);
        let mut cloud: Vec<[f32; 3]> = (0..3000)
            .map(|_| {
                [
                    r.unit() * 30.0 - 15.0,
                    r.unit() * 30.0 - 15.0,
                    r.unit() * 2.0,
                ]
            })
            .collect();
        // Duplicates and a coarse grid: many exact ties.
        cloud.extend(vec![[1.0f32, 2.0, 0.5]; 40]);
        cloud.extend((0..400).map(|i| [(i % 20) as f32 * 0.5, (i / 20) as f32 * 0.5, 0.0]));
        let mut qs: Vec<[f32; 3]> = (0..600)
            .map(|_| {
                [
                    r.unit() * 34.0 - 17.0,
                    r.unit() * 34.0 - 17.0,
                    r.unit() * 3.0 - 0.5,
                ]
            })
            .collect();
        qs.extend_from_slice(&cloud[..300]);
        qs.extend_from_slice(&cloud[3000..3100]);
        let cases: [(&[[f32; 3]], usize); 5] = [
            (&cloud, 1),
            (&cloud, 9),
            (&cloud, 45),
            (&cloud[..5], 9),
            (&cloud[..1], 3),
        ];
        for tier in [CpuTier::Scalar, CpuTier::Avx2, CpuTier::Avx512] {
            let name = format!("leaf_tree::k_nearest_match_brute_force_on_every_tier[{tier}]");
            let Some(tier) = tier_or_skip(tier, &name) else {
                continue;
            };
            for &(pts, k) in &cases {
                let tree = LeafTree::build(pts).with_tier(tier).unwrap();
                let (mut idx, mut d2) = (vec![0u32; qs.len() * k], vec![0f32; qs.len() * k]);
                tree.nearest_k_run(&qs, k, &mut idx, &mut d2);
                for (i, q) in qs.iter().enumerate() {
                    let got: Vec<(f32, u32)> = d2[i * k..][..k]
                        .iter()
                        .copied()
                        .zip(idx[i * k..][..k].iter().copied())
                        .collect();
                    assert_eq!(
                        got,
                        brute_k(pts, q, k),
                        "{tier}, {} points, k {k}, query {i} {q:?}",
                        pts.len()
                    );
                }
            }
        }
    }

    #[test]
    fn leaves_hold_at_most_leaf_points_and_every_point_once() {
        for n in [1usize, 31, 32, 33, 64, 65, 1000, 4097] {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|i| [(i * 7 % 13) as f32, i as f32, 0.0])
                .collect();
            let t = LeafTree::build(&pts);
            let sizes: Vec<u32> = t.leaf_start.windows(2).map(|w| w[1] - w[0]).collect();
            assert!(
                sizes.iter().all(|&m| (1..=LEAF as u32).contains(&m)),
                "n {n}: {sizes:?}"
            );
            let mut seen = t.index.clone();
            seen.sort();
            assert_eq!(seen, (0..n as u32).collect::<Vec<_>>(), "n {n}");
            for (slot, &i) in t.index.iter().enumerate() {
                assert_eq!([t.x[slot], t.y[slot], t.z[slot]], pts[i as usize]);
            }
        }
    }
}
