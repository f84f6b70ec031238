use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::{KittiError, Result};

/// The largest raw id: a label stores it in its low 16 bits.
pub const MAX_RAW_ID: u32 = 0xFFFF;

/// The official configuration shipped with the repository (a copy of
/// SemanticKITTI's `semantic-kitti.yaml`, unchanged).
pub const SEMANTIC_KITTI_YAML: &str = include_str!("../../../config/semantic-kitti.yaml");

#[derive(Deserialize)]
struct RawConfig {
    labels: BTreeMap<u32, String>,
    #[serde(default)]
    color_map: BTreeMap<u32, Vec<i64>>,
    #[serde(default)]
    content: BTreeMap<u32, f64>,
    learning_map: BTreeMap<u32, u32>,
    learning_map_inv: BTreeMap<u32, u32>,
    #[serde(default)]
    learning_ignore: BTreeMap<u32, bool>,
}

/// A label configuration in the format of SemanticKITTI's
/// `semantic-kitti.yaml`. Nothing here assumes 20 classes: the number of
/// train ids q is the size of `learning_map_inv`.
#[derive(Debug, Clone)]
pub struct LabelConfig {
    pub source: PathBuf,
    /// Raw id -> name.
    pub labels: BTreeMap<u32, String>,
    /// Raw id -> colour, BGR as in the file.
    pub color_map_bgr: BTreeMap<u32, [u8; 3]>,
    /// Raw id -> fraction of points in the dataset.
    pub content: BTreeMap<u32, f64>,
    pub learning_map: BTreeMap<u32, u32>,
    /// Train id -> the raw id a method writes.
    pub learning_map_inv: Vec<u32>,
    /// Train id -> left out of the metric.
    pub learning_ignore: Vec<bool>,
}

impl LabelConfig {
    /// The official SemanticKITTI configuration (20 train ids).
    pub fn semantic_kitti() -> LabelConfig {
        LabelConfig::from_yaml_str(
            Path::new("<built-in semantic-kitti.yaml>"),
            SEMANTIC_KITTI_YAML,
        )
        .expect("the built-in label config is valid")
    }

    pub fn from_path(path: &Path) -> Result<LabelConfig> {
        let text = crate::read_text_file(path)?;
        LabelConfig::from_yaml_str(path, &text)
    }

    /// `path` names the source in errors.
    pub fn from_yaml_str(path: &Path, text: &str) -> Result<LabelConfig> {
        let err = |msg: String| KittiError::Config {
            path: path.to_path_buf(),
            msg,
        };
        let raw: RawConfig = serde_yaml::from_str(text).map_err(|e| err(e.to_string()))?;
        let q = raw.learning_map_inv.len();
        if q < 2 {
            return Err(err(format!(
                "learning_map_inv has {q} train ids; need at least 2"
            )));
        }
        let mut learning_map_inv = Vec::with_capacity(q);
        for (expected, (train, rawid)) in raw.learning_map_inv.iter().enumerate() {
            if *train as usize != expected {
                return Err(err(format!(
                    "learning_map_inv keys must be 0..{} without gaps; {expected} is missing",
                    q - 1
                )));
            }
            learning_map_inv.push(*rawid);
        }
        if let Some((rawid, train)) = raw.learning_map.iter().find(|(_, t)| **t as usize >= q) {
            return Err(err(format!(
                "learning_map maps raw id {rawid} to train id {train}, but learning_map_inv has only {q} train ids"
            )));
        }
        if raw.learning_map.is_empty() {
            return Err(err("learning_map is empty".into()));
        }
        // A label keeps its raw id in the low 16 bits, so a larger id can
        // never be read or written; it would also size the lookup table.
        let too_big = |what: &str, id: u32| {
            err(format!(
                "{what} raw id {id} is larger than {MAX_RAW_ID} (labels keep raw ids in 16 bits)"
            ))
        };
        if let Some(id) = raw.learning_map.keys().find(|r| **r > MAX_RAW_ID) {
            return Err(too_big("learning_map", *id));
        }
        if let Some(id) = learning_map_inv.iter().find(|r| **r > MAX_RAW_ID) {
            return Err(too_big("learning_map_inv", *id));
        }
        let learning_ignore = (0..q as u32)
            .map(|t| raw.learning_ignore.get(&t).copied().unwrap_or(false))
            .collect::<Vec<_>>();
        if learning_ignore.iter().all(|i| *i) {
            return Err(err("every train id is ignored: nothing to score".into()));
        }
        let mut color_map_bgr = BTreeMap::new();
        for (rawid, c) in &raw.color_map {
            let ok = c.len() == 3 && c.iter().all(|v| (0..=255).contains(v));
            if !ok {
                return Err(err(format!(
                    "color_map entry {rawid} is not 3 values in 0..255"
                )));
            }
            color_map_bgr.insert(*rawid, [c[0] as u8, c[1] as u8, c[2] as u8]);
        }
        Ok(LabelConfig {
            source: path.to_path_buf(),
            labels: raw.labels,
            color_map_bgr,
            content: raw.content,
            learning_map: raw.learning_map,
            learning_map_inv,
            learning_ignore,
        })
    }

