//! Voxel grids: the voxel downsampling of a scan and the local map (a hash
//! of voxels, each holding at most `max_points` points).

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

use glam::DVec3;

/// A voxel's integer coordinates, `floor(p / voxel_size)` per axis, packed
/// into one `u64` (21 bits each, offset so that negative coordinates are
/// positive): +-1,048,575 voxels per axis, 1,000 km at the 1 m voxels of a
/// 100 m sensor.
pub type VoxelKey = u64;

const AXIS_BITS: u32 = 21;
const AXIS_OFFSET: i64 = 1 << (AXIS_BITS - 1);
const AXIS_MASK: u64 = (1 << AXIS_BITS) - 1;

fn pack(x: i64, y: i64, z: i64) -> VoxelKey {
    let f = |v: i64| ((v + AXIS_OFFSET) as u64) & AXIS_MASK;
    f(x) | (f(y) << AXIS_BITS) | (f(z) << (2 * AXIS_BITS))
}

/// The voxel holding `p` (`inv_size` = 1 / voxel size).
pub fn voxel_of(p: DVec3, inv_size: f64) -> [i64; 3] {
    let v = (p * inv_size).floor();
    [v.x as i64, v.y as i64, v.z as i64]
}

pub fn key_of(p: DVec3, inv_size: f64) -> VoxelKey {
    let [x, y, z] = voxel_of(p, inv_size);
    pack(x, y, z)
}

/// A multiplicative hash (FxHash's constant) of a packed key: the keys are
/// already well spread in their low 63 bits, and SipHash, std's default,
/// costs several times more per lookup in ICP's inner loop.
#[derive(Default, Clone, Copy)]
pub struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(5) ^ u64::from(b)).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
        }
    }
    fn write_u64(&mut self, v: u64) {
        // The high bits select hashbrown's buckets' control bytes (h2) and
        // the low bits the group: fold the product's high half down.
        let m = (v ^ (v >> 29)).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        self.0 = m ^ (m >> 32);
    }
}

pub type KeyBuild = BuildHasherDefault<KeyHasher>;

/// The first point of `points` in each voxel of `size`, in input order
/// (KISS-ICP's downsampling: original coordinates, not voxel centres).
///
/// The voxels are split among the threads by a bit of their key's hash:
/// each thread walks all keys in order and keeps the first point of each
/// of its own voxels, so the points kept are the same whatever the number
/// of threads, and merging the threads' (ascending) index lists keeps the
/// input order.
pub fn voxel_downsample(points: &[DVec3], size: f64) -> Vec<DVec3> {
    use rayon::prelude::*;
    let inv = 1.0 / size;
    let keys: Vec<VoxelKey> = points.par_iter().map(|&p| key_of(p, inv)).collect();
    let parts = rayon::current_num_threads().clamp(1, 8) as u64;
    if parts == 1 || points.len() < 16_384 {
        let mut seen: HashSet<VoxelKey, KeyBuild> =
            HashSet::with_capacity_and_hasher(points.len() / 2, KeyBuild::default());
        return points
            .iter()
            .zip(&keys)
            .filter(|&(_, k)| seen.insert(*k))
            .map(|(&p, _)| p)
            .collect();
    }
    let part_of = |k: VoxelKey| (k.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 40) % parts;
    let kept: Vec<Vec<u32>> = (0..parts)
        .into_par_iter()
        .map(|part| {
            let mut seen: HashSet<VoxelKey, KeyBuild> = HashSet::with_capacity_and_hasher(
                points.len() / (2 * parts as usize),
                KeyBuild::default(),
            );
            keys.iter()
                .enumerate()
                .filter(|&(_, &k)| part_of(k) == part && seen.insert(k))
                .map(|(i, _)| i as u32)
                .collect()
        })
        .collect();
    let mut flags = vec![false; points.len()];
    for i in kept.iter().flatten() {
        flags[*i as usize] = true;
    }
    points
        .iter()
        .zip(flags)
        .filter(|&(_, keep)| keep)
        .map(|(&p, _)| p)
        .collect()
}

