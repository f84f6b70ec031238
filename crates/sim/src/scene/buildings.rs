//! Buildings: facades with windows, doors and balconies, and whole blocks.

use super::*;

/// Facade of one building section in its local frame (x along the road,
/// y into the building, front plane at y = `y`): bays (one window wide)
/// set forward or back by up to `bay_depth`, each with a recessed window
/// per floor; shop windows on the ground floor.
pub(super) struct Facade {
    floor_h: f32,
    win_w: f32,
    period: f32,
    win_h: f32,
    sill: f32,
    recess: f32,
    shop: bool,
    bay_depth: f32,
}

#[allow(clippy::too_many_arguments)]
pub(super) fn facade(
    m: &mut Mesh,
    rng: &mut ChaCha8Rng,
    xf: &Affine3A,
    f: &Facade,
    x0: f32,
    x1: f32,
    y: f32,
    top: f32,
    wall: u32,
    glass: u32,
) {
    let p = |x: f32, yy: f32, z: f32| xf.transform_point3(Vec3::new(x, yy, z));
    let rect = |m: &mut Mesh, xa: f32, xb: f32, yy: f32, za: f32, zb: f32| {
        if xb - xa > 1e-3 && zb - za > 1e-3 {
            m.quad(
                p(xa, yy, za),
                p(xb, yy, za),
                p(xb, yy, zb),
                p(xa, yy, zb),
                wall,
            );
        }
    };
    let width = x1 - x0;
    let n = ((width - 0.4) / f.period).floor().max(0.0) as usize;
    if n == 0 {
        rect(m, x0, x1, y, 0.0, top);
        return;
    }
    let margin = (width - n as f32 * f.period) / 2.0;
    // vertical strips: (x start, x end, front plane, window column)
    let mut strips = vec![(x0, x0 + margin, y, false)];
    for j in 0..n {
        let a = x0 + margin + j as f32 * f.period;
        let off = match rng.random_range(0..3) {
            0 => -0.5 * f.bay_depth,
            1 => 0.0,
            _ => 0.3 * f.bay_depth,
        };
        let c0 = a + (f.period - f.win_w) / 2.0 - 0.1;
        let c1 = c0 + f.win_w + 0.2;
        // piers either side of the window column stand forward
        strips.push((a, c0, y + off - f.bay_depth, false));
        strips.push((c0, c1, y + off, true));
        strips.push((c1, a + f.period, y + off - f.bay_depth, false));
    }
    strips.push((x1 - margin, x1, y, false));
    // the sides between strips of different depth
    for w in strips.windows(2) {
        let (xa, ya, yb) = (w[0].1, w[0].2, w[1].2);
        if (ya - yb).abs() > 1e-3 {
            m.quad(
                p(xa, ya, 0.0),
                p(xa, yb, 0.0),
                p(xa, yb, top),
                p(xa, ya, top),
                wall,
            );
        }
    }
    for &(sx0, sx1, ys, windows) in &strips {
        let mut z = 0.0;
        let mut floor = 0;
        while z < top - 1e-3 {
            let (wh, sill, recess) = if floor == 0 && f.shop {
                (f.floor_h - 0.9, 0.35, 2.0 * f.recess + 0.3)
            } else {
                (f.win_h.min(f.floor_h - f.sill - 0.45), f.sill, f.recess)
            };
            let zt = (z + f.floor_h).min(top);
            if !windows || zt - z < sill + wh + 0.3 {
                rect(m, sx0, sx1, ys, z, zt);
            } else {
                let (za, zb) = (z + sill, z + sill + wh);
                let (xa, xb) = (sx0 + 0.1, sx1 - 0.1);
                rect(m, sx0, sx1, ys, z, za);
                rect(m, sx0, sx1, ys, zb, zt);
                rect(m, sx0, xa, ys, za, zb);
                rect(m, xb, sx1, ys, za, zb);
                let r = ys + recess;
                m.quad(
                    p(xa, ys, za),
                    p(xa, r, za),
                    p(xa, r, zb),
                    p(xa, ys, zb),
                    wall,
                );
                m.quad(
                    p(xb, ys, za),
                    p(xb, ys, zb),
                    p(xb, r, zb),
                    p(xb, r, za),
                    wall,
                );
                m.quad(
                    p(xa, ys, za),
                    p(xb, ys, za),
                    p(xb, r, za),
                    p(xa, r, za),
                    wall,
                );
                m.quad(
                    p(xa, ys, zb),
                    p(xa, r, zb),
                    p(xb, r, zb),
                    p(xb, ys, zb),
                    wall,
                );
                m.quad(
                    p(xa, r, za),
                    p(xb, r, za),
                    p(xb, r, zb),
                    p(xa, r, zb),
                    glass,
                );
            }
            z = zt;
            floor += 1;
        }
    }
}

