//! Vehicles and people: cars, trucks, buses, two-wheelers with riders,
//! pedestrians, their meshes, labels and remission, and parking them.

use super::*;

/// What kind of thing a vehicle-like object is.
#[derive(Clone, Copy, PartialEq, Debug)]
pub(super) enum Thing {
    Car,
    Truck,
    Bus,
    Bicycle,
    Motorcycle,
    Person,
    Bicyclist,
    Motorcyclist,
}

impl Thing {
    pub(super) fn length(self) -> f32 {
        match self {
            Thing::Car => 4.5,
            Thing::Truck => 7.5,
            Thing::Bus => 11.5,
            Thing::Bicycle | Thing::Bicyclist => 1.75,
            Thing::Motorcycle | Thing::Motorcyclist => 2.1,
            Thing::Person => 0.5,
        }
    }
}

/// Builds the mesh of a thing in its own frame `xf` (x forward, z up,
/// origin on the ground under its centre).
pub(super) fn thing_mesh(b: &mut Builder, m: &mut Mesh, xf: &Affine3A, thing: Thing, s: u32) {
    let v = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
    match thing {
        Thing::Car => {
            let l = b.r(3.8, 4.9);
            let w = b.r(1.65, 1.9);
            let h = b.r(1.38, 1.62);
            let zb = 0.9f32.min(h - 0.42);
            m.cuboid(xf, v(-l / 2.0, -w / 2.0, 0.28), v(l / 2.0, w / 2.0, zb), s);
            let (cb0, cb1) = (-0.34 * l, 0.2 * l);
            let (ct0, ct1) = (-0.27 * l, 0.04 * l);
            let (wb, wt) = (w / 2.0 - 0.05, w / 2.0 - 0.2);
            let p = |x: f32, y: f32, z: f32| xf.transform_point3(v(x, y, z));
            m.hexa(
                [
                    p(cb0, -wb, zb),
                    p(cb1, -wb, zb),
                    p(cb1, wb, zb),
                    p(cb0, wb, zb),
                    p(ct0, -wt, h),
                    p(ct1, -wt, h),
                    p(ct1, wt, h),
                    p(ct0, wt, h),
                ],
                s,
            );
            for (x, y) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                m.prism_y(
                    xf,
                    v(x * (l / 2.0 - 0.8), y * (w / 2.0 - 0.12), 0.31),
                    0.31,
                    0.1,
                    8,
                    s,
                );
            }
        }
        Thing::Truck => {
            let l = b.r(6.0, 9.0);
            let w = b.r(2.25, 2.5);
            let h = b.r(2.8, 3.6);
            m.cuboid(
                xf,
                v(l / 2.0 - 2.0, -w / 2.0, 0.5),
                v(l / 2.0, w / 2.0, h - 0.4),
                s,
            );
            m.cuboid(
                xf,
                v(-l / 2.0, -w / 2.0, 0.9),
                v(l / 2.0 - 2.15, w / 2.0, h),
                s,
            );
            for x in [l / 2.0 - 1.2, -l / 2.0 + 1.3, -l / 2.0 + 2.4] {
                for y in [1.0, -1.0] {
                    m.prism_y(xf, v(x, y * (w / 2.0 - 0.2), 0.5), 0.5, 0.15, 10, s);
                }
            }
        }
        Thing::Bus => {
            let l = b.r(10.0, 12.5);
            let w = 2.5;
            let h = b.r(2.9, 3.3);
            m.cuboid(xf, v(-l / 2.0, -w / 2.0, 0.35), v(l / 2.0, w / 2.0, h), s);
            for x in [l / 2.0 - 2.6, -l / 2.0 + 2.8] {
                for y in [1.0, -1.0] {
                    m.prism_y(xf, v(x, y * (w / 2.0 - 0.2), 0.5), 0.5, 0.15, 10, s);
                }
            }
        }
        Thing::Bicycle | Thing::Bicyclist => {
            for x in [0.52, -0.52] {
                m.prism_y(xf, v(x, 0.0, 0.34), 0.34, 0.025, 10, s);
            }
            m.cuboid(xf, v(-0.35, -0.02, 0.4), v(0.4, 0.02, 0.85), s);
            m.cuboid(xf, v(0.42, -0.3, 0.95), v(0.48, 0.3, 1.0), s);
            m.cuboid(xf, v(-0.3, -0.09, 0.88), v(-0.12, 0.09, 0.93), s);
            if thing == Thing::Bicyclist {
                rider(b, m, xf, -0.22, 0.95, s);
            }
        }
        Thing::Motorcycle | Thing::Motorcyclist => {
            for x in [0.72, -0.72] {
                m.prism_y(xf, v(x, 0.0, 0.32), 0.32, 0.06, 10, s);
            }
            m.cuboid(xf, v(-0.65, -0.2, 0.35), v(0.6, 0.2, 0.95), s);
            m.cuboid(xf, v(0.5, -0.38, 1.0), v(0.58, 0.38, 1.06), s);
            if thing == Thing::Motorcyclist {
                rider(b, m, xf, -0.3, 0.95, s);
            }
        }
        Thing::Person => {
            let k = b.r(0.85, 1.1);
            let p = |x: f32, y: f32, z: f32| v(x, y, z * k);
            m.cuboid(xf, p(-0.08, 0.02, 0.0), p(0.08, 0.17, 0.85), s);
            m.cuboid(xf, p(-0.08, -0.17, 0.0), p(0.08, -0.02, 0.85), s);
            m.cuboid(xf, p(-0.12, -0.21, 0.85), p(0.12, 0.21, 1.45), s);
            m.cuboid(xf, p(-0.06, 0.21, 0.82), p(0.06, 0.29, 1.42), s);
            m.cuboid(xf, p(-0.06, -0.29, 0.82), p(0.06, -0.21, 1.42), s);
            let mut h = b.hrng();
            let head = *xf * Affine3A::from_translation(v(0.0, 0.0, 1.58 * k));
            m.blob(&head, v(0.1, 0.09, 0.12), 0.05, &mut h, s);
        }
    }
}

