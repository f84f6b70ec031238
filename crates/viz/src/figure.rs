use image::RgbImage;
use p2net_kitti::LabelConfig;

use crate::{BevView, CHANGED, CORRECT, NEUTRAL, WRONG, compose, legend, render_panel};

/// Class colours of raw labels (instance bits ignored); ignored classes are
/// drawn light grey so that they stand out from no point at all.
pub fn class_colors(config: &LabelConfig, raw: &[u32]) -> Vec<[u8; 3]> {
    let lut = config.raw_to_train();
    raw.iter()
        .map(|&v| match lut.train_id(v) {
            Some(t) if !config.is_ignored(t as usize) => config.train_rgb(t as usize),
            _ => NEUTRAL,
        })
        .collect()
}

/// A cloud with raw labels, in the coordinates of the frame being shown.
pub struct LabelledCloud<'a> {
    pub title: String,
    pub xyz: &'a [[f32; 3]],
    pub raw: &'a [u32],
}

/// The paper's Fig. 3/4 for one frame t: predictions at t-2, t-1 (moved
/// into frame t) and t, the refined prediction, ground truth, where the
/// prediction is right (green) or wrong (red) without and with refinement,
/// and which points the refinement changed (blue). Panels whose data is
/// missing are left out.
pub struct FrameFigure<'a> {
    pub config: &'a LabelConfig,
    pub view: BevView,
    pub xyz: &'a [[f32; 3]],
    pub ground_truth: Option<&'a [u32]>,
    pub prediction: Option<&'a [u32]>,
    pub refined: Option<&'a [u32]>,
    pub previous: Vec<LabelledCloud<'a>>,
    pub refined_name: String,
}

impl FrameFigure<'_> {
    fn correctness(&self, pred: &[u32]) -> (Vec<[u8; 3]>, f64) {
        let lut = self.config.raw_to_train();
        let gt = self.ground_truth.expect("checked by caller");
        // For colours only: an id the table lacks is drawn as unlabeled.
        let train = |v: u32| lut.train_id(v).unwrap_or(0) as usize;
        let (mut right, mut valid) = (0usize, 0usize);
        let colors = gt
            .iter()
            .zip(pred)
            .map(|(g, p)| {
                let g = train(*g);
                if self.config.is_ignored(g) {
                    return NEUTRAL;
                }
                valid += 1;
                if train(*p) == g {
                    right += 1;
                    CORRECT
                } else {
                    WRONG
                }
            })
            .collect();
        (colors, 100.0 * right as f64 / valid.max(1) as f64)
    }

    pub fn render(&self) -> RgbImage {
        let mut panels = Vec::new();
        for prev in &self.previous {
            panels.push(render_panel(
                prev.xyz,
                &class_colors(self.config, prev.raw),
                &self.view,
                &prev.title,
            ));
        }
        let panel = |raw: &[u32], title: &str| {
            render_panel(self.xyz, &class_colors(self.config, raw), &self.view, title)
        };
        if let Some(p) = self.prediction {
            panels.push(panel(p, "prediction t"));
        }
        if let Some(r) = self.refined {
            panels.push(panel(r, &format!("{} t", self.refined_name)));
        }
        if let Some(g) = self.ground_truth {
            panels.push(panel(g, "ground truth t"));
        }
        let mut maps = Vec::new();
        if self.ground_truth.is_some() {
            if let Some(p) = self.prediction {
                let (c, acc) = self.correctness(p);
                maps.push(render_panel(
                    self.xyz,
                    &c,
                    &self.view,
                    &format!("without: {acc:.1}% right"),
                ));
            }
            if let Some(r) = self.refined {
                let (c, acc) = self.correctness(r);
                maps.push(render_panel(
                    self.xyz,
                    &c,
                    &self.view,
                    &format!("with {}: {acc:.1}% right", self.refined_name),
                ));
            }
        }
        if let (Some(p), Some(r)) = (self.prediction, self.refined) {
            let mut changed = 0;
            let colors: Vec<[u8; 3]> = p
                .iter()
                .zip(r)
                .map(|(a, b)| {
                    if p2net_kitti::semantic_id(*a) == p2net_kitti::semantic_id(*b) {
                        NEUTRAL
                    } else {
                        changed += 1;
                        CHANGED
                    }
                })
                .collect();
            maps.push(render_panel(
                self.xyz,
                &colors,
                &self.view,
                &format!("changed: {changed} points"),
            ));
        }
        let cols = panels.len().max(maps.len()).clamp(1, 5);
        // Maps start on a row of their own.
        while !panels.is_empty() && panels.len() % cols != 0 && !maps.is_empty() {
            panels.push(RgbImage::from_pixel(
                self.view.pixels,
                1,
                image::Rgb([235, 235, 235]),
            ));
        }
        panels.extend(maps);
        let entries: Vec<(String, [u8; 3])> = self
            .config
            .scored_classes()
            .into_iter()
            .map(|c| (self.config.class_name(c), self.config.train_rgb(c)))
            .chain([
                ("unlabeled".to_string(), NEUTRAL),
                ("right".to_string(), CORRECT),
                ("wrong".to_string(), WRONG),
                ("changed".to_string(), CHANGED),
            ])
            .collect();
        let per_row = (cols * self.view.pixels as usize / 190).max(3);
        compose(&panels, cols, Some(&legend(&entries, per_row)))
    }
}
