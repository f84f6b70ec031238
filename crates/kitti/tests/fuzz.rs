//! Property tests of every parser of this crate: any input either parses
//! to something that writes back and parses to the same value, or gives a
//! typed error naming the file; none panics. Well-formed values round-trip
//! exactly. Small case counts keep CI fast; the seed is printed.

mod support {
    pub mod runner;
}

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use glam::{DMat4, DVec4};
use p2net_kitti::*;
use proptest::prelude::*;
use support::runner::runner;

const CASES: u32 = 256;

fn tmp_file(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.path().join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn names_file(e: &KittiError, path: &Path) -> bool {
    e.to_string().contains(&path.display().to_string())
}

/// Bytes that are often close to valid: a random prefix of printable
/// characters from `alphabet`, or arbitrary bytes.
fn text_like(alphabet: &'static [u8]) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        prop::collection::vec(prop::sample::select(alphabet), 0..300),
        prop::collection::vec(any::<u8>(), 0..100),
    ]
}

const NUMBERS: &[u8] = b"0123456789 .e-+\nnaif:TrP";

#[test]
fn bin_scans() {
    let mut r = runner("bin", CASES);
    r.run(&prop::collection::vec(any::<u8>(), 0..160), |bytes| {
        let p = Path::new("x.bin");
        match Scan::from_bytes(p, &bytes) {
            Ok(scan) => {
                prop_assert_eq!(scan.len() * 16, bytes.len());
                prop_assert_eq!(scan.to_bytes(), bytes);
            }
            Err(e @ (KittiError::ScanSize { .. } | KittiError::NonFinite { .. })) => {
                prop_assert!(names_file(&e, p));
            }
            Err(e) => prop_assert!(false, "untyped error {e}"),
        }
        Ok(())
    })
    .unwrap();
    let finite = -1e30f32..1e30f32;
    let points = prop::collection::vec(
        [finite.clone(), finite.clone(), finite.clone(), finite],
        0..40,
    );
    r.run(&points, |pts| {
        let scan = Scan {
            xyz: pts.iter().map(|p| [p[0], p[1], p[2]]).collect(),
            remission: pts.iter().map(|p| p[3]).collect(),
        };
        let back = Scan::from_bytes(Path::new("x.bin"), &scan.to_bytes()).unwrap();
        prop_assert_eq!(back, scan);
        Ok(())
    })
    .unwrap();
}

#[test]
fn labels() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = runner("label", CASES);
    r.run(&prop::collection::vec(any::<u8>(), 0..64), |bytes| {
        let p = tmp_file(&dir, "x.label", &bytes);
        match read_labels(&p, None) {
            Ok(labels) => {
                write_labels(&p, &labels).unwrap();
                prop_assert_eq!(std::fs::read(&p).unwrap(), bytes);
            }
            Err(e @ KittiError::LabelSize { .. }) => prop_assert!(names_file(&e, &p)),
            Err(e) => prop_assert!(false, "untyped error {e}"),
        }
        Ok(())
    })
    .unwrap();
    r.run(&prop::collection::vec(any::<u32>(), 0..40), |labels| {
        let p = dir.path().join("y.label");
        write_labels(&p, &labels).unwrap();
        prop_assert_eq!(read_labels(&p, Some(labels.len())).unwrap(), labels.clone());
        let e = read_labels(&p, Some(labels.len() + 1)).unwrap_err();
        let is_count = matches!(e, KittiError::LabelCount { .. });
        prop_assert!(is_count);
        Ok(())
    })
    .unwrap();
}

/// An `.npy` file built from a header dict and a body, both fuzzed.
fn npy_bytes(descr: &str, fortran: bool, shape: &[u64], body: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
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
    bytes
}

