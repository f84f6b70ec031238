//! Figures of LiDAR frames: bird's-eye PNG panels (as in the paper's
//! Fig. 3 and 4) and coloured binary PLY for 3D viewers.

mod figure;
mod font;
mod plot;
mod ply;

pub use figure::{FrameFigure, LabelledCloud, class_colors};
pub use font::{TEXT_HEIGHT, draw_text, text_width};
pub use plot::{Series, line_plot};
pub use ply::{PlyProperty, write_ply};

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};

#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error(transparent)]
    Kitti(#[from] p2net_kitti::KittiError),
    #[error("{path}: PNG encoding failed: {msg}")]
    Png { path: PathBuf, msg: String },
    #[error("{what}: {found} values for {points} points")]
    Length {
        what: String,
        found: usize,
        points: usize,
    },
}

pub const BACKGROUND: [u8; 3] = [255, 255, 255];
pub const CORRECT: [u8; 3] = [40, 170, 60];
pub const WRONG: [u8; 3] = [220, 30, 30];
pub const CHANGED: [u8; 3] = [30, 80, 230];
pub const NEUTRAL: [u8; 3] = [205, 205, 205];

/// A square bird's-eye window in the frame's Velodyne coordinates: x
/// (forward) points up in the image, y (left) points left.
#[derive(Debug, Clone, Copy)]
pub struct BevView {
    pub center: [f32; 2],
    pub half_extent_m: f32,
    pub pixels: u32,
}

impl Default for BevView {
    fn default() -> Self {
        BevView {
            center: [10.0, 0.0],
            half_extent_m: 35.0,
            pixels: 480,
        }
    }
}

impl BevView {
    /// Pixel (column, row) of a point, or None outside the window.
    pub fn pixel(&self, p: [f32; 3]) -> Option<(u32, u32)> {
        let scale = self.pixels as f32 / (2.0 * self.half_extent_m);
        let col = (self.half_extent_m - (p[1] - self.center[1])) * scale;
        let row = (self.half_extent_m - (p[0] - self.center[0])) * scale;
        let n = self.pixels as f32;
        (col >= 0.0 && row >= 0.0 && col < n && row < n).then_some((col as u32, row as u32))
    }
}

/// One panel: the points splatted from low to high, so roofs and crowns
/// cover the ground under them, with a title bar above.
pub fn render_panel(xyz: &[[f32; 3]], colors: &[[u8; 3]], view: &BevView, title: &str) -> RgbImage {
    let title_h = 2 * TEXT_HEIGHT + 8;
    let mut img = RgbImage::from_pixel(view.pixels, view.pixels + title_h, Rgb(BACKGROUND));
    let mut order: Vec<usize> = (0..xyz.len()).collect();
    order.sort_by(|a, b| xyz[*a][2].total_cmp(&xyz[*b][2]));
    for i in order {
        if let Some((c, r)) = view.pixel(xyz[i]) {
            for (dc, dr) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (x, y) = (c + dc, r + dr + title_h);
                if x < img.width() && y < img.height() {
                    img.put_pixel(x, y, Rgb(colors[i]));
                }
            }
        }
    }
    // The sensor position, as a small black cross.
    if let Some((c, r)) = view.pixel([0.0, 0.0, 0.0]) {
        for d in -3i32..=3 {
            for (x, y) in [(c as i32 + d, r as i32), (c as i32, r as i32 + d)] {
                if x >= 0
                    && y >= 0
                    && (x as u32) < img.width()
                    && (y as u32 + title_h) < img.height()
                {
                    img.put_pixel(x as u32, y as u32 + title_h, Rgb([0, 0, 0]));
                }
            }
        }
    }
    draw_text(&mut img, 6, 4, title, 2, [0, 0, 0]);
    img
}

/// Panels in a grid of `cols` columns with a gap, then `footer` (a legend)
/// below, left-aligned.
pub fn compose(panels: &[RgbImage], cols: usize, footer: Option<&RgbImage>) -> RgbImage {
    let gap = 8;
    let cols = cols.max(1).min(panels.len().max(1));
    let rows = panels.len().div_ceil(cols);
    let pw = panels.iter().map(|p| p.width()).max().unwrap_or(0);
    let ph = panels.iter().map(|p| p.height()).max().unwrap_or(0);
    let mut w = cols as u32 * (pw + gap) + gap;
    let mut h = rows as u32 * (ph + gap) + gap;
    if let Some(f) = footer {
        w = w.max(f.width() + 2 * gap);
        h += f.height() + gap;
    }
    let mut out = RgbImage::from_pixel(w, h, Rgb([235, 235, 235]));
    for (k, p) in panels.iter().enumerate() {
        let x = gap + (k % cols) as u32 * (pw + gap);
        let y = gap + (k / cols) as u32 * (ph + gap);
        image::imageops::replace(&mut out, p, x as i64, y as i64);
    }
    if let Some(f) = footer {
        let y = gap + rows as u32 * (ph + gap);
        image::imageops::replace(&mut out, f, gap as i64, y as i64);
    }
    out
}

/// Colour swatches with names, in rows of `per_row`.
pub fn legend(entries: &[(String, [u8; 3])], per_row: usize) -> RgbImage {
    let cell_w = 14
        + 8
        + entries
            .iter()
            .map(|(n, _)| text_width(n, 2))
            .max()
            .unwrap_or(0)
        + 16;
    let cell_h = 2 * TEXT_HEIGHT + 10;
    let per_row = per_row.max(1);
    let rows = entries.len().div_ceil(per_row) as u32;
    let mut img = RgbImage::from_pixel(cell_w * per_row as u32, rows * cell_h + 4, Rgb(BACKGROUND));
    for (k, (name, color)) in entries.iter().enumerate() {
        let x = (k % per_row) as u32 * cell_w + 4;
        let y = (k / per_row) as u32 * cell_h + 4;
        for dy in 0..14 {
            for dx in 0..14 {
                img.put_pixel(x + dx, y + dy, Rgb(*color));
            }
        }
        draw_text(&mut img, x + 22, y, name, 2, [0, 0, 0]);
    }
    img
}

/// Writes a PNG atomically.
pub fn write_png(path: &Path, img: &RgbImage) -> Result<(), VizError> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| VizError::Png {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    p2net_kitti::atomic_write_bytes(path, &bytes)?;
    Ok(())
}