    /// q: the number of train ids (20 for SemanticKITTI).
    pub fn num_classes(&self) -> usize {
        self.learning_map_inv.len()
    }

    /// The train ids that the metric scores, in order.
    pub fn scored_classes(&self) -> Vec<usize> {
        (0..self.num_classes())
            .filter(|&c| !self.learning_ignore[c])
            .collect()
    }

    pub fn is_ignored(&self, train_id: usize) -> bool {
        self.learning_ignore[train_id]
    }

    /// The name of a train id: the name of the raw id it is written as.
    pub fn class_name(&self, train_id: usize) -> String {
        let rawid = self.learning_map_inv[train_id];
        self.labels
            .get(&rawid)
            .cloned()
            .unwrap_or_else(|| format!("class-{train_id}"))
    }

    /// The raw id written for a train id (`learning_map_inv`).
    pub fn train_to_raw(&self, train_id: usize) -> u32 {
        self.learning_map_inv[train_id]
    }

    /// RGB colour of a train id (the file stores BGR). Unknown: grey.
    pub fn train_rgb(&self, train_id: usize) -> [u8; 3] {
        self.raw_rgb(self.learning_map_inv[train_id])
    }

    pub fn raw_rgb(&self, rawid: u32) -> [u8; 3] {
        match self.color_map_bgr.get(&rawid) {
            Some([b, g, r]) => [*r, *g, *b],
            None => [128, 128, 128],
        }
    }

    pub fn raw_to_train(&self) -> RawToTrain {
        RawToTrain::new(self)
    }

    /// A hash of what decides the meaning of scores and predictions (train
    /// ids, their raw ids, names and ignore flags, and the learning map), so
    /// that a model trained under another configuration is recognised.
    pub fn fingerprint(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= *b as u64;
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        };
        for t in 0..self.num_classes() {
            eat(format!(
                "{t}:{}:{}:{};",
                self.learning_map_inv[t],
                self.class_name(t),
                self.learning_ignore[t]
            )
            .as_bytes());
        }
        for (r, t) in &self.learning_map {
            eat(format!("{r}>{t};").as_bytes());
        }
        format!("{h:016x}")
    }
}

/// The official lookup table from raw ids to train ids: `max(raw key) + 100`
/// entries, unknown raw ids map to 0. A raw id past the table is where the
/// official evaluator crashes; `get` returns `None` for it.
#[derive(Debug, Clone)]
pub struct RawToTrain {
    lut: Vec<u32>,
}

impl RawToTrain {
    fn new(config: &LabelConfig) -> RawToTrain {
        let max_key = *config
            .learning_map
            .keys()
            .max()
            .expect("learning_map is not empty");
        let mut lut = vec![0u32; max_key as usize + 100];
        for (rawid, train) in &config.learning_map {
            lut[*rawid as usize] = *train;
        }
        RawToTrain { lut }
    }

    pub fn get(&self, rawid: u32) -> Option<u32> {
        self.lut.get(rawid as usize).copied()
    }

    /// The train id of one raw label word (the instance in the upper half
    /// dropped); `None` for an id beyond the table.
    pub fn train_id(&self, word: u32) -> Option<u32> {
        self.get(crate::semantic_id(word))
    }

    /// The train id of every raw label word of the file `path` (the
    /// instance in the upper half dropped) by the official evaluator's
    /// rule: an id below the table's size that the config does not name is
    /// 0 (unlabeled), an id beyond it is refused, naming the point. Every
    /// reader of ground truth maps through this.
    pub fn train_ids(&self, labels: &[u32], path: &Path) -> Result<Vec<u32>> {
        labels
            .iter()
            .enumerate()
            .map(|(index, &word)| {
                self.train_id(word)
                    .ok_or_else(|| KittiError::RawIdOutOfRange {
                        path: path.to_path_buf(),
                        index,
                        id: crate::semantic_id(word),
                        table: self.table_len(),
                    })
            })
            .collect()
    }

