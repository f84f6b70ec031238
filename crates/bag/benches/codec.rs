//! Decode + encode of one ~120k-point cloud, what `bag refine` adds to a
//! frame beyond `p2net refine`'s work: the PointCloud2 with x, y, z,
//! intensity and 20 `prob_*` fields (96 bytes a point, as the test bags
//! of the real KITTI frames) decoded to points and scores, and the refined
//! cloud (x, y, z, intensity, label, confidence) encoded. The issue's
//! target: <= 5 ms per cloud.
//!
//! `cargo bench -p p2net-bag --bench codec`

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use p2net_bag::{
    Datatype, Header, PointCloud2, PointField, ScoreFields, Time, cloud_points, cloud_scores,
    encode_pointcloud2, encode_refined,
};

const POINTS: usize = 122_000;
const Q: usize = 20;

/// A KITTI-sized cloud: float32 fields, `big` for big-endian, `f64_xyz`
/// for float64 coordinates.
fn cloud_bytes(big: bool, f64_xyz: bool) -> Vec<u8> {
    let xyz_size = if f64_xyz { 8 } else { 4 };
    let mut fields = Vec::new();
    let mut off = 0u32;
    for name in ["x", "y", "z"] {
        let datatype = if f64_xyz {
            Datatype::Float64
        } else {
            Datatype::Float32
        };
        fields.push(PointField {
            name: name.into(),
            offset: off,
            datatype: datatype as u8,
            count: 1,
        });
        off += xyz_size;
    }
    fields.push(PointField {
        name: "intensity".into(),
        offset: off,
        datatype: Datatype::Float32 as u8,
        count: 1,
    });
    off += 4;
    for c in 0..Q {
        fields.push(PointField {
            name: format!("prob_{c}"),
            offset: off,
            datatype: Datatype::Float32 as u8,
            count: 1,
        });
        off += 4;
    }
    let step = off as usize;
    let header = Header {
        stamp: Time {
            sec: 1_700_000_000,
            nanosec: 5,
        },
        frame_id: "velodyne".into(),
    };
    let mut msg = encode_pointcloud2(&header, 1, POINTS as u32, &fields, off, true, |data| {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        for p in data.chunks_exact_mut(step) {
            let mut o = 0;
            for _ in 0..3 {
                let v = next() * 80.0 - 40.0;
                if f64_xyz {
                    let b = if big {
                        (v as f64).to_be_bytes()
                    } else {
                        (v as f64).to_le_bytes()
                    };
                    p[o..o + 8].copy_from_slice(&b);
                } else {
                    let b = if big {
                        v.to_be_bytes()
                    } else {
                        v.to_le_bytes()
                    };
                    p[o..o + 4].copy_from_slice(&b);
                }
                o += xyz_size as usize;
            }
            let mut put = |o: usize, v: f32| {
                let b = if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                };
                p[o..o + 4].copy_from_slice(&b);
            };
            put(o, next());
            for c in 0..Q {
                put(o + 4 + 4 * c, 1.0 / Q as f32);
            }
        }
    });
    if big {
        // is_bigendian: the bool after the fields' last (4-aligned) count,
        // then padding, point_step, row_step and data's length: 16 bytes
        // before the data.
        let data_at = {
            let c = PointCloud2::decode(&msg).unwrap();
            c.data.as_ptr() as usize - msg.as_ptr() as usize
        };
        msg[data_at - 16] = 1;
    }
    msg
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("bag codec, 122k points");
    g.sample_size(20);
    // glibc raises its mmap threshold after the first large free, so a
    // cloud's buffers come from the heap from then on (as in `bag refine`
    // after its first frames): a warm-up pass before anything is timed.
    for (big, f64_xyz) in [(false, false), (true, true)] {
        let msg = cloud_bytes(big, f64_xyz);
        let cloud = PointCloud2::decode(&msg).unwrap();
        black_box(cloud_points(&cloud).unwrap().scan());
    }
    for (name, big, f64_xyz) in [("f32 LE", false, false), ("f64 xyz BE", true, true)] {
        let msg = cloud_bytes(big, f64_xyz);
        let cloud = PointCloud2::decode(&msg).unwrap();
        assert_eq!(cloud.is_bigendian, big, "{name}");
        let points = cloud_points(&cloud).unwrap();
        assert_eq!(points.len(), POINTS);
        let fields = ScoreFields::default();
        let labels = vec![40u32; POINTS];
        let confidence = vec![0.5f32; POINTS];
        g.bench_function(format!("{name}: decode points"), |b| {
            b.iter(|| {
                let cloud = PointCloud2::decode(black_box(&msg)).unwrap();
                black_box(cloud_points(&cloud).unwrap().scan())
            });
        });
        g.bench_function(format!("{name}: decode scores"), |b| {
            b.iter(|| black_box(cloud_scores(&cloud, &points.kept, &fields, Q).unwrap()));
        });
        g.bench_function(format!("{name}: encode refined"), |b| {
            b.iter(|| {
                black_box(encode_refined(
                    &points,
                    1,
                    POINTS as u32,
                    &labels,
                    &confidence,
                ))
            });
        });
        g.bench_function(format!("{name}: decode + encode"), |b| {
            b.iter(|| {
                let cloud = PointCloud2::decode(black_box(&msg)).unwrap();
                let points = cloud_points(&cloud).unwrap();
                let scan = points.scan();
                let scores = cloud_scores(&cloud, &points.kept, &fields, Q).unwrap();
                black_box((scan, scores));
                black_box(encode_refined(
                    &points,
                    1,
                    POINTS as u32,
                    &labels,
                    &confidence,
                ))
            });
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
