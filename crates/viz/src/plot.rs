//! A line plot as a PNG (the ablation's mIoU against the number of
//! previous frames), drawn with the bitmap font: no plotting crate needed.

use image::{Rgb, RgbImage};

use crate::font::{TEXT_HEIGHT, draw_text, text_width};
use crate::{BACKGROUND, CHANGED, CORRECT, WRONG};

/// One series: a name for the legend and its (x, y) points (drawn as
/// markers joined by lines, in x order); a series of one point with
/// `horizontal` set is a reference level drawn across the plot.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub horizontal: bool,
}

const W: u32 = 640;
const H: u32 = 400;
const LEFT: u32 = 70;
const RIGHT: u32 = 20;
const TOP: u32 = 40;
const BOTTOM: u32 = 60;
const COLORS: [[u8; 3]; 5] = [CHANGED, WRONG, CORRECT, [150, 90, 0], [120, 120, 120]];

fn line(
    img: &mut RgbImage,
    (x0, y0): (f64, f64),
    (x1, y1): (f64, f64),
    color: [u8; 3],
    dashed: bool,
) {
    let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as u32).max(1);
    for s in 0..=steps {
        if dashed && (s / 6) % 2 == 1 {
            continue;
        }
        let t = s as f64 / steps as f64;
        let (x, y) = (x0 + t * (x1 - x0), y0 + t * (y1 - y0));
        for d in [-1i64, 0, 1] {
            let (px, py) = (x.round() as i64, y.round() as i64 + d);
            if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                img.put_pixel(px as u32, py as u32, Rgb(color));
            }
        }
    }
}

/// The plot: `x_label` under the x axis (integer ticks from the data),
/// `y_label` (values 0..1 shown in percent) beside the y axis.
pub fn line_plot(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> RgbImage {
    let mut img = RgbImage::from_pixel(W, H, Rgb(BACKGROUND));
    let xs: Vec<f64> = series
        .iter()
        .filter(|s| !s.horizontal)
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .collect();
    let ys: Vec<f64> = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .collect();
    let (x_lo, x_hi) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let (x_lo, x_hi) = if x_lo.is_finite() {
        (x_lo, x_hi.max(x_lo + 1.0))
    } else {
        (0.0, 1.0)
    };
    let y_lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let y_hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // Ten-point (percent) grid lines around the data.
    let (y_lo, y_hi) = if y_lo.is_finite() {
        (
            (y_lo * 10.0).floor() / 10.0,
            ((y_hi * 10.0).ceil() / 10.0).max((y_lo * 10.0).floor() / 10.0 + 0.1),
        )
    } else {
        (0.0, 1.0)
    };
    let (pw, ph) = ((W - LEFT - RIGHT) as f64, (H - TOP - BOTTOM) as f64);
    let px = |x: f64| LEFT as f64 + (x - x_lo) / (x_hi - x_lo) * pw;
    let py = |y: f64| TOP as f64 + (1.0 - (y - y_lo) / (y_hi - y_lo)) * ph;
    let axis = [0, 0, 0];
    let grid = [225, 225, 225];
    let mut y = y_lo;
    while y <= y_hi + 1e-9 {
        line(&mut img, (px(x_lo), py(y)), (px(x_hi), py(y)), grid, false);
        let label = format!("{:.0}", 100.0 * y);
        draw_text(
            &mut img,
            LEFT - 8 - text_width(&label, 2),
            py(y) as u32 - TEXT_HEIGHT,
            &label,
            2,
            axis,
        );
        y += 0.1;
    }
    let mut x = x_lo.ceil();
    while x <= x_hi + 1e-9 {
        let label = format!("{x:.0}");
        line(
            &mut img,
            (px(x), py(y_lo)),
            (px(x), py(y_lo) + 6.0),
            axis,
            false,
        );
        draw_text(
            &mut img,
            px(x) as u32 - text_width(&label, 2) / 2,
            H - BOTTOM + 10,
            &label,
            2,
            axis,
        );
        x += 1.0;
    }
    line(
        &mut img,
        (px(x_lo), py(y_lo)),
        (px(x_hi), py(y_lo)),
        axis,
        false,
    );
    line(
        &mut img,
        (px(x_lo), py(y_lo)),
        (px(x_lo), py(y_hi)),
        axis,
        false,
    );
    draw_text(&mut img, (W - text_width(title, 2)) / 2, 6, title, 2, axis);
    draw_text(
        &mut img,
        (W - text_width(x_label, 2)) / 2,
        H - 24,
        x_label,
        2,
        axis,
    );
    draw_text(&mut img, 6, TOP - 14, y_label, 1, axis);
    let mut legend_x = LEFT + 10;
    for (k, s) in series.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        let mut pts = s.points.clone();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        if s.horizontal {
            if let Some(&(_, y)) = pts.first() {
                line(&mut img, (px(x_lo), py(y)), (px(x_hi), py(y)), color, true);
            }
        } else {
            for w in pts.windows(2) {
                line(
                    &mut img,
                    (px(w[0].0), py(w[0].1)),
                    (px(w[1].0), py(w[1].1)),
                    color,
                    false,
                );
            }
            for &(x, y) in &pts {
                let (cx, cy) = (px(x) as i64, py(y) as i64);
                for dy in -4..=4i64 {
                    for dx in -4..=4i64 {
                        let (a, b) = (cx + dx, cy + dy);
                        if a >= 0 && b >= 0 && (a as u32) < W && (b as u32) < H {
                            img.put_pixel(a as u32, b as u32, Rgb(color));
                        }
                    }
                }
            }
        }
        // Legend along the top of the plot area.
        for dy in 0..10 {
            for dx in 0..10 {
                img.put_pixel(legend_x + dx, TOP - 14 + dy, Rgb(color));
            }
        }
        draw_text(&mut img, legend_x + 14, TOP - 14, &s.name, 1, axis);
        legend_x += 14 + text_width(&s.name, 1) + 16;
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markers_land_where_the_values_are() {
        let s = vec![
            Series {
                name: "p2net".into(),
                points: vec![(1.0, 0.3), (2.0, 0.5), (5.0, 0.45)],
                horizontal: false,
            },
            Series {
                name: "none".into(),
                points: vec![(0.0, 0.2)],
                horizontal: true,
            },
        ];
        let img = line_plot("mIoU against K", "K", "mIoU %", &s);
        assert_eq!(img.dimensions(), (W, H));
        // y grid 0.2..0.5 (ten-point steps around the data): the marker of
        // (2, 0.5) sits at the top-left of the x range's 1/4.
        let (pw, ph) = ((W - LEFT - RIGHT) as f64, (H - TOP - BOTTOM) as f64);
        let x = (LEFT as f64 + 0.25 * pw) as u32;
        let y = TOP as f64 + (1.0 - (0.5 - 0.2) / 0.3) * ph;
        assert_eq!(img.get_pixel(x, y.round() as u32).0, COLORS[0]);
        // The reference line at 0.2 is the bottom axis level, dashed in the
        // second colour somewhere along it.
        let yb = (TOP as f64 + ph).round() as u32;
        let row: Vec<[u8; 3]> = (LEFT..W - RIGHT)
            .map(|x| img.get_pixel(x, yb - 1).0)
            .collect();
        assert!(row.contains(&COLORS[1]), "no reference line");
    }
}