    /// Adds to `counts[c]` the points of the file `path`'s `labels` whose
    /// train id is `c`, by the official rule of [`RawToTrain::train_ids`]
    /// (an id beyond the table is refused). `counts` holds `q` counters.
    pub fn count_train_ids(&self, labels: &[u32], path: &Path, counts: &mut [u64]) -> Result<()> {
        for t in self.train_ids(labels, path)? {
            counts[t as usize] += 1;
        }
        Ok(())
    }

    /// Adds to `counts[c]` the points of `labels` (raw label words, the
    /// instance in the upper half ignored) whose train id is `c`; ids the
    /// map lacks, or beyond `counts`, count as 0.
    pub fn count_into(&self, labels: &[u32], counts: &mut [u64]) {
        for &word in labels {
            let train = self.train_id(word).unwrap_or(0) as usize;
            counts[if train < counts.len() { train } else { 0 }] += 1;
        }
    }

    pub fn table_len(&self) -> usize {
        self.lut.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The official rule, by hand: instance bits dropped, an unknown id
    /// below the table is 0, one beyond it refused naming the point.
    #[test]
    fn train_ids_follow_the_official_rule() {
        let lut = LabelConfig::semantic_kitti().raw_to_train();
        let path = Path::new("x.label");
        let words = [252 | (7 << 16), 60, 300, 0];
        assert_eq!(lut.train_ids(&words, path).unwrap(), [1, 9, 0, 0]);
        let err = lut.train_ids(&[10, 5000], path).unwrap_err();
        assert!(
            matches!(
                err,
                KittiError::RawIdOutOfRange {
                    index: 1,
                    id: 5000,
                    table: 359,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("x.label"), "{err}");
    }

    #[test]
    fn official_config() {
        let c = LabelConfig::semantic_kitti();
        assert_eq!(c.num_classes(), 20);
        assert_eq!(c.scored_classes(), (1..20).collect::<Vec<_>>());
        assert_eq!(c.class_name(1), "car");
        assert_eq!(c.class_name(19), "traffic-sign");
        assert_eq!(c.train_to_raw(9), 40);
        // BGR [245, 150, 100] in the file is RGB (100, 150, 245).
        assert_eq!(c.train_rgb(1), [100, 150, 245]);
        let lut = c.raw_to_train();
        assert_eq!(lut.table_len(), 359);
        assert_eq!(lut.get(252), Some(1)); // moving-car
        assert_eq!(lut.get(60), Some(9)); // lane-marking -> road
        assert_eq!(lut.get(52), Some(0));
        assert_eq!(lut.get(300), Some(0)); // unknown below 359
        assert_eq!(lut.get(358), Some(0));
        assert_eq!(lut.get(359), None);
    }

    #[test]
    fn other_configs_work() {
        let yaml = "labels: {0: a, 5: b, 7: c}\nlearning_map: {0: 0, 5: 1, 7: 2}\nlearning_map_inv: {0: 0, 1: 5, 2: 7}\nlearning_ignore: {0: true, 1: false, 2: false}\ncolor_map: {5: [1, 2, 3]}\n";
        let c = LabelConfig::from_yaml_str(Path::new("x.yaml"), yaml).unwrap();
        assert_eq!(c.num_classes(), 3);
        assert_eq!(c.class_name(2), "c");
        assert_eq!(c.train_rgb(1), [3, 2, 1]);
        assert_eq!(c.raw_to_train().table_len(), 107);
        assert_ne!(c.fingerprint(), LabelConfig::semantic_kitti().fingerprint());
    }

    #[test]
    fn bad_configs_name_the_problem() {
        let cases = [
            (
                "learning_map: {0: 0}\nlearning_map_inv: {0: 0, 2: 1}\nlabels: {}",
                "without gaps",
            ),
            (
                "learning_map: {0: 5}\nlearning_map_inv: {0: 0, 1: 1}\nlabels: {}",
                "train id 5",
            ),
            ("labels: [", "x.yaml"),
            (
                "learning_map: {0: 0}\nlearning_map_inv: {0: 0, 1: 1}\nlabels: {}\ncolor_map: {0: [1, 2]}",
                "color_map",
            ),
        ];
        for (yaml, needle) in cases {
            let e = LabelConfig::from_yaml_str(Path::new("x.yaml"), yaml)
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle) && e.contains("x.yaml"), "{e}");
        }
    }
}
