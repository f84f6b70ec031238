//! Round trips of every file type, the pose maths, and the errors that
//! bad files must give.
//!
//! Longer than the ~600 lines the project aims for: one test per file type
//! and per refusal, all on the same small fixtures and helpers below, so a
//! format's round trip and its refusals stay side by side.

use std::path::Path;

use glam::{DMat4, DQuat, DVec3, DVec4};
use p2net_kitti::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SEED: u64 = 20261213;

fn rng() -> ChaCha8Rng {
    println!("seed {SEED}");
    ChaCha8Rng::seed_from_u64(SEED)
}

fn random_rigid(rng: &mut ChaCha8Rng) -> DMat4 {
    let axis = DVec3::new(rng.random(), rng.random(), rng.random::<f64>() + 0.1).normalize();
    let rot = DQuat::from_axis_angle(axis, rng.random_range(-3.0..3.0));
    let t = DVec3::new(
        rng.random_range(-50.0..50.0),
        rng.random_range(-50.0..50.0),
        rng.random_range(-5.0..5.0),
    );
    DMat4::from_rotation_translation(rot, t)
}

/// KITTI's Tr: velodyne (x fwd, y left, z up) -> camera (x right, y down, z fwd), plus an offset.
fn kitti_like_tr() -> DMat4 {
    let r = DMat4::from_cols(
        DVec4::new(0.0, 0.0, 1.0, 0.0),
        DVec4::new(-1.0, 0.0, 0.0, 0.0),
        DVec4::new(0.0, -1.0, 0.0, 0.0),
        DVec4::new(-0.004, -0.076, -0.27, 1.0),
    );
    r * DMat4::from_rotation_z(0.002)
}

#[test]
fn scan_round_trip() {
    let mut rng = rng();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("000000.bin");
    let scan = Scan {
        xyz: (0..1000)
            .map(|_| {
                [
                    rng.random(),
                    rng.random::<f32>() - 0.5,
                    -rng.random::<f32>(),
                ]
            })
            .collect(),
        remission: (0..1000).map(|_| rng.random()).collect(),
    };
    write_scan(&path, &scan).unwrap();
    assert_eq!(std::fs::metadata(&path).unwrap().len(), 16000);
    assert_eq!(read_scan(&path).unwrap(), scan);
    // The layout is x y z r per point, little-endian.
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(
        f32::from_le_bytes(bytes[16..20].try_into().unwrap()),
        scan.xyz[1][0]
    );
    assert_eq!(
        f32::from_le_bytes(bytes[28..32].try_into().unwrap()),
        scan.remission[1]
    );
}

#[test]
fn labels_round_trip_and_split_bits() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("000000.label");
    let labels = vec![10 | (7 << 16), 252, 0, 0xFFFF_FFFF];
    write_labels(&path, &labels).unwrap();
    assert_eq!(read_labels(&path, Some(4)).unwrap(), labels);
    assert_eq!(semantic_id(labels[0]), 10);
    assert_eq!(instance_id(labels[0]), 7);
    assert_eq!(semantic_id(labels[3]), 0xFFFF);
    let e = read_labels(&path, Some(5)).unwrap_err().to_string();
    assert!(
        e.contains("000000.label") && e.contains("4 labels") && e.contains("5 points"),
        "{e}"
    );
}

#[test]
fn poses_calib_times_round_trip_exactly() {
    let mut rng = rng();
    let dir = tempfile::tempdir().unwrap();
    let poses: Vec<DMat4> = (0..5).map(|_| random_rigid(&mut rng)).collect();
    write_poses(&dir.path().join("poses.txt"), &poses).unwrap();
    assert_eq!(read_poses(&dir.path().join("poses.txt")).unwrap(), poses);
    let p = [
        [rng.random::<f64>(); 12],
        [1.0; 12],
        [2.0; 12],
        [3.5e-7; 12],
    ];
    let calib = Calib::new(kitti_like_tr(), p);
    write_calib(&dir.path().join("calib.txt"), &calib).unwrap();
    let back = read_calib(&dir.path().join("calib.txt")).unwrap();
    assert_eq!(back, calib);
    assert_eq!(back.cam_from_velo(), kitti_like_tr());
    let times = vec![0.0, 0.1, 0.2000000001];
    write_times(&dir.path().join("times.txt"), &times).unwrap();
    assert_eq!(read_times(&dir.path().join("times.txt")).unwrap(), times);
}