/// The 27 offsets of a voxel's 3 x 3 x 3 neighbourhood, itself first.
pub const NEIGHBOURHOOD: [[i64; 3]; 27] = {
    let mut out = [[0i64; 3]; 27];
    let mut n = 1;
    let mut dx = -1;
    while dx <= 1 {
        let mut dy = -1;
        while dy <= 1 {
            let mut dz = -1;
            while dz <= 1 {
                if !(dx == 0 && dy == 0 && dz == 0) {
                    out[n] = [dx, dy, dz];
                    n += 1;
                }
                dz += 1;
            }
            dy += 1;
        }
        dx += 1;
    }
    out
};

/// The local map: voxels of `size` in world coordinates, each with at most
/// `max_points` points no closer than `sqrt(size^2 / max_points)` to each
/// other; voxels whose first point is `max_distance` or more from the
/// sensor are dropped after each update.
#[derive(Debug, Clone)]
pub struct VoxelMap {
    size: f64,
    inv_size: f64,
    max_points: usize,
    max_distance: f64,
    /// Voxel key to its slot.
    index: HashMap<VoxelKey, u32, KeyBuild>,
    /// Slot s holds `counts[s]` points at `points[s * max_points ..]`.
    keys: Vec<VoxelKey>,
    counts: Vec<u8>,
    points: Vec<DVec3>,
}

impl VoxelMap {
    pub fn new(size: f64, max_points: usize, max_distance: f64) -> VoxelMap {
        assert!(size > 0.0 && (1..=255).contains(&max_points));
        VoxelMap {
            size,
            inv_size: 1.0 / size,
            max_points,
            max_distance,
            index: HashMap::default(),
            keys: Vec::new(),
            counts: Vec::new(),
            points: Vec::new(),
        }
    }

    pub fn voxel_size(&self) -> f64 {
        self.size
    }

    pub fn inv_size(&self) -> f64 {
        self.inv_size
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Number of voxels.
    pub fn voxels(&self) -> usize {
        self.keys.len()
    }

    /// Number of points in all voxels.
    pub fn num_points(&self) -> usize {
        self.counts.iter().map(|&c| c as usize).sum()
    }

    pub fn clear(&mut self) {
        self.index.clear();
        self.keys.clear();
        self.counts.clear();
        self.points.clear();
    }

    /// The slot of voxel `v`, if it holds points.
    pub fn slot(&self, v: [i64; 3]) -> Option<u32> {
        self.index.get(&pack(v[0], v[1], v[2])).copied()
    }

    /// The points of slot `s`.
    pub fn slot_points(&self, s: u32) -> &[DVec3] {
        let start = s as usize * self.max_points;
        &self.points[start..start + self.counts[s as usize] as usize]
    }

    /// Adds `world_points` (KISS-ICP's rule: a full voxel, or a point
    /// closer than the map resolution to one already there, adds nothing),
    /// then drops the voxels far from `sensor` (the pose's translation).
    pub fn update(&mut self, world_points: &[DVec3], sensor: DVec3) {
        let min_dist2 = self.size * self.size / self.max_points as f64;
        for &p in world_points {
            let key = key_of(p, self.inv_size);
            match self.index.get(&key) {
                Some(&s) => {
                    let s = s as usize;
                    let n = self.counts[s] as usize;
                    let base = s * self.max_points;
                    if n == self.max_points
                        || self.points[base..base + n]
                            .iter()
                            .any(|q| q.distance_squared(p) < min_dist2)
                    {
                        continue;
                    }
                    self.points[base + n] = p;
                    self.counts[s] += 1;
                }
                None => {
                    let s = self.keys.len();
                    self.index.insert(key, s as u32);
                    self.keys.push(key);
                    self.counts.push(1);
                    self.points.push(p);
                    self.points
                        .extend(std::iter::repeat_n(DVec3::ZERO, self.max_points - 1));
                }
            }
        }
        self.remove_far_from(sensor);
    }

    fn remove_far_from(&mut self, sensor: DVec3) {
        let max2 = self.max_distance * self.max_distance;
        let mut s = 0;
        while s < self.keys.len() {
            if self.points[s * self.max_points].distance_squared(sensor) < max2 {
                s += 1;
                continue;
            }
            // Move the last slot into s (its points and its index entry).
            let last = self.keys.len() - 1;
            self.index.remove(&self.keys[s]);
            if s != last {
                let m = self.max_points;
                self.points.copy_within(last * m..(last + 1) * m, s * m);
                self.keys[s] = self.keys[last];
                self.counts[s] = self.counts[last];
                *self
                    .index
                    .get_mut(&self.keys[s])
                    .expect("moved slot is indexed") = s as u32;
            }
            self.keys.pop();
            self.counts.pop();
            self.points.truncate(last * self.max_points);
        }
    }

    /// All points of the map (for figures and tests).
    pub fn all_points(&self) -> Vec<DVec3> {
        (0..self.keys.len() as u32)
            .flat_map(|s| self.slot_points(s).iter().copied())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsample_keeps_the_first_point_of_each_voxel() {
        let pts = [
            DVec3::new(0.1, 0.1, 0.1),
            DVec3::new(0.9, 0.2, 0.3),  // same unit voxel as the first
            DVec3::new(-0.1, 0.1, 0.1), // x voxel -1
            DVec3::new(1.5, 0.0, 0.0),
            DVec3::new(1.2, 0.9, 0.99), // same as the previous
        ];
        assert_eq!(voxel_downsample(&pts, 1.0), vec![pts[0], pts[2], pts[3]]);
    }

    #[test]
    fn parallel_downsample_equals_a_serial_scan() {
        // 50k points (over the serial cut-off) from a fixed LCG seed.
        let mut state = 12_345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 40.0 - 20.0
        };
        let pts: Vec<DVec3> = (0..50_000)
            .map(|_| DVec3::new(next(), next(), next() * 0.1))
            .collect();
        let mut seen = std::collections::BTreeSet::new();
        let serial: Vec<DVec3> = pts
            .iter()
            .copied()
            .filter(|&p| seen.insert(voxel_of(p, 1.0 / 0.7)))
            .collect();
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            assert_eq!(
                pool.install(|| voxel_downsample(&pts, 0.7)),
                serial,
                "{threads} threads"
            );
        }
    }