#[test]
fn npy_scores() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = runner("npy", CASES);
    let descr = prop::sample::select(vec![
        "<f4", ">f4", "<f8", ">f8", "<f2", ">f2", "<i4", "|u1", "<c8", "f4",
    ]);
    let dims = prop_oneof![0u64..6, Just(u64::MAX), Just(1 << 40), Just(3_000_000_000)];
    let shape = prop::collection::vec(dims, 0..4);
    let fuzzed = (
        descr,
        any::<bool>(),
        shape,
        prop::collection::vec(any::<u8>(), 0..200),
    );
    r.run(
        &(fuzzed, 0usize..600, any::<u8>()),
        |((descr, fortran, shape, body), at, flip)| {
            let mut bytes = npy_bytes(descr, fortran, &shape, &body);
            // Sometimes corrupt one byte of the header or the data.
            if at < bytes.len() && flip != 0 {
                bytes[at] ^= flip;
            }
            let p = tmp_file(&dir, "x.npy", &bytes);
            for read in [read_scores, read_matrix] {
                match read(&p, None, None) {
                    Ok(s) => {
                        prop_assert_eq!(s.data.len(), s.n * s.q);
                        prop_assert!(s.data.iter().all(|v| v.is_finite()));
                        // Whatever was read writes back and reads the same.
                        let back = dir.path().join("back.npy");
                        write_scores(&back, &s, ScoreDtype::F32).unwrap();
                        prop_assert_eq!(read_matrix(&back, Some(s.n), Some(s.q)).unwrap(), s);
                    }
                    Err(e @ KittiError::Scores { .. }) => prop_assert!(names_file(&e, &p)),
                    Err(e) => prop_assert!(false, "untyped error {e}"),
                }
            }
            Ok(())
        },
    )
    .unwrap();
    let matrix = (0usize..12, 1usize..6)
        .prop_flat_map(|(n, q)| (Just(n), Just(q), prop::collection::vec(-1e6f32..1e6, n * q)));
    r.run(&matrix, |(n, q, data)| {
        let s = Scores::new(n, q, data);
        let p = dir.path().join("m.npy");
        write_scores(&p, &s, ScoreDtype::F32).unwrap();
        prop_assert_eq!(read_matrix(&p, Some(n), Some(q)).unwrap(), s.clone());
        // As scores: probabilities stay, anything else is softmaxed.
        let read = read_scores(&p, Some(n), Some(q)).unwrap();
        prop_assert!(n == 0 || are_probabilities(&read));
        if are_probabilities(&s) {
            prop_assert_eq!(read, s);
        }
        Ok(())
    })
    .unwrap();
}

fn mat(v: &[f64]) -> DMat4 {
    DMat4::from_cols(
        DVec4::new(v[0], v[4], v[8], 0.0),
        DVec4::new(v[1], v[5], v[9], 0.0),
        DVec4::new(v[2], v[6], v[10], 0.0),
        DVec4::new(v[3], v[7], v[11], 1.0),
    )
}

#[test]
fn poses_and_times() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = runner("poses.txt / times.txt", CASES);
    r.run(&text_like(NUMBERS), |bytes| {
        let p = tmp_file(&dir, "poses.txt", &bytes);
        match read_poses(&p) {
            Ok(poses) => {
                write_poses(&p, &poses).unwrap();
                prop_assert_eq!(read_poses(&p).unwrap(), poses);
            }
            Err(
                e @ (KittiError::Line { .. }
                | KittiError::BadFormat { .. }
                | KittiError::NotFound { .. }
                | KittiError::BadArgument { .. }),
            ) => {
                prop_assert!(names_file(&e, &p));
            }
            Err(e) => prop_assert!(false, "untyped error {e}"),
        }
        let p = tmp_file(&dir, "times.txt", &bytes);
        match read_times(&p) {
            Ok(times) => {
                write_times(&p, &times).unwrap();
                prop_assert_eq!(read_times(&p).unwrap(), times);
            }
            Err(
                e @ (KittiError::Line { .. }
                | KittiError::BadFormat { .. }
                | KittiError::NotFound { .. }
                | KittiError::BadArgument { .. }),
            ) => {
                prop_assert!(names_file(&e, &p));
            }
            Err(e) => prop_assert!(false, "untyped error {e}"),
        }
        Ok(())
    })
    .unwrap();
    let value = prop_oneof![
        -1e12f64..1e12,
        any::<f64>().prop_filter("finite", |v| v.is_finite())
    ];
    let pose = prop::collection::vec(value.clone(), 12);
    r.run(
        &(
            prop::collection::vec(pose, 0..8),
            prop::collection::vec(value, 0..8),
        ),
        |(poses, times)| {
            let poses: Vec<DMat4> = poses.iter().map(|v| mat(v)).collect();
            let p = dir.path().join("p.txt");
            write_poses(&p, &poses).unwrap();
            // Bit for bit: `{:e}` writes the shortest exact form.
            prop_assert_eq!(read_poses(&p).unwrap(), poses);
            write_times(&p, &times).unwrap();
            prop_assert_eq!(read_times(&p).unwrap(), times);
            Ok(())
        },
    )
    .unwrap();
}