#[test]
fn kitti_calib_text_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("calib.txt");
    std::fs::write(
        &path,
        "P0: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00\n\
         Tr: 4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 -7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01\n",
    )
    .unwrap();
    let c = read_calib(&path).unwrap();
    let tr = c.cam_from_velo();
    // The velodyne x axis (forward) points along camera z (forward).
    let fwd = tr.transform_vector3(DVec3::X);
    assert!((fwd.z - 0.99997).abs() < 1e-4, "{fwd}");
    assert_eq!(
        tr.col(3).truncate(),
        DVec3::new(
            -1.198459927713e-02,
            -5.403984729748e-02,
            -2.921968648686e-01
        )
    );
}

#[test]
fn a_point_moves_between_frames_through_tr_and_back() {
    let mut rng = rng();
    let tr = kitti_like_tr();
    let world_cam_from_cam: Vec<DMat4> = (0..3).map(|_| random_rigid(&mut rng)).collect();
    let poses = SequencePoses::new(tr, &world_cam_from_cam);
    // A point fixed in the world (velo of scan 0), seen from scans 1 and 2.
    let p_world = DVec3::new(3.0, -2.0, 1.5);
    let p1 = poses.world_from_velo(1).inverse().transform_point3(p_world);
    let p2 = poses.world_from_velo(2).inverse().transform_point3(p_world);
    // Moving scan 1's observation into scan 2's coordinates gives scan 2's.
    let moved = poses.velo_t_from_velo_u(2, 1).transform_point3(p1);
    assert!((moved - p2).length() < 1e-9, "{moved} vs {p2}");
    // And by hand, the camera way: velo1 -> cam1 -> cam0(world) -> cam2 -> velo2.
    let by_hand = tr.inverse() * world_cam_from_cam[2].inverse() * world_cam_from_cam[1] * tr;
    assert!((by_hand.transform_point3(p1) - p2).length() < 1e-9);
    // A known case: the camera moved 2 m forward (cam z) between scans 0 and 1;
    // a point 10 m ahead of the velodyne in scan 0 is 8 m ahead in scan 1.
    // (Tr without its small extra rotation, so camera z is exactly velodyne x.)
    let tr_axes = tr * DMat4::from_rotation_z(-0.002);
    let poses = SequencePoses::new(
        tr_axes,
        &[
            DMat4::IDENTITY,
            DMat4::from_translation(DVec3::new(0.0, 0.0, 2.0)),
        ],
    );
    let ahead = poses
        .velo_t_from_velo_u(1, 0)
        .transform_point3(DVec3::new(10.0, 0.0, 0.0));
    assert!(
        (ahead - DVec3::new(8.0, 0.0, 0.0)).length() < 1e-9,
        "{ahead}"
    );
    // Frame 0's world_from_velo is the identity when P_0 is.
    assert!(poses.world_from_velo(0).abs_diff_eq(DMat4::IDENTITY, 1e-12));
}

#[test]
fn scores_round_trip_f32_and_f16() {
    let mut rng = rng();
    let dir = tempfile::tempdir().unwrap();
    let data: Vec<f32> = (0..7 * 20).map(|_| rng.random()).collect();
    let mut scores = Scores::new(7, 20, data);
    // Rows that are probabilities come back as they are.
    for row in scores.data.chunks_exact_mut(20) {
        let sum: f32 = row.iter().sum();
        row.iter_mut().for_each(|v| *v /= sum);
    }
    let p32 = dir.path().join("a.npy");
    write_scores(&p32, &scores, ScoreDtype::F32).unwrap();
    assert_eq!(read_scores(&p32, Some(7), Some(20)).unwrap(), scores);
    assert_eq!(read_matrix(&p32, Some(7), Some(20)).unwrap(), scores);
    let p16 = dir.path().join("b.npy");
    write_scores(&p16, &scores, ScoreDtype::F16).unwrap();
    let back = read_scores(&p16, Some(7), Some(20)).unwrap();
    for (a, b) in back.data.iter().zip(&scores.data) {
        assert!((a - b).abs() <= 1e-3, "{a} vs {b}");
    }
    // numpy's header: a reader outside Rust sees the right dtype and shape.
    let bytes = std::fs::read(&p16).unwrap();
    let header = String::from_utf8_lossy(&bytes[..128]);
    assert!(
        header.contains("'descr': '<f2'") && header.contains("'shape': (7, 20"),
        "{header}"
    );
    let e = read_scores(&p32, Some(8), Some(20))
        .unwrap_err()
        .to_string();
    assert!(e.contains("a.npy") && e.contains("8 points"), "{e}");
    let e = read_scores(&p32, Some(7), Some(19))
        .unwrap_err()
        .to_string();
    assert!(e.contains("a.npy") && e.contains("20 classes"), "{e}");
}

