//! The default simulation against real KITTI frames (issue 11): class
//! shares within a factor of 2, about 120k points per frame, and range and
//! remission distributions of the same shape as in the real frames
//! (`p2net_kitti::REAL_KITTI`, measured on the 20 frames beside the
//! repository; the second test recomputes those numbers when the frames are
//! here).

use p2net_kitti::{Dataset, LabelConfig, REAL_KITTI, ScanStats, StatsSummary};
use p2net_sim::{SequenceSim, SimConfig};

/// Frames of the default 40-frame sequences that the test ray casts: the
/// start, the middle and the end of four sequences (fewer leave the rarer
/// ground classes, parking and other-ground, to the luck of one street).
const SEQUENCES: [&str; 4] = ["00", "01", "02", "03"];
const FRAMES: [usize; 3] = [0, 20, 39];

/// A real class's share (percent) counts for the factor-2 rule from this
/// share on; pole, at 0.5 %, is held to it too.
const RULE_FROM_PERCENT: f64 = 0.5;
/// Points per frame: KITTI's frames hold about 123k.
const POINTS_PER_FRAME: (f64, f64) = (110_000.0, 130_000.0);
/// Each range decile within this factor of the real one.
const RANGE_DECILE_FACTOR: f64 = 1.2;
/// Each remission decile within this of the real one (remission is in
/// [0, 1]; the real deciles run from 0 to 0.43).
const REMISSION_DECILE_TOLERANCE: f64 = 0.05;
/// The shares of returns within 5 m and of remission 0 within this factor.
const SHARE_FACTOR: f64 = 1.5;

fn simulated_stats(config: &LabelConfig) -> ScanStats {
    let cfg = SimConfig::default();
    let lut = config.raw_to_train();
    let mut stats = ScanStats::new(config.num_classes());
    for id in SEQUENCES {
        let sim = SequenceSim::new(&cfg, id).unwrap();
        for f in FRAMES {
            let frame = sim.scan(f).unwrap();
            stats.add_frame(&frame.scan, Some(&frame.labels), &lut);
        }
    }
    stats
}

fn within_factor(value: f64, reference: f64, factor: f64) -> bool {
    value >= reference / factor && value <= reference * factor
}

fn print_beside_real(sim: &StatsSummary) {
    println!(
        "points/frame {} (real {})",
        sim.points_per_frame, REAL_KITTI.points_per_frame
    );
    for (name, share) in &sim.class_shares {
        println!(
            "  {name:<14} {share:6.2} % (real {:5.2})",
            REAL_KITTI.class_percent(name)
        );
    }
    println!(
        "range deciles {:?}\n         real {:?}",
        sim.range_deciles_m, REAL_KITTI.range_deciles_m
    );
    println!(
        "within 5 m {} % (real {})",
        sim.within_5m_percent, REAL_KITTI.within_5m_percent
    );
    println!(
        "remission deciles {:?}\n             real {:?}",
        sim.remission_deciles, REAL_KITTI.remission_deciles
    );
    println!(
        "remission 0: {} % (real {})",
        sim.zero_remission_percent, REAL_KITTI.zero_remission_percent
    );
}

#[test]
fn default_simulation_resembles_real_kitti_frames() {
    let config = LabelConfig::semantic_kitti();
    let sim = simulated_stats(&config).summary(&config);
    print_beside_real(&sim);
    let mut failures = Vec::new();

    for (name, real) in REAL_KITTI.class_shares {
        if *real < RULE_FROM_PERCENT {
            continue;
        }
        let share = sim.class_shares.iter().find(|(n, _)| n == name).unwrap().1;
        if !within_factor(share, *real, 2.0) {
            failures.push(format!("{name}: {share} % of the points, real {real} %"));
        }
    }
    let (lo, hi) = POINTS_PER_FRAME;
    if !(lo..=hi).contains(&sim.points_per_frame) {
        failures.push(format!("{} points per frame", sim.points_per_frame));
    }
    for (k, (s, r)) in sim
        .range_deciles_m
        .iter()
        .zip(REAL_KITTI.range_deciles_m)
        .enumerate()
    {
        if !within_factor(*s, r, RANGE_DECILE_FACTOR) {
            failures.push(format!("range decile {}: {s} m, real {r} m", k + 1));
        }
    }
    // The first decile sits on the edge of the mass at 0 (a tenth of the
    // real points), so it jumps between 0 and 0.1 with the zero share,
    // which is compared below instead.
    let deciles = sim
        .remission_deciles
        .iter()
        .zip(REAL_KITTI.remission_deciles);
    for (k, (s, r)) in deciles.enumerate().skip(1) {
        if (s - r).abs() > REMISSION_DECILE_TOLERANCE {
            failures.push(format!("remission decile {}: {s}, real {r}", k + 1));
        }
    }
    let shares = [
        (
            "within 5 m",
            sim.within_5m_percent,
            REAL_KITTI.within_5m_percent,
        ),
        (
            "remission 0",
            sim.zero_remission_percent,
            REAL_KITTI.zero_remission_percent,
        ),
    ];
    for (what, s, r) in shares {
        if !within_factor(s, r, SHARE_FACTOR) {
            failures.push(format!("{what}: {s} % of the points, real {r} %"));
        }
    }
    assert!(
        failures.is_empty(),
        "unlike the real frames:\n{}",
        failures.join("\n")
    );
}

/// `REAL_KITTI`'s measured numbers are what `ScanStats` finds on the real
/// frames (../shared/realdata, read in place).
#[test]
fn real_kitti_reference_matches_the_real_frames() {
    let Some(root) = p2net_testkit::mini_kitti("real_kitti_reference_matches_the_real_frames")
    else {
        return;
    };
    let config = LabelConfig::semantic_kitti();
    let lut = config.raw_to_train();
    let ds = Dataset::open(&root).unwrap();
    let mut stats = ScanStats::new(config.num_classes());
    for id in ["00", "01"] {
        let seq = ds.sequence(id).unwrap();
        for &f in &seq.frames {
            let scan = seq.read_scan(f).unwrap();
            let labels = seq.read_labels(f, scan.len()).unwrap();
            stats.add_frame(&scan, Some(&labels), &lut);
        }
    }
    let real = stats.summary(&config);
    println!("{real:?}");
    assert_eq!(real.frames, REAL_KITTI.frames);
    assert_eq!(real.points_per_frame, REAL_KITTI.points_per_frame);
    assert_eq!(real.range_deciles_m, REAL_KITTI.range_deciles_m);
    assert_eq!(real.within_5m_percent, REAL_KITTI.within_5m_percent);
    assert_eq!(real.remission_deciles, REAL_KITTI.remission_deciles);
    assert_eq!(
        real.zero_remission_percent,
        REAL_KITTI.zero_remission_percent
    );
    // These 20 frames are one kind of street; their class shares are near
    // the 110 frames' (REAL_KITTI.class_shares) for the large classes.
    for name in [
        "road",
        "vegetation",
        "terrain",
        "sidewalk",
        "building",
        "unlabeled",
        "car",
    ] {
        let share = real.class_shares.iter().find(|(n, _)| n == name).unwrap().1;
        let of_110 = REAL_KITTI.class_percent(name);
        assert!(
            within_factor(share, of_110, 2.0),
            "{name}: {share} % in 20 frames, {of_110} % in 110"
        );
    }
}