/// A rider seated at (x, z) on a two-wheeler.
pub(super) fn rider(b: &mut Builder, m: &mut Mesh, xf: &Affine3A, x: f32, z: f32, s: u32) {
    let v = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
    m.cuboid(xf, v(x - 0.12, -0.19, z), v(x + 0.18, 0.19, z + 0.58), s);
    m.cuboid(xf, v(x, -0.17, z - 0.5), v(x + 0.35, -0.05, z + 0.05), s);
    m.cuboid(xf, v(x, 0.05, z - 0.5), v(x + 0.35, 0.17, z + 0.05), s);
    m.cuboid(
        xf,
        v(x + 0.15, -0.27, z + 0.3),
        v(x + 0.7, -0.19, z + 0.4),
        s,
    );
    m.cuboid(xf, v(x + 0.15, 0.19, z + 0.3), v(x + 0.7, 0.27, z + 0.4), s);
    let mut h = b.hrng();
    let head = *xf * Affine3A::from_translation(v(x + 0.12, 0.0, z + 0.72));
    m.blob(&head, v(0.12, 0.11, 0.13), 0.05, &mut h, s);
}

pub(super) fn thing_raw(thing: Thing, moving: bool) -> u32 {
    match (thing, moving) {
        (Thing::Car, false) => CAR,
        (Thing::Car, true) => MOVING_CAR,
        (Thing::Truck, false) => TRUCK,
        (Thing::Truck, true) => MOVING_TRUCK,
        (Thing::Bus, false) => BUS,
        (Thing::Bus, true) => MOVING_BUS,
        (Thing::Bicycle, _) => BICYCLE,
        (Thing::Motorcycle, _) => MOTORCYCLE,
        (Thing::Person, false) => PERSON,
        (Thing::Person, true) => MOVING_PERSON,
        (Thing::Bicyclist, false) => BICYCLIST,
        (Thing::Bicyclist, true) => MOVING_BICYCLIST,
        (Thing::Motorcyclist, false) => MOTORCYCLIST,
        (Thing::Motorcyclist, true) => MOVING_MOTORCYCLIST,
    }
}

pub(super) fn thing_remission(b: &mut Builder, thing: Thing) -> f32 {
    match thing {
        Thing::Car | Thing::Truck | Thing::Bus => {
            // paint: about half the real cars' points read 0 (dark paint
            // and glass), the rest 0.2-0.5
            if b.p(0.5) {
                b.r(0.0, 0.06)
            } else {
                b.r(0.22, 0.6)
            }
        }
        Thing::Person | Thing::Bicyclist | Thing::Motorcyclist => b.r(0.15, 0.45),
        Thing::Bicycle | Thing::Motorcycle => b.r(0.15, 0.4),
    }
}

/// A static thing standing at height `z` at (s, |d|) of side `sign`.
#[allow(clippy::too_many_arguments)]
pub(super) fn place_parked(
    b: &mut Builder,
    road: &Road,
    sign: f32,
    s: f32,
    d: f32,
    z: f32,
    yaw: f32,
    thing: Thing,
) {
    if s < 1.0 || s > road.len() - 1.0 {
        return;
    }
    let rem = thing_remission(b, thing);
    let surf = b.surface(thing_raw(thing, false), rem);
    let mut m = std::mem::take(&mut b.mesh);
    let xf = road.frame(s, sign * d, z, yaw);
    thing_mesh(b, &mut m, &xf, thing, surf);
    b.mesh = m;
}