/// Writes a numpy file by hand, for dtypes and layouts we never write.
fn raw_npy(path: &Path, descr: &str, fortran: bool, shape: &str, body: &[u8]) {
    let mut header = format!(
        "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
        if fortran { "True" } else { "False" }
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(body);
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn scores_layouts_and_bad_scores() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.npy");
    let body = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    // Fortran order: column after column.
    raw_npy(
        &p,
        "<f4",
        true,
        "(2, 3)",
        &body(&[1.0, 4.0, 2.0, 5.0, 3.0, 6.0]),
    );
    assert_eq!(
        read_matrix(&p, None, None).unwrap().data,
        vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    );
    let cases: Vec<(&str, bool, &str, Vec<u8>, &str)> = vec![
        ("<i4", false, "(1, 2)", vec![0; 8], "dtype"),
        (
            "<f8",
            false,
            "(1, 2)",
            1e39f64.to_le_bytes().repeat(2),
            "float32's range",
        ),
        (
            "<f4",
            false,
            "(1000000000, 20)",
            body(&[0.5]),
            "header claims",
        ),
        ("<f4", false, "(2,)", body(&[0.5, 0.5]), "2 dimensions"),
        ("<f4", false, "(1, 2)", body(&[f32::NAN, 0.5]), "non-finite"),
        ("<f4", false, "(1, 2)", body(&[0.5]), "s.npy"),
    ];
    for (descr, fortran, shape, data, needle) in cases {
        raw_npy(&p, descr, fortran, shape, &data);
        let e = read_scores(&p, None, None).unwrap_err().to_string();
        assert!(
            e.contains(needle) && e.contains("s.npy"),
            "{descr} {shape}: {e}"
        );
    }
}

/// numpy's default float64 and big-endian files are converted; the values
/// are the same as the float32 little-endian file's.
#[test]
fn scores_in_any_float_dtype_and_byte_order() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.npy");
    let want = [0.25f32, 0.75, 1.0, 0.0, 0.5, 0.5];
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("<f4", want.iter().flat_map(|v| v.to_le_bytes()).collect()),
        (">f4", want.iter().flat_map(|v| v.to_be_bytes()).collect()),
        (
            "<f8",
            want.iter()
                .flat_map(|v| (*v as f64).to_le_bytes())
                .collect(),
        ),
        (
            ">f8",
            want.iter()
                .flat_map(|v| (*v as f64).to_be_bytes())
                .collect(),
        ),
        (
            "<f2",
            want.iter()
                .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
                .collect(),
        ),
        (
            ">f2",
            want.iter()
                .flat_map(|v| half::f16::from_f32(*v).to_be_bytes())
                .collect(),
        ),
    ];
    for (descr, body) in cases {
        raw_npy(&p, descr, false, "(3, 2)", &body);
        let s = read_scores(&p, Some(3), Some(2)).unwrap();
        assert_eq!(s.data, want, "{descr}");
        // Fortran order too: the same values column after column.
        let mut cols = Vec::new();
        let item = body.len() / 6;
        for c in 0..2 {
            for i in 0..3 {
                let k = (i * 2 + c) * item;
                cols.extend_from_slice(&body[k..k + item]);
            }
        }
        raw_npy(&p, descr, true, "(3, 2)", &cols);
        assert_eq!(
            read_scores(&p, Some(3), Some(2)).unwrap().data,
            want,
            "{descr} F"
        );
    }
}