    #[test]
    fn map_caps_voxels_spaces_points_and_drops_far_voxels() {
        // size 1, 4 points per voxel: resolution sqrt(1/4) = 0.5.
        let mut map = VoxelMap::new(1.0, 4, 10.0);
        let pts: Vec<DVec3> = (0..10)
            .map(|i| DVec3::new(0.05 + 0.09 * i as f64, 0.5, 0.5))
            .collect();
        map.update(&pts, DVec3::ZERO);
        // 0.05, 0.59 (0.54 away) are kept; 0.14..0.50 too close to 0.05,
        // 0.68..0.86 too close to 0.59.
        assert_eq!(map.all_points(), vec![pts[0], pts[6]]);
        map.update(
            &[DVec3::new(20.0, 0.0, 0.0), DVec3::new(5.0, 0.0, 0.0)],
            DVec3::ZERO,
        );
        assert_eq!(map.voxels(), 2, "the voxel 20 m away is dropped");
        // Moving the sensor drops the voxels now 10 m or more away, and
        // the slots left are still indexed.
        map.update(&[], DVec3::new(14.0, 0.0, 0.0));
        assert_eq!(map.all_points(), vec![DVec3::new(5.0, 0.0, 0.0)]);
        assert_eq!(map.slot([5, 0, 0]), Some(0));
        assert_eq!(map.slot([0, 0, 0]), None);
    }

    #[test]
    fn keys_of_neighbouring_and_negative_voxels_differ() {
        let mut seen = HashSet::new();
        for x in -3..3 {
            for y in -3..3 {
                for z in -3..3 {
                    assert!(seen.insert(pack(x, y, z)));
                }
            }
        }
        assert_eq!(NEIGHBOURHOOD[0], [0, 0, 0]);
        let unique: HashSet<_> = NEIGHBOURHOOD.iter().collect();
        assert_eq!(unique.len(), 27);
    }
}
