//! Street furniture and what stands beside the road: fences, poles, signs,
//! and the placement of everything along each side zone.

use super::*;

/// A fence along the road (|d| = `d`) from s0 to s1, as straight panels.
pub(super) fn fence_along(
    b: &mut Builder,
    road: &Road,
    sign: f32,
    s0: f32,
    s1: f32,
    d: f32,
    z: f32,
) {
    let s = b.surf_r(FENCE, 0.3, 0.5);
    let h = b.r(0.9, 2.0);
    let picket = b.p(0.5);
    let mut x = s0;
    while x < s1 - 0.5 {
        let x1 = (x + 2.5).min(s1);
        if b.p(0.06) {
            x = x1 + 1.0; // a gate
            continue;
        }
        fence_panel(
            b,
            road.point(x, sign * d, z),
            road.point(x1, sign * d, z),
            h,
            picket,
            s,
        );
        x = x1;
    }
}

/// One fence panel from `a` to `c` (on the ground): a post at `a`, then
/// either a solid board or rails with pickets.
pub(super) fn fence_panel(b: &mut Builder, a: Vec3, c: Vec3, h: f32, picket: bool, s: u32) {
    let dir = c - a;
    let len = dir.truncate().length();
    if len < 0.05 {
        return;
    }
    let yaw = dir.y.atan2(dir.x);
    let xf = Affine3A::from_translation(a) * Affine3A::from_rotation_z(yaw);
    let v = Vec3::new;
    b.mesh
        .cuboid(&xf, v(-0.05, -0.05, -0.1), v(0.05, 0.05, h + 0.08), s);
    if !picket {
        b.mesh
            .cuboid(&xf, v(0.05, -0.02, 0.05), v(len - 0.05, 0.02, h), s);
        return;
    }
    for z in [0.25, h - 0.2] {
        b.mesh
            .cuboid(&xf, v(0.05, -0.05, z), v(len - 0.05, -0.02, z + 0.08), s);
    }
    let period = 0.16;
    let mut x = 0.1;
    while x + 0.07 < len - 0.05 {
        b.mesh
            .cuboid(&xf, v(x, -0.02, 0.08), v(x + 0.07, 0.0, h), s);
        x += period;
    }
}