/// Rows that are not probabilities (logits, or not summing to 1) make the
/// whole file go through a softmax, computed here by hand.
#[test]
fn logits_are_turned_into_probabilities() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("logits.npy");
    // Row 0 would pass as probabilities, row 1 does not: both are softmaxed.
    let logits = [0.5f32, 0.5, 0.0, 2.0];
    raw_npy(
        &p,
        "<f8",
        false,
        "(2, 2)",
        &logits
            .iter()
            .flat_map(|v| (*v as f64).to_le_bytes())
            .collect::<Vec<u8>>(),
    );
    let s = read_scores(&p, None, None).unwrap();
    let e2 = 2f64.exp();
    let want = [0.5, 0.5, 1.0 / (1.0 + e2), e2 / (1.0 + e2)];
    for (a, b) in s.data.iter().zip(want) {
        assert!((*a as f64 - b).abs() < 1e-7, "{:?} vs {want:?}", s.data);
    }
    assert!(are_probabilities(&s));
    // read_matrix keeps the values as stored.
    assert_eq!(read_matrix(&p, None, None).unwrap().data, logits);
    // Sums off by more than the tolerance count as not probabilities.
    let off = Scores::new(1, 2, vec![0.5, 0.52]);
    assert!(!are_probabilities(&off));
    let near = Scores::new(1, 2, vec![0.5, 0.5 + PROBABILITY_SUM_TOLERANCE / 2.0]);
    assert!(are_probabilities(&near));
    // Huge logits do not overflow.
    let mut big = Scores::new(1, 3, vec![1000.0, 999.0, -1e30]);
    softmax_rows(&mut big.data, 3);
    let e = (-1f64).exp();
    assert!(
        (big.data[0] as f64 - 1.0 / (1.0 + e)).abs() < 1e-7,
        "{:?}",
        big.data
    );
    assert_eq!(big.data[2], 0.0);
}

/// A file far larger than any scan (sparse: it takes no disk space) is
/// refused before anything is allocated for it; a safetensors header that
/// claims more bytes than the file has is refused too.
#[test]
fn huge_files_and_headers_are_refused_without_allocating() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["huge.bin", "huge.label", "huge.npy", "poses.txt"] {
        let p = dir.path().join(name);
        let f = std::fs::File::create(&p).unwrap();
        f.set_len(1 << 40).unwrap();
        let e = match name {
            "huge.bin" => read_scan(&p).unwrap_err(),
            "huge.label" => read_labels(&p, None).unwrap_err(),
            "huge.npy" => read_scores(&p, None, None).unwrap_err(),
            _ => read_poses(&p).unwrap_err(),
        }
        .to_string();
        assert!(
            e.contains(name) && e.contains("1099511627776 bytes") && e.contains("1073741824"),
            "{e}"
        );
    }
    let p = dir.path().join("w.safetensors");
    let mut bytes = (1u64 << 60).to_le_bytes().to_vec();
    bytes.extend_from_slice(b"{}");
    let e = parse_safetensors_header(&p, &bytes)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("w.safetensors") && e.contains("claims 1152921504606846976 bytes"),
        "{e}"
    );
    // A tensor whose shape claims more data than there is.
    let header = br#"{"t":{"dtype":"F32","shape":[1000000000000],"data_offsets":[0,4]}}"#;
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header);
    bytes.extend_from_slice(&[0; 4]);
    let e = parse_safetensors_header(&p, &bytes)
        .unwrap_err()
        .to_string();
    assert!(e.contains("needs 4000000000000 bytes"), "{e}");
}

#[test]
fn bad_files_give_errors_that_name_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("a.bin"), [0u8; 17]).unwrap();
    let e = read_scan(&d.join("a.bin")).unwrap_err().to_string();
    assert!(e.contains("a.bin") && e.contains("multiple of 16"), "{e}");

    let mut bytes = vec![0u8; 32];
    bytes[20..24].copy_from_slice(&f32::INFINITY.to_le_bytes());
    std::fs::write(d.join("b.bin"), &bytes).unwrap();
    let e = read_scan(&d.join("b.bin")).unwrap_err().to_string();
    assert!(
        e.contains("b.bin") && e.contains("point 1") && e.contains("y = inf"),
        "{e}"
    );

    std::fs::write(d.join("c.label"), [0u8; 6]).unwrap();
    let e = read_labels(&d.join("c.label"), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("c.label") && e.contains("multiple of 4"), "{e}");

    let row = "1 0 0 0 0 1 0 0 0 0 1 0\n";
    std::fs::write(
        d.join("poses.txt"),
        format!("{row}{row}1 0 0 x 0 1 0 0 0 0 1 0\n"),
    )
    .unwrap();
    let e = read_poses(&d.join("poses.txt")).unwrap_err().to_string();
    assert!(
        e.contains("poses.txt, line 3") && e.contains("\"x\""),
        "{e}"
    );
    std::fs::write(d.join("poses.txt"), format!("{row}1 0 0\n")).unwrap();
    let e = read_poses(&d.join("poses.txt")).unwrap_err().to_string();
    assert!(
        e.contains("line 2") && e.contains("expected 12 numbers, found 3"),
        "{e}"
    );

    std::fs::write(d.join("calib.txt"), format!("P0: {row}")).unwrap();
    let e = read_calib(&d.join("calib.txt")).unwrap_err().to_string();
    assert!(e.contains("calib.txt") && e.contains("no `Tr`"), "{e}");
    std::fs::write(d.join("calib.txt"), "Tr: 1 0 0 0 1 0 0 0 0 0 0 0\n").unwrap();
    let e = read_calib(&d.join("calib.txt")).unwrap_err().to_string();
    assert!(e.contains("not invertible"), "{e}");
    std::fs::write(d.join("calib.txt"), "Tr 1 0 0 0 1 0 0 0 0 0 0 0\n").unwrap();
    let e = read_calib(&d.join("calib.txt")).unwrap_err().to_string();
    assert!(e.contains("line 1"), "{e}");

    let e = read_scan(&d.join("missing.bin")).unwrap_err().to_string();
    assert!(e.contains("missing.bin"), "{e}");
}