#[test]
fn calib() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = runner("calib.txt", CASES);
    r.run(&text_like(NUMBERS), |mut bytes| {
        // Often a well-formed key so that the numbers get parsed.
        if bytes.len() > 4 && bytes[0] % 2 == 0 {
            bytes.splice(0..0, b"Tr: ".iter().copied());
        }
        let p = tmp_file(&dir, "calib.txt", &bytes);
        match read_calib(&p) {
            Ok(c) => {
                write_calib(&p, &c).unwrap();
                prop_assert_eq!(read_calib(&p).unwrap(), c);
            }
            Err(
                e @ (KittiError::Line { .. }
                | KittiError::Calib { .. }
                | KittiError::BadFormat { .. }
                | KittiError::NotFound { .. }
                | KittiError::BadArgument { .. }),
            ) => prop_assert!(names_file(&e, &p)),
            Err(e) => prop_assert!(false, "untyped error {e}"),
        }
        Ok(())
    })
    .unwrap();
    let row = prop::collection::vec(-1e6f64..1e6, 12);
    r.run(&(prop::collection::vec(row.clone(), 4), row), |(ps, tr)| {
        let mut tr = tr;
        // Keep Tr invertible: a dominant diagonal.
        for (k, d) in [0, 5, 10].into_iter().enumerate() {
            tr[d] = 1e7 + k as f64;
        }
        let projections: [[f64; 12]; 4] =
            std::array::from_fn(|k| ps[k].clone().try_into().unwrap());
        let c = Calib::new(mat(&tr), projections);
        let p = dir.path().join("c.txt");
        write_calib(&p, &c).unwrap();
        prop_assert_eq!(read_calib(&p).unwrap(), c);
        Ok(())
    })
    .unwrap();
}

/// A label config as yaml text, from maps that may or may not be valid.
fn yaml(
    labels: &BTreeMap<u32, String>,
    map: &BTreeMap<u32, u32>,
    inv: &BTreeMap<u32, u32>,
    ignore: &BTreeMap<u32, bool>,
) -> String {
    let m = |items: Vec<String>| format!("{{{}}}", items.join(", "));
    format!(
        "labels: {}\nlearning_map: {}\nlearning_map_inv: {}\nlearning_ignore: {}\n",
        m(labels.iter().map(|(k, v)| format!("{k}: {v:?}")).collect()),
        m(map.iter().map(|(k, v)| format!("{k}: {v}")).collect()),
        m(inv.iter().map(|(k, v)| format!("{k}: {v}")).collect()),
        m(ignore.iter().map(|(k, v)| format!("{k}: {v}")).collect()),
    )
}

