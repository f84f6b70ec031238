//! Movers: the moving traffic and people of a sequence and their paths.

use super::*;

pub(super) fn movers(
    b: &mut Builder,
    road: &Road,
    sides: &[Side],
    lane_w: f32,
    kerb_h: f32,
    s_ego: f32,
    frames: usize,
) -> Vec<Mover> {
    let len = road.len();
    let mut specs: Vec<(Thing, f32, f32, f32, f32)> = Vec::new(); // thing, s_start, speed, d, z
    let horizon = frames as f32;

    // oncoming traffic in the left lane, one stream at one speed
    let v_on = b.r(0.9, 1.5);
    let mut s = s_ego + b.r(30.0, 45.0);
    let mut first = true;
    let s_end = len + v_on * horizon;
    // also traffic that starts behind the first one
    while s < s_end {
        let u = b.r(0.0, 1.0);
        let thing = if first {
            Thing::Motorcyclist
        } else if u < 0.88 {
            Thing::Car
        } else if u < 0.92 {
            Thing::Truck
        } else if u < 0.95 {
            Thing::Bus
        } else {
            Thing::Motorcyclist
        };
        first = false;
        specs.push((thing, s, -v_on, lane_w / 2.0, 0.0));
        // sparse traffic: the real frames hold few cars
        s += thing.length() + b.r(40.0, 160.0);
    }
    let mut s = s_ego + b.r(10.0, 25.0);
    while s > 0.0 {
        s -= b.r(40.0, 160.0);
        specs.push((Thing::Car, s, -v_on, lane_w / 2.0, 0.0));
    }
    // traffic ahead of the ego in its own lane, faster than the ego
    let v_ahead = b.r(1.65, 2.1);
    let mut s = s_ego + b.r(14.0, 30.0);
    for _ in 0..b.rng.random_range(1..=2) {
        specs.push((Thing::Car, s, v_ahead, -lane_w / 2.0, 0.0));
        s += b.r(15.0, 40.0);
    }
    // cyclists at the lane edges
    let v_cyc = b.r(0.35, 0.6);
    let mut s = s_ego + b.r(25.0, 40.0);
    for _ in 0..1 {
        specs.push((Thing::Bicyclist, s, v_cyc, -(lane_w - 0.35), 0.0));
        s += b.r(12.0, 40.0);
    }
    let v_cyc2 = b.r(0.35, 0.6);
    let mut s = s_ego + b.r(20.0, 60.0);
    for _ in 0..b.rng.random_range(0..=1) {
        specs.push((Thing::Bicyclist, s, -v_cyc2, lane_w - 0.35, 0.0));
        s += b.r(15.0, 50.0);
    }
    // pedestrians on the sidewalks
    for side in sides {
        let k = side.kerb(lane_w);
        let n = (len / 150.0) as usize;
        for j in 0..n {
            let s = if j == 0 {
                s_ego + b.r(15.0, 30.0)
            } else {
                b.r(0.0, len)
            };
            let v = b.r(0.08, 0.16) * if b.p(0.5) { 1.0 } else { -1.0 };
            let d = side.sign * (k + side.walk_w * b.r(0.3, 0.5));
            specs.push((Thing::Person, s, v, d, kerb_h));
        }
    }

    let mut out = Vec::new();
    for (thing, s_start, v, d, z) in specs {
        let rem = thing_remission(b, thing);
        let surf = b.surface(thing_raw(thing, true), rem);
        let mut mesh = Mesh::default();
        thing_mesh(b, &mut mesh, &Affine3A::IDENTITY, thing, surf);
        let aabb = mesh.aabb();
        let center = (aabb.mins + aabb.maxs) * 0.5;
        let radius = (aabb.maxs - aabb.mins).length() * 0.5;
        // skip things that never come onto the modelled road
        let s_last = s_start + v * frames.saturating_sub(1) as f32;
        if s_start.max(s_last) <= 2.0 || s_start.min(s_last) >= len - 2.0 {
            continue;
        }
        let bvh = mesh.bvh();
        out.push(Mover {
            mesh,
            bvh,
            center,
            radius,
            s_start,
            speed: v,
            d,
            z,
        });
    }
    out
}