#[test]
fn dataset_index_and_pose_count() {
    let dir = tempfile::tempdir().unwrap();
    let ds = Dataset::new(dir.path());
    let scan = Scan {
        xyz: vec![[1.0, 2.0, 3.0]],
        remission: vec![0.5],
    };
    for f in [0u32, 1, 2] {
        write_scan(
            &ds.sequence_dir("08")
                .join("velodyne")
                .join(frame_file_name(f, "bin")),
            &scan,
        )
        .unwrap();
    }
    std::fs::write(ds.sequence_dir("08").join("velodyne/notes.txt"), "x").unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.sequence_ids().unwrap(), ["08"]);
    let seq = ds.sequence("08").unwrap();
    assert_eq!(seq.frames, [0, 1, 2]);
    assert_eq!(seq.read_scan(2).unwrap(), scan);
    let e = ds.sequence("09").unwrap_err().to_string();
    assert!(
        e.contains("sequence 09 does not exist") && e.contains("08"),
        "{e}"
    );
    write_calib(
        &seq.calib_path(),
        &Calib::new(kitti_like_tr(), [[0.0; 12]; 4]),
    )
    .unwrap();
    write_poses(&seq.poses_path(), &[DMat4::IDENTITY; 2]).unwrap();
    let e = seq.poses().unwrap_err().to_string();
    assert!(
        e.contains("poses.txt") && e.contains("2 poses for 3 scans"),
        "{e}"
    );
    write_poses(&seq.poses_path(), &[DMat4::IDENTITY; 3]).unwrap();
    assert_eq!(seq.poses().unwrap().len(), 3);
    let e = Dataset::open(dir.path().join("nope"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no `sequences/`"), "{e}");
}

#[test]
fn atomic_write_leaves_no_partial_file_on_failure() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.label");
    std::fs::write(&path, b"old").unwrap();
    let r = atomic_write(&path, |w| {
        w.write_all(b"half")?;
        Err(std::io::Error::other("disk on fire"))
    });
    assert!(r.unwrap_err().to_string().contains("disk on fire"));
    assert_eq!(std::fs::read(&path).unwrap(), b"old");
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(left.len(), 1, "temporary file left behind");
}

/// Every reader, fed random bytes, returns Ok or an error: never a panic.
#[test]
fn readers_never_panic_on_random_bytes() {
    let mut rng = rng();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f");
    for i in 0..400 {
        let n = rng.random_range(0..200);
        let mut bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
        if i % 4 == 0 {
            // Start like a real npy file, then garbage.
            let mut head = b"\x93NUMPY\x01\x00\x76\x00{'descr': '<f4', 'fortran_order': False, 'shape': (3, 2), }".to_vec();
            head.append(&mut bytes);
            bytes = head;
        } else if i % 4 == 1 {
            bytes = bytes
                .iter()
                .map(|b| b"0123456789 .e-\n:Tr"[(*b as usize) % 18])
                .collect();
        }
        std::fs::write(&p, &bytes).unwrap();
        let _ = read_scan(&p);
        let _ = read_labels(&p, Some(3));
        let _ = read_poses(&p);
        let _ = read_calib(&p);
        let _ = read_times(&p);
        let _ = read_scores(&p, None, None);
        let _ = LabelConfig::from_path(&p);
    }
}

