//! Properties of simulated datasets, checked the way an outside reader sees
//! them: through the files and p2net-kitti's readers.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use glam::{DMat4, DVec3};
use p2net_kitti::{Dataset, LabelConfig};
use p2net_sim::{SequenceSim, SimConfig, SimError, simulate_dataset};

const SEED: u64 = 20_261_213;

/// The seed of the default-set test: `SEED`, or `P2NET_SIM_TEST_SEED` to
/// sweep others.
fn test_seed() -> u64 {
    std::env::var("P2NET_SIM_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(SEED)
}

/// Upright static structure: building, fence, trunk, pole, traffic-sign.
fn upright(raw: u32) -> bool {
    matches!(raw, 50 | 51 | 71 | 80 | 81)
}

/// A uniform grid for nearest-neighbour distances up to `CELL` metres.
const CELL: f64 = 1.0;
struct Grid(HashMap<(i64, i64, i64), Vec<DVec3>>);

impl Grid {
    fn new(points: &[DVec3]) -> Grid {
        let mut m: HashMap<_, Vec<DVec3>> = HashMap::new();
        for p in points {
            m.entry(Self::key(*p)).or_default().push(*p);
        }
        Grid(m)
    }
    fn key(p: DVec3) -> (i64, i64, i64) {
        let c = (p / CELL).floor();
        (c.x as i64, c.y as i64, c.z as i64)
    }
    /// Distance to the nearest point, capped at CELL.
    fn nn(&self, p: DVec3) -> f64 {
        let (x, y, z) = Self::key(p);
        let mut best = CELL;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(v) = self.0.get(&(x + dx, y + dy, z + dz)) {
                        for q in v {
                            best = best.min(p.distance(*q));
                        }
                    }
                }
            }
        }
        best
    }
}