pub(super) fn side_objects(
    b: &mut Builder,
    road: &Road,
    side: &Side,
    lane_w: f32,
    kerb_h: f32,
    s_ego: f32,
) {
    let sg = side.sign;
    let k = side.kerb(lane_w);
    let e = k + side.walk_w;
    let v = e + side.verge_w;
    let len = road.len();
    let z_walk = kerb_h;
    let z_far = kerb_h + 0.05;
    // Parked things face the traffic direction of their side.
    let park_yaw = if sg < 0.0 { 0.0 } else { PI };

    for (zi, zone) in side.zones.iter().enumerate() {
        let (zs0, zs1) = (zone.s0, zone.s1.min(len - 1.0));
        if zs1 - zs0 < 2.0 {
            continue;
        }
        // the forced zone (see FORCED_AHEAD)
        let forced_s = s_ego + FORCED_AHEAD;
        let near_ego = sg < 0.0 && zone.s0 <= forced_s && zs1 > forced_s;

        // parked vehicles
        if zone.parked {
            // One of each parked kind, the big ones last.
            let mut forced = if near_ego {
                vec![Thing::Car, Thing::Motorcycle, Thing::Truck, Thing::Bus]
            } else {
                Vec::new()
            };
            let mut x = if near_ego {
                zs0 + 6.0
            } else {
                zs0 + b.r(1.0, 6.0)
            };
            while x < zs1 - 5.0 {
                let thing = if forced.is_empty() {
                    let u = b.r(0.0, 1.0);
                    // Real parking lanes are half empty: cars are 2.3 % of
                    // the real points.
                    if u < 0.5 {
                        x += b.r(8.0, 25.0); // empty space
                        continue;
                    } else if u < 0.88 {
                        Thing::Car
                    } else if u < 0.92 {
                        Thing::Truck
                    } else if u < 0.95 {
                        Thing::Bus
                    } else {
                        Thing::Motorcycle
                    }
                } else {
                    forced.remove(0)
                };
                let l = thing.length();
                if x + l > zs1 - 1.0 {
                    break;
                }
                let d = lane_w + side.park_w / 2.0 + b.r(-0.15, 0.15);
                let yaw = park_yaw + b.r(-0.03, 0.03);
                place_parked(b, road, sg, x + l / 2.0, d, 0.0, yaw, thing);
                // the big ones well ahead, so that the first frames see
                // them from afar
                x += l + if near_ego && forced.len() == 2 {
                    b.r(15.0, 25.0)
                } else if near_ego && !forced.is_empty() {
                    b.r(3.0, 6.0)
                } else {
                    b.r(1.0, 6.0)
                };
            }
        }

        // street lights and signs near the kerb
        let mut x = zs0 + b.r(2.0, 20.0);
        while x < zs1 {
            let s_pole = b.surf_r(POLE, 0.05, 0.4);
            let xf = road.frame(x, sg * (k + 0.35), z_walk, 0.0);
            let h = b.r(6.0, 9.0);
            let r = b.r(0.07, 0.12);
            b.mesh.prism_z(&xf, r, -0.1, h, 6, s_pole);
            let arm = Affine3A::from_scale(Vec3::new(1.0, sg, 1.0));
            b.mesh.cuboid(
                &(xf * arm),
                Vec3::new(-0.06, -1.6, h - 0.15),
                Vec3::new(0.06, 0.0, h - 0.03),
                s_pole,
            );
            x += b.r(22.0, 40.0);
        }
        let mut x = zs0 + b.r(5.0, 30.0);
        if near_ego {
            x = zs0 + 4.0;
        }
        while x < zs1 {
            let s_pole = b.surf_r(POLE, 0.05, 0.4);
            let s_sign = b.surf_r(TRAFFIC_SIGN, 0.4, 0.6);
            let xf = road.frame(x, sg * (k + 0.3), z_walk, 0.0);
            let h = b.r(2.2, 2.8);
            b.mesh.prism_z(&xf, 0.04, -0.1, h, 6, s_pole);
            // plate facing the traffic of this side
            if b.p(0.5) {
                let r = b.r(0.3, 0.4);
                let disc = xf
                    * Affine3A::from_translation(Vec3::new(0.0, 0.0, h + r * 0.9))
                    * Affine3A::from_rotation_y(FRAC_PI_2);
                b.mesh.prism_z(&disc, r, -0.015, 0.015, 10, s_sign);
            } else {
                let (wh, hh) = (b.r(0.3, 0.45), b.r(0.3, 0.5));
                b.mesh.cuboid(
                    &xf,
                    Vec3::new(-0.02, -wh, h),
                    Vec3::new(0.02, wh, h + 2.0 * hh),
                    s_sign,
                );
            }
            x += b.r(25.0, 70.0);
        }

        // bicycles and people on the sidewalk
        let n_bikes = if near_ego { 1 } else { usize::from(b.p(0.2)) };
        for g in 0..n_bikes {
            let mut x = if near_ego && g == 0 {
                zs0 + 2.0
            } else {
                b.r(zs0, zs1)
            };
            let count = if near_ego {
                1
            } else {
                b.rng.random_range(1..=3)
            };
            for _ in 0..count {
                let (d, yaw) = if side.walk_w > 2.8 {
                    (e - 1.0, FRAC_PI_2 + b.r(-0.15, 0.15))
                } else {
                    (e - 0.35, b.r(-0.05, 0.05))
                };
                let thing = if b.p(0.85) {
                    Thing::Bicycle
                } else {
                    Thing::Motorcycle
                };
                place_parked(b, road, sg, x, d, z_walk, yaw, thing);
                x += if yaw.abs() > 1.0 { 0.75 } else { 2.0 };
            }
        }
        let groups = if near_ego { 1 } else { usize::from(b.p(0.15)) };
        for g in 0..groups {
            let x = if near_ego && g == 0 {
                zs0 + 10.0
            } else {
                b.r(zs0, zs1)
            };
            let count = if near_ego {
                1
            } else {
                b.rng.random_range(1..=2)
            };
            for p in 0..count {
                let d = k + side.walk_w * b.r(0.6, 0.85);
                let yaw = b.r(0.0, TAU);
                place_parked(
                    b,
                    road,
                    sg,
                    x + 0.7 * p as f32,
                    d,
                    z_walk,
                    yaw,
                    Thing::Person,
                );
            }
        }

        // trees and bushes on the verge
        if zone.verge_trees && side.verge_w > 0.9 {
            let mut x = zs0 + b.r(1.0, 6.0);
            while x < zs1 {
                let xf = road.frame(x, sg * (e + side.verge_w / 2.0), z_walk, 0.0);
                if b.p(0.7) {
                    tree(b, &xf);
                } else {
                    let r = b.r(0.4, 1.0).min(side.verge_w * 0.5);
                    bush(b, &xf, r);
                }
                x += b.r(4.0, 10.0);
            }
        } else if zone.verge_trees {
            // small trees at the kerb when there is no verge
            let mut x = zs0 + b.r(1.0, 8.0);
            while x < zs1 {
                let xf = road.frame(x, sg * (k + 0.9), z_walk, 0.0);
                tree(b, &xf);
                x += b.r(9.0, 18.0);
            }
        }

        // frontage
        match zone.frontage {
            Frontage::Buildings => {
                let mut x = zs0 + b.r(0.0, 3.0);
                if zi == 0 {
                    x = zs0;
                }
                while x < zs1 - 6.0 {
                    let w = b.r(8.0, 28.0).min(zs1 - x);
                    let sb = b.r(1.0, 7.0);
                    let depth = b.r(8.0, 18.0);
                    building(b, road, sg, x, w, v + sb, depth, z_far);
                    if sb > 2.0 && b.p(0.6) {
                        if b.p(0.5) {
                            fence_along(b, road, sg, x, x + w, v + 0.3, z_far);
                        } else {
                            hedge(b, road, sg, x, x + w, v + 0.6, z_far);
                        }
                    } else if sb > 1.5 && b.p(0.4) {
                        // bushes in the front garden
                        let mut y = x + b.r(0.5, 3.0);
                        while y < x + w - 0.5 {
                            let xf = road.frame(y, sg * (v + 0.5 * sb), z_far, 0.0);
                            let r = b.r(0.35, (0.45 * sb).min(1.1));
                            bush(b, &xf, r);
                            y += b.r(1.5, 4.0);
                        }
                    }
                    let gap = if b.p(0.35) { 0.0 } else { b.r(2.0, 12.0) };
                    if gap > 2.5 {
                        let gm = x + w + gap / 2.0;
                        let u = b.r(0.0, 1.0);
                        if u < 0.4 {
                            let s = b.surf_r(FENCE, 0.3, 0.5);
                            let h = b.r(1.0, 2.0);
                            fence_panel(
                                b,
                                road.point(gm, sg * (v + 0.3), z_far),
                                road.point(gm, sg * (v + sb + depth), z_far),
                                h,
                                false,
                                s,
                            );
                        } else if u < 0.75 {
                            let xf = road.frame(gm, sg * (v + b.r(1.5, 6.0)), z_far, 0.0);
                            if b.p(0.5) {
                                tree(b, &xf);
                            } else {
                                let r = b.r(0.5, 1.2);
                                bush(b, &xf, r);
                            }
                        }
                    }
                    x += w + gap;
                }
            }
            Frontage::Yards => {
                // a lawn in front of the yard fence or hedge
                let lawn = b.r(0.3, 4.0);
                if b.p(0.45) {
                    fence_along(b, road, sg, zs0, zs1, v + lawn, z_far);
                } else {
                    hedge(b, road, sg, zs0, zs1, v + lawn + 0.3, z_far);
                }
                let mut x = zs0 + b.r(0.0, 4.0);
                while x < zs1 - 8.0 {
                    let lot = b.r(12.0, 24.0).min(zs1 - x);
                    // lot boundary fence, perpendicular to the road
                    let s = b.surf_r(FENCE, 0.3, 0.5);
                    let h = b.r(1.0, 1.9);
                    let back = b.r(18.0, 30.0);
                    fence_panel(
                        b,
                        road.point(x, sg * (v + lawn), z_far),
                        road.point(x, sg * (v + back), z_far),
                        h,
                        false,
                        s,
                    );
                    if lot > 10.0 {
                        let w = b.r(7.0, (lot - 2.0).min(14.0));
                        let front = v + lawn + b.r(5.0, 12.0);
                        let depth = b.r(8.0, 12.0);
                        building(b, road, sg, x + (lot - w) / 2.0, w, front, depth, z_far);
                    }
                    for _ in 0..b.rng.random_range(0..3) {
                        let xf =
                            road.frame(b.r(x + 1.0, x + lot), sg * (v + b.r(1.5, 4.5)), z_far, 0.0);
                        if b.p(0.5) {
                            tree(b, &xf);
                        } else {
                            let r = b.r(0.5, 1.2);
                            bush(b, &xf, r);
                        }
                    }
                    x += lot;
                }
            }
            Frontage::Park | Frontage::Open => {
                let park = zone.frontage == Frontage::Park;
                if park && b.p(0.6) {
                    hedge(b, road, sg, zs0, zs1, v + 0.7, z_far);
                } else if b.p(0.3) {
                    fence_along(b, road, sg, zs0, zs1, v + 0.3, z_far);
                }
                let area = (zs1 - zs0) * (FAR - v);
                let n_trees = (area / if park { 40.0 } else { 150.0 }) as usize;
                for _ in 0..n_trees {
                    let xf = road.frame(b.r(zs0, zs1), sg * b.r(v + 2.0, FAR - 3.0), z_far, 0.0);
                    tree(b, &xf);
                }
                for _ in 0..n_trees {
                    let xf = road.frame(b.r(zs0, zs1), sg * b.r(v + 1.0, FAR - 2.0), z_far, 0.0);
                    let r = b.r(0.4, 1.3);
                    bush(b, &xf, r);
                }
                if b.p(0.5) {
                    // a second row of buildings at the back
                    let mut x = zs0 + b.r(0.0, 10.0);
                    while x < zs1 - 10.0 {
                        let w = b.r(10.0, 30.0).min(zs1 - x);
                        let (front, depth) = (b.r(32.0, 38.0), b.r(8.0, 12.0));
                        building(b, road, sg, x, w, front, depth, z_far);
                        x += w + b.r(4.0, 20.0);
                    }
                }
            }
        }
    }
}