#[test]
fn label_yaml() {
    let mut r = runner("label yaml", CASES);
    let id = prop_oneof![0u32..300, Just(0xFFFF), Just(0x1_0000), Just(u32::MAX)];
    let maps = (
        prop::collection::btree_map(id.clone(), "[a-z-]{1,8}", 0..6),
        prop::collection::btree_map(id.clone(), 0u32..6, 0..8),
        prop::collection::btree_map(0u32..6, id, 0..6),
        prop::collection::btree_map(0u32..6, any::<bool>(), 0..6),
    );
    let p = Path::new("fuzz.yaml");
    r.run(&maps, |(labels, map, inv, ignore)| {
        match LabelConfig::from_yaml_str(p, &yaml(&labels, &map, &inv, &ignore)) {
            Ok(c) => {
                let q = c.num_classes();
                prop_assert_eq!(q, inv.len());
                prop_assert_eq!(&c.learning_map, &map);
                prop_assert!(c.learning_map_inv.iter().all(|r| *r <= MAX_RAW_ID));
                let lut = c.raw_to_train();
                for (raw, train) in &map {
                    prop_assert_eq!(lut.get(*raw), Some(*train));
                }
                prop_assert!(
                    c.scored_classes().len() + (0..q).filter(|t| c.is_ignored(*t)).count() == q
                );
                // The config written back from what was read reads the same.
                let inv_back: BTreeMap<u32, u32> = (0..q as u32)
                    .zip(c.learning_map_inv.iter().copied())
                    .collect();
                let ignore_back: BTreeMap<u32, bool> = (0..q as u32)
                    .zip(c.learning_ignore.iter().copied())
                    .collect();
                let again = LabelConfig::from_yaml_str(
                    p,
                    &yaml(&c.labels, &c.learning_map, &inv_back, &ignore_back),
                )
                .unwrap();
                prop_assert_eq!(again.fingerprint(), c.fingerprint());
            }
            Err(e @ KittiError::Config { .. }) => prop_assert!(names_file(&e, p)),
            Err(e) => prop_assert!(false, "untyped error {e}"),
        }
        Ok(())
    })
    .unwrap();
    r.run(
        &text_like(b"labels:learning_map_inv{}[]0123456789, \n-_ab"),
        |bytes| {
            let text = String::from_utf8_lossy(&bytes);
            match LabelConfig::from_yaml_str(p, &text) {
                Ok(c) => prop_assert!(c.num_classes() >= 2),
                Err(e @ KittiError::Config { .. }) => prop_assert!(names_file(&e, p)),
                Err(e) => prop_assert!(false, "untyped error {e}"),
            }
            Ok(())
        },
    )
    .unwrap();
}

#[test]
fn sequence_lists() {
    let mut r = runner("sequence list", CASES);
    r.run(&text_like(b"0123456789,- x"), |bytes| {
        let spec = String::from_utf8_lossy(&bytes);
        match parse_sequence_list(&spec) {
            Ok(ids) => {
                prop_assert!(!ids.is_empty());
                // The ids, joined, are a list that parses to themselves.
                prop_assert_eq!(parse_sequence_list(&ids.join(",")).unwrap(), ids);
            }
            Err(KittiError::SequenceList { .. }) => {}
            Err(e) => prop_assert!(false, "untyped error {e}"),
        }
        Ok(())
    })
    .unwrap();
}

/// One tensor for a safetensors file: name, dtype, shape (its data follows
/// from them).
fn tensor() -> impl Strategy<Value = (String, &'static str, Vec<u64>)> {
    (
        "[a-z._0-9]{1,12}",
        prop::sample::select(vec!["F32", "F16", "I64", "U8", "BF16"]),
        prop::collection::vec(0u64..4, 0..3),
    )
}

fn item_bytes(dtype: &str) -> u64 {
    match dtype {
        "U8" => 1,
        "F16" | "BF16" => 2,
        "F32" => 4,
        _ => 8,
    }
}

/// Safetensors bytes with the entries in the order given (as a hash-map
/// serialiser would) and the data laid out in `layout` order.
fn safetensors_bytes(
    metadata: &[(String, String)],
    tensors: &[(String, &str, Vec<u64>, Vec<u8>)],
    layout: &[usize],
) -> Vec<u8> {
    let mut offsets = vec![(0, 0); tensors.len()];
    let mut data = Vec::new();
    for &k in layout {
        let begin = data.len();
        data.extend_from_slice(&tensors[k].3);
        offsets[k] = (begin, data.len());
    }
    let mut entries: Vec<String> = tensors
        .iter()
        .zip(&offsets)
        .map(|((name, dtype, shape, _), (b, e))| {
            format!(
                "{}:{{\"shape\":{shape:?},\"dtype\":\"{dtype}\",\"data_offsets\":[{b},{e}]}}",
                serde_json_quote(name)
            )
        })
        .collect();
    if !metadata.is_empty() {
        let m: Vec<String> = metadata
            .iter()
            .map(|(k, v)| format!("{}:{}", serde_json_quote(k), serde_json_quote(v)))
            .collect();
        entries.insert(
            entries.len() / 2,
            format!("\"__metadata__\":{{{}}}", m.join(",")),
        );
    }
    let header = format!("{{{}}}", entries.join(","));
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&data);
    out
}