/// A building whose front face is at |d| = `front`, spanning s0..s0+w.
#[allow(clippy::too_many_arguments)]
pub(super) fn building(
    b: &mut Builder,
    road: &Road,
    sign: f32,
    s0: f32,
    w: f32,
    front: f32,
    depth: f32,
    z: f32,
) {
    let s = b.surf_r(BUILDING, 0.36, 0.62);
    let glass = b.glass();
    let height = b.r(4.0, 17.0);
    let sm = s0 + w / 2.0;
    let win_w = b.r(0.9, 1.6);
    let f = Facade {
        floor_h: b.r(2.8, 3.5),
        win_w,
        period: win_w + b.r(0.8, 2.0),
        win_h: b.r(1.2, 1.8),
        sill: b.r(0.8, 1.0),
        recess: b.r(0.2, 0.4),
        shop: b.p(0.5),
        bay_depth: if b.p(0.85) { b.r(0.2, 0.5) } else { 0.0 },
    };
    // local frame: x along the road, y pointing away from it
    // buildings are not quite parallel to the street
    let yaw = b.r(-0.05, 0.05);
    let front = front + 0.5 * w * yaw.abs() + 0.7;
    let xf = road.frame(sm, sign * (front + depth / 2.0), z - 0.3, yaw)
        * Affine3A::from_scale(Vec3::new(1.0, sign, 1.0));
    let sections = b.rng.random_range(1..=3);
    let sw = w / sections as f32;
    let p = |x: f32, y: f32, z: f32| xf.transform_point3(Vec3::new(x, y, z));
    for k in 0..sections {
        let off = if k == 0 { 0.0 } else { b.r(-0.5, 0.8) };
        let hk = height * b.r(0.85, 1.0);
        let (x0, x1) = (-w / 2.0 + k as f32 * sw, -w / 2.0 + (k + 1) as f32 * sw);
        let (y0, y1) = (-depth / 2.0 + off, depth / 2.0);
        // back, sides and roof; the front is the facade
        let m = &mut b.mesh;
        m.quad(
            p(x0, y1, 0.0),
            p(x1, y1, 0.0),
            p(x1, y1, hk),
            p(x0, y1, hk),
            s,
        );
        m.quad(
            p(x0, y0, 0.0),
            p(x0, y1, 0.0),
            p(x0, y1, hk),
            p(x0, y0, hk),
            s,
        );
        m.quad(
            p(x1, y0, 0.0),
            p(x1, y0, hk),
            p(x1, y1, hk),
            p(x1, y1, 0.0),
            s,
        );
        m.quad(
            p(x0, y0, hk),
            p(x0, y1, hk),
            p(x1, y1, hk),
            p(x1, y0, hk),
            s,
        );
        facade(m, &mut b.rng, &xf, &f, x0, x1, y0, hk, s, glass);
    }
    // balconies on the street side
    if height > 7.0 && b.p(0.35) {
        let mut floor = f.floor_h + 0.1;
        while floor < height - 1.0 {
            let mut x = -w / 2.0 + 1.0;
            while x + 2.5 < w / 2.0 {
                b.mesh.cuboid(
                    &xf,
                    Vec3::new(x, -depth / 2.0 - 1.0, floor),
                    Vec3::new(x + 2.5, -depth / 2.0, floor + 0.25),
                    s,
                );
                x += 4.0;
            }
            floor += f.floor_h;
        }
    }
}
