//! Roads and ground: lanes, markings, kerbs, sidewalks, parking, verges and
//! terrain along the road.

use super::*;

#[allow(clippy::too_many_arguments)]
pub(super) fn ground(
    b: &mut Builder,
    road: &Road,
    center: &[CenterZone],
    sides: &[Side],
    lane_w: f32,
    kerb_h: f32,
    island_h: f32,
    marking: u32,
    sidewalk: u32,
    island: u32,
    terrain: u32,
) {
    #[derive(Clone, Copy)]
    enum Kind {
        CenterOuter,
        CenterMid,
        Lane,
        Edge,
        Strip,
        Walk,
        Gravel,
        Verge,
        Far,
    }
    // Bands from the right far edge to the left far edge: (d0, d1, side, kind).
    let mut bands: Vec<(f32, f32, usize, Kind)> = Vec::new();
    for (si, side) in sides.iter().enumerate() {
        let k = side.kerb(lane_w);
        let e = k + side.walk_w;
        let g = e + side.gravel_w;
        let v = e + side.verge_w;
        let mut list = vec![
            (0.075, 0.6, Kind::CenterOuter),
            (0.6, lane_w - 0.15, Kind::Lane),
            (lane_w - 0.15, lane_w, Kind::Edge),
            (lane_w, k, Kind::Strip),
            (k, e, Kind::Walk),
            (e, g, Kind::Gravel),
            (g, v, Kind::Verge),
        ];
        let n_far = ((FAR - v) / 3.0).ceil().max(1.0) as usize;
        for j in 0..n_far {
            let a = v + (FAR - v) * j as f32 / n_far as f32;
            let c = v + (FAR - v) * (j + 1) as f32 / n_far as f32;
            list.push((a, c, Kind::Far));
        }
        for (a, c, kind) in list {
            let (d0, d1) = if side.sign < 0.0 { (-c, -a) } else { (a, c) };
            bands.push((d0, d1, si, kind));
        }
        if si == 0 {
            bands.push((-0.075, 0.075, 0, Kind::CenterMid));
        }
    }
    bands.sort_by(|a, b| a.0.total_cmp(&b.0));

    let n = (road.len() / DS) as i64;
    let key = b.key;
    let dash_phase = b.r(0.0, 9.0);
    let mut prev: Vec<(f32, u32, bool)> = Vec::new();
    for i in 0..n {
        let (sa, sb) = (i as f32 * DS, (i + 1) as f32 * DS);
        let sm = 0.5 * (sa + sb);
        let cz = center
            .iter()
            .find(|z| sm < z.s1)
            .unwrap_or(center.last().unwrap());
        // (height, surface, rough) of every band at this step
        let cur: Vec<(f32, u32, bool)> = bands
            .iter()
            .map(|&(_, _, si, kind)| {
                let sz = sides[si].zone(sm);
                match kind {
                    Kind::CenterOuter | Kind::CenterMid if cz.kind == Center::Island => {
                        (island_h, island, false)
                    }
                    Kind::CenterOuter => (0.0, cz.road, false),
                    Kind::CenterMid => {
                        let on = cz.kind == Center::Solid || (sm + dash_phase) % 9.0 < 3.0;
                        (0.0, if on { marking } else { cz.road }, false)
                    }
                    Kind::Lane => (0.0, cz.road, false),
                    Kind::Edge => (0.0, if sz.edge_line { marking } else { cz.road }, false),
                    Kind::Strip => (0.0, sz.strip, false),
                    Kind::Walk => (kerb_h, sidewalk, false),
                    Kind::Gravel => (kerb_h, sides[si].gravel, false),
                    Kind::Verge => (kerb_h, sz.verge, sz.verge_rough),
                    Kind::Far => (kerb_h + 0.05, terrain, true),
                }
            })
            .collect();
        let jit = |row: i64, j: usize, d: f32, cur: &[(f32, u32, bool)]| -> f32 {
            // band edge j is shared by bands j-1 and j
            let left = j == 0 || cur[j - 1].2;
            let right = j >= cur.len() || cur[j].2;
            if left && right {
                0.035 * lattice_noise(key, row, (d * 10.0).round() as i64)
            } else {
                0.0
            }
        };
        for (j, &(d0, d1, _, _)) in bands.iter().enumerate() {
            let (h, surf, _) = cur[j];
            let p = |s: f32, d: f32, row: i64, edge: usize| {
                road.point(s, d, h + jit(row, edge, d, &cur))
            };
            let a = p(sa, d0, i, j);
            let bq = p(sa, d1, i, j + 1);
            let c = p(sb, d1, i + 1, j + 1);
            let d = p(sb, d0, i + 1, j);
            b.mesh.quad(a, bq, c, d, surf);
            // kerb / island side towards the next band
            if j + 1 < bands.len() && (cur[j + 1].0 - h).abs() > 1e-3 {
                let (lo, hi) = (h.min(cur[j + 1].0), h.max(cur[j + 1].0));
                let s_up = if cur[j + 1].0 > h { cur[j + 1].1 } else { surf };
                b.mesh.quad(
                    road.point(sa, d1, lo),
                    road.point(sb, d1, lo),
                    road.point(sb, d1, hi),
                    road.point(sa, d1, hi),
                    s_up,
                );
            }
            // island ends
            if let Some(&(ph, psurf, _)) = prev.get(j)
                && (ph - h).abs() > 1e-3
            {
                let (lo, hi) = (h.min(ph), h.max(ph));
                let s_up = if h > ph { surf } else { psurf };
                b.mesh.quad(
                    road.point(sa, d0, lo),
                    road.point(sa, d1, lo),
                    road.point(sa, d1, hi),
                    road.point(sa, d0, hi),
                    s_up,
                );
            }
        }
        prev = cur;
    }
}