fn median(v: &mut [f64]) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn files_under(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// The default sensor on a 2 x 12-frame set: everything an outside reader
/// should find.
#[test]
fn default_two_sequence_set() {
    let dir = tempfile::tempdir().unwrap();
    let seed = test_seed();
    let cfg = SimConfig {
        frames: 12,
        seed,
        ..SimConfig::default()
    };
    let ids = ["00".to_string(), "01".to_string()];
    let summary = simulate_dataset(dir.path(), &ids, &cfg, |_| {}).unwrap();
    println!(
        "seed {seed}: {} frames, {:.0} points/frame, {:.1} frames/s (ray casting {:.1} frames/s)",
        summary.frames,
        summary.points as f64 / summary.frames as f64,
        summary.frames_per_second(),
        summary.scan_frames_per_second()
    );

    let config = LabelConfig::semantic_kitti();
    let lut = config.raw_to_train();
    let ds = Dataset::open(dir.path()).unwrap();
    let mut classes = BTreeSet::new();
    let mut moving_points = 0usize;
    let mut unlabelled = 0usize;
    let mut instance_class: HashMap<(String, u32), u32> = HashMap::new();
    let (mut with_pose, mut without_pose) = (Vec::new(), Vec::new());
    let mut pairs = 0;
    let (mut parked_nn, mut moving_nn) = (Vec::new(), Vec::new());
    let mut per_class: BTreeMap<u32, (Vec<f64>, Vec<f64>)> = BTreeMap::new();

    for id in &ids {
        let seq = ds.sequence(id).unwrap();
        assert_eq!(seq.frames, (0..12).collect::<Vec<u32>>());
        let poses = seq.poses().unwrap();
        assert_eq!(poses.len(), 12);
        let tr = poses.cam_from_velo();
        assert!(
            !tr.abs_diff_eq(DMat4::IDENTITY, 0.5),
            "Tr must not be the identity"
        );
        let times = p2net_kitti::read_times(&seq.times_path()).unwrap();
        assert_eq!(times.len(), 12);
        assert!((times[1] - times[0] - 0.1).abs() < 1e-9);

        let mut upright_pts: Vec<Vec<(DVec3, u32)>> = Vec::new();
        let mut car_pts: Vec<(Vec<DVec3>, Vec<DVec3>)> = Vec::new();
        for &f in &seq.frames {
            let scan = seq.read_scan(f).unwrap();
            let labels = seq.read_labels(f, scan.len()).unwrap();
            let n = scan.len();
            println!("seq {id} frame {f}: {n} points");
            assert!(
                (60_000..=140_000).contains(&n),
                "seq {id} frame {f}: {n} points"
            );
            let mut road_z = Vec::new();
            let mut walk_z = Vec::new();
            let mut up = Vec::new();
            let mut cars = (Vec::new(), Vec::new());
            let mut car_z = Vec::new();
            for (i, &l) in labels.iter().enumerate() {
                let raw = l & 0xFFFF;
                let inst = l >> 16;
                let r = scan.remission[i];
                assert!((0.0..=1.0).contains(&r), "remission {r}");
                let train = lut.get(raw).unwrap_or(0) as usize;
                // unlabelled points: only the far backdrop (0) and the
                // clutter (99, other-object)
                if train == 0 {
                    assert!(
                        matches!(raw, 0 | 99),
                        "seq {id} frame {f}: point {i} has raw id {raw}"
                    );
                    assert_eq!(inst, 0, "unlabelled point with an instance id");
                    unlabelled += 1;
                } else {
                    classes.insert(train);
                }
                if (1..=8).contains(&train) {
                    assert_ne!(inst, 0, "thing point without instance id (raw {raw})");
                    let c = instance_class.entry((id.clone(), inst)).or_insert(raw);
                    assert_eq!(*c, raw, "instance {inst} changes class");
                } else {
                    assert_eq!(inst, 0, "stuff point with an instance id (raw {raw})");
                }
                if raw >= 252 {
                    moving_points += 1;
                }
                let p = scan.xyz[i];
                let horiz = (p[0] * p[0] + p[1] * p[1]).sqrt();
                if horiz < 15.0 {
                    if raw == 40 {
                        road_z.push(p[2] as f64);
                    } else if raw == 48 {
                        walk_z.push(p[2] as f64);
                    }
                }
                let q = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                if upright(raw) {
                    up.push((q, raw));
                }
                match raw {
                    10 => cars.0.push(q),
                    252 => cars.1.push(q),
                    _ => {}
                }
                if raw == 10 && horiz < 25.0 {
                    car_z.push(q.z);
                }
            }
            // labels agree with the geometry: the road is 1.73 m below the
            // sensor and the sidewalk a kerb above the road
            let rz = median(&mut road_z);
            assert!((rz + 1.73).abs() < 0.1, "road at z = {rz}");
            if walk_z.len() > 100 {
                let wz = median(&mut walk_z);
                assert!(
                    (0.06..0.3).contains(&(wz - rz)),
                    "sidewalk {wz} vs road {rz}"
                );
            }
            // parked cars stand on the road and are less than 2 m tall
            for z in car_z {
                assert!(
                    (-0.25..2.0).contains(&(z - rz)),
                    "car point {:.2} m above the road",
                    z - rz
                );
            }
            upright_pts.push(up);
            car_pts.push(cars);
        }

        // alignment: scan k+1 moved into scan k with the poses
        for k in 0..11 {
            let m = poses.velo_t_from_velo_u(k, k + 1);
            let moved = m.transform_point3(DVec3::ZERO).length();
            if moved < 0.3 {
                continue; // the ego stood still
            }
            pairs += 1;
            let pts: Vec<DVec3> = upright_pts[k].iter().map(|x| x.0).collect();
            let grid = Grid::new(&pts);
            // moving cars do not line up with their previous position;
            // parked cars do
            for (which, dist) in [(0, &mut parked_nn), (1, &mut moving_nn)] {
                let (a, b) = (&car_pts[k], &car_pts[k + 1]);
                let (a, b) = if which == 0 {
                    (&a.0, &b.0)
                } else {
                    (&a.1, &b.1)
                };
                if a.len() > 50 && b.len() > 50 {
                    let grid = Grid::new(a);
                    dist.extend(b.iter().map(|p| grid.nn(m.transform_point3(*p))));
                }
            }
            for (p, c) in &upright_pts[k + 1] {
                let a = grid.nn(m.transform_point3(*p));
                let b = grid.nn(*p);
                with_pose.push(a);
                without_pose.push(b);
                let e = per_class.entry(*c).or_insert((Vec::new(), Vec::new()));
                e.0.push(a);
                e.1.push(b);
            }
        }
    }

    let missing: Vec<String> = (1..20)
        .filter(|c| !classes.contains(c))
        .map(|c| config.class_name(c))
        .collect();
    println!("{} of 19 classes; missing: {missing:?}", classes.len());
    assert!(
        classes.len() >= 17,
        "only {} classes, missing {missing:?}",
        classes.len()
    );
    println!("moving points: {moving_points}, unlabelled points: {unlabelled}");
    assert!(
        unlabelled > 1000,
        "the real frames are a twentieth unlabelled"
    );
    assert!(moving_points > 100);

    assert!(pairs >= 10, "only {pairs} frame pairs with motion");
    for (c, (a, b)) in &mut per_class {
        println!(
            "raw {c}: {} points, median NN {:.4} m with poses, {:.4} m without",
            a.len(),
            median(a),
            median(b)
        );
    }
    let (pc, mc) = (median(&mut parked_nn), median(&mut moving_nn));
    println!("cars after alignment: median NN {pc:.4} m parked, {mc:.4} m moving");
    assert!(
        mc > 2.0 * pc,
        "moving cars line up like parked ones: {mc} vs {pc}"
    );
    let a = median(&mut with_pose);
    let b = median(&mut without_pose);
    println!(
        "upright static structure: median NN {a:.4} m with poses, {b:.4} m without ({pairs} pairs)"
    );
    assert!(a < 0.10, "median NN distance with poses {a}");
    assert!(a < b / 3.0, "with poses {a} vs without {b}");
}

fn small(seed: u64) -> SimConfig {
    SimConfig {
        frames: 3,
        seed,
        beams: 16,
        azimuth_steps: 512,
        ..SimConfig::default()
    }
}

#[test]
fn same_seed_same_bytes_different_seed_different_scene() {
    let ids = ["00".to_string(), "07".to_string()];
    let run = |seed| {
        let dir = tempfile::tempdir().unwrap();
        simulate_dataset(dir.path(), &ids, &small(seed), |_| {}).unwrap();
        files_under(dir.path())
    };
    let a = run(11);
    // the thread count must not matter either
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let b = pool.install(|| run(11));
    let c = run(12);
    assert_eq!(a.len(), 2 * (2 * 3 + 3));
    assert!(a == b, "same seed gave different bytes");
    let scan = "sequences/00/velodyne/000000.bin";
    assert_ne!(a[scan], c[scan], "different seeds gave the same scan");
    assert_ne!(
        a[scan], a["sequences/07/velodyne/000000.bin"],
        "sequences are identical"
    );
}

#[test]
fn frames_in_memory_match_config() {
    let cfg = small(3);
    let sim = SequenceSim::new(&cfg, "05").unwrap();
    assert!(sim.triangles() > 1000);
    let f = sim.scan(2).unwrap();
    assert_eq!(f.scan.len(), f.labels.len());
    assert!(f.scan.len() > 3000 && f.scan.len() <= 16 * 512);
    let max_r = f
        .scan
        .xyz
        .iter()
        .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
        .fold(0.0f32, f32::max);
    assert!(max_r <= cfg.max_range + 0.2, "return at {max_r} m");
    assert!(matches!(sim.scan(3), Err(SimError::FrameOutOfRange { .. })));
    let p = sim.poses();
    assert_eq!(p.len(), 3);
    assert!(p[0].abs_diff_eq(DMat4::IDENTITY, 1e-9));
}

#[test]
fn bad_settings_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let ids = ["00".to_string()];
    let cases = [
        (
            SimConfig {
                frames: 0,
                ..small(1)
            },
            "frames",
        ),
        (
            SimConfig {
                beams: 0,
                ..small(1)
            },
            "beams",
        ),
        (
            SimConfig {
                max_range: f32::NAN,
                ..small(1)
            },
            "max range",
        ),
        (
            SimConfig {
                fov_up_deg: -30.0,
                ..small(1)
            },
            "field of view",
        ),
    ];
    for (cfg, needle) in cases {
        let e = simulate_dataset(dir.path(), &ids, &cfg, |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains(needle), "{e}");
    }
    let e = simulate_dataset(dir.path(), &["x1".to_string()], &small(1), |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("x1"), "{e}");
}