fn serde_json_quote(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

#[test]
fn safetensors_headers() {
    let mut r = runner("safetensors", CASES);
    let files = (
        prop::collection::btree_map("[a-z_]{1,8}", "[ -~]{0,12}", 0..5),
        prop::collection::btree_map("[a-z._0-9]{1,12}", tensor(), 1..6),
        any::<u64>(),
    );
    let p = Path::new("w.safetensors");
    r.run(&files, |(metadata, tensors, shuffle)| {
        let tensors: Vec<(String, &str, Vec<u64>, Vec<u8>)> = tensors
            .into_iter()
            .enumerate()
            .map(|(k, (name, (_, dtype, shape)))| {
                let len = shape.iter().product::<u64>() * item_bytes(dtype);
                (
                    name,
                    dtype,
                    shape,
                    (0..len).map(|b| (b as u8) ^ (k as u8)).collect(),
                )
            })
            .collect();
        let metadata: Vec<(String, String)> = metadata.into_iter().collect();
        // Two files with the same content in different orders.
        let n = tensors.len();
        let forward: Vec<usize> = (0..n).collect();
        let mut other: Vec<usize> = forward.clone();
        other.rotate_left(shuffle as usize % n);
        let mut meta_rev = metadata.clone();
        meta_rev.reverse();
        let mut tensors_rev = tensors.clone();
        tensors_rev.reverse();
        let a = safetensors_bytes(&metadata, &tensors, &forward);
        let b = safetensors_bytes(&meta_rev, &tensors_rev, &other);
        let ca = canonical_safetensors(p, &a).unwrap();
        let cb = canonical_safetensors(p, &b).unwrap();
        prop_assert_eq!(&ca, &cb);
        prop_assert_eq!(canonical_safetensors(p, &ca).unwrap(), ca.clone());
        // The canonical file holds the same tensors with the same data.
        let h = parse_safetensors_header(p, &ca).unwrap();
        prop_assert_eq!(h.data_start % 8, 0);
        prop_assert_eq!(
            h.metadata,
            metadata.iter().cloned().collect::<BTreeMap<_, _>>()
        );
        prop_assert_eq!(h.tensors.len(), n);
        for (name, dtype, shape, data) in &tensors {
            let t = &h.tensors[name];
            prop_assert_eq!(&t.dtype, dtype);
            prop_assert_eq!(&t.shape, shape);
            let got = &ca[h.data_start + t.begin as usize..h.data_start + t.end as usize];
            prop_assert_eq!(got, &data[..]);
        }
        Ok(())
    })
    .unwrap();
    // Corrupted files: any byte changed, or cut short.
    let (meta, tensors) = (
        vec![("format".to_string(), "pt".to_string())],
        vec![
            ("a.weight".to_string(), "F32", vec![2, 3], vec![1u8; 24]),
            ("b".to_string(), "I64", vec![1], vec![2u8; 8]),
        ],
    );
    let good = safetensors_bytes(&meta, &tensors, &[1, 0]);
    let edits = (0..good.len(), any::<u8>(), 0..good.len() + 1);
    r.run(&edits, |(at, flip, cut)| {
        let mut bytes = good.clone();
        bytes[at] ^= flip.max(1);
        bytes.truncate(cut.max(at + 1));
        match parse_safetensors_header(p, &bytes) {
            Ok(h) => {
                let c = canonical_safetensors(p, &bytes).unwrap();
                prop_assert_eq!(
                    parse_safetensors_header(p, &c).unwrap().tensors.len(),
                    h.tensors.len()
                );
            }
            Err(e @ KittiError::Safetensors { .. }) => prop_assert!(names_file(&e, p)),
            Err(e) => prop_assert!(false, "untyped error {e}"),
        }
        Ok(())
    })
    .unwrap();
}