#[test]
fn a_frame_subset_links_scans_and_keeps_the_poses() {
    let mut rng = rng();
    let dir = tempfile::tempdir().unwrap();
    let ds = Dataset::new(dir.path().join("src"));
    let seq_dir = ds.sequence_dir("07");
    let n = 9u32;
    for f in 0..n {
        // Scan f has f + 1 points, so each link's target is recognisable.
        let k = f as usize + 1;
        let scan = Scan {
            xyz: vec![[f as f32, 0.0, 0.0]; k],
            remission: vec![0.5; k],
        };
        write_scan(&seq_dir.join(format!("velodyne/{f:06}.bin")), &scan).unwrap();
        write_labels(&seq_dir.join(format!("labels/{f:06}.label")), &vec![f; k]).unwrap();
    }
    let poses: Vec<DMat4> = (0..n).map(|_| random_rigid(&mut rng)).collect();
    let times: Vec<f64> = (0..n).map(|f| 0.1 * f as f64).collect();
    write_poses(&seq_dir.join("poses.txt"), &poses).unwrap();
    write_times(&seq_dir.join("times.txt"), &times).unwrap();
    write_calib(
        &seq_dir.join("calib.txt"),
        &Calib::new(kitti_like_tr(), [[0.0; 12]; 4]),
    )
    .unwrap();
    let seq = ds.sequence("07").unwrap();

    // Every 3rd of 0..9 is 0, 3, 6; at most 2: 0, 3. Then all: 0, 3, 6.
    let pick = |max_frames| FrameSelection {
        stride: 3,
        max_frames,
    };
    assert_eq!(pick(Some(2)).pick(&seq.frames), [0, 3]);
    assert_eq!(FrameSelection::ALL.pick(&seq.frames), seq.frames);
    let out = Dataset::new(dir.path().join("sub"));
    let out_dir = out.sequence_dir("07");
    for (max, want) in [(None, vec![0u32, 3, 6]), (Some(2), vec![0, 3])] {
        let frames = pick(max).pick(&seq.frames);
        assert_eq!(frames, want);
        write_frame_subset(&seq, &frames, &out_dir).unwrap();
        let sub = out.sequence("07").unwrap();
        // A longer earlier subset leaves no frames behind.
        assert_eq!(sub.frames, (0..want.len() as u32).collect::<Vec<_>>());
        let sub_poses = sub.poses().unwrap();
        let src_poses = seq.poses().unwrap();
        assert_eq!(
            read_times(&out_dir.join("times.txt")).unwrap().len(),
            want.len()
        );
        for (i, &f) in want.iter().enumerate() {
            let scan = sub.read_scan(i as u32).unwrap();
            assert_eq!(scan.len(), f as usize + 1);
            assert_eq!(sub.read_labels(i as u32, scan.len()).unwrap()[0], f);
            assert_eq!(
                read_times(&out_dir.join("times.txt")).unwrap()[i],
                times[f as usize]
            );
            assert_eq!(
                sub_poses.world_from_velo(i),
                src_poses.world_from_velo(f as usize)
            );
        }
    }
    // A directory with real files is not overwritten; neither is the source.
    let err = write_frame_subset(&seq, &[0], &seq_dir)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("source") || err.contains("not a link"),
        "{err}"
    );
    let other = ds.sequence_dir("08");
    write_scan(
        &other.join("velodyne/000005.bin"),
        &seq.read_scan(0).unwrap(),
    )
    .unwrap();
    let err = write_frame_subset(&seq, &[0], &other)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("000005.bin") && err.contains("not a link"),
        "{err}"
    );
    // A missing pose line is named.
    let short = Dataset::new(dir.path().join("short"));
    let short_dir = short.sequence_dir("07");
    write_scan(
        &short_dir.join("velodyne/000000.bin"),
        &seq.read_scan(0).unwrap(),
    )
    .unwrap();
    write_scan(
        &short_dir.join("velodyne/000001.bin"),
        &seq.read_scan(0).unwrap(),
    )
    .unwrap();
    write_poses(&short_dir.join("poses.txt"), &poses[..1]).unwrap();
    let err = write_frame_subset(
        &short.sequence("07").unwrap(),
        &[0, 1],
        &dir.path().join("o"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("poses.txt") && err.contains("scan 000001"),
        "{err}"
    );
}
