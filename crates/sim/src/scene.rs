//! The procedural scene of one sequence: road layout, static structure,
//! parked and moving things, and the ego trajectory.

use std::f32::consts::{FRAC_PI_2, PI, TAU};

use glam::{Affine3A, DMat4, DQuat, DVec3, EulerRot, Vec2, Vec3};
use parry3d::partitioning::Bvh;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::classes::*;
use crate::mesh::{Mesh, Surface};
use crate::rng::{HashRng, lattice_noise};

/// Height of the sensor above the road (KITTI: 1.73 m).
pub(crate) const SENSOR_HEIGHT: f32 = 1.73;
/// Lateral extent of the modelled world on each side of the road.
const FAR: f32 = 45.0;
/// Road length modelled before the first and after the last ego position.
const MARGIN: f32 = 140.0;
const DS: f32 = 1.0;

/// The road centreline, sampled every `DS` metres of arc length.
pub(crate) struct Road {
    pts: Vec<Vec2>,
    heading: Vec<f32>,
}

impl Road {
    fn generate(len: f32, rng: &mut ChaCha8Rng) -> Road {
        let n = (len / DS).ceil() as usize + 2;
        let mut pts = Vec::with_capacity(n);
        let mut heading = Vec::with_capacity(n);
        let (mut p, mut th, mut k) = (Vec2::ZERO, 0.0f32, 0.0f32);
        let mut target = 0.0f32;
        let mut left_in_section = 0.0f32;
        let mut straight = true;
        for _ in 0..n {
            if left_in_section <= 0.0 {
                straight = !straight || rng.random::<f32>() < 0.3;
                if straight {
                    target = 0.0;
                    left_in_section = rng.random_range(25.0..110.0);
                } else {
                    let radius = rng.random_range(60.0..220.0);
                    let angle = rng.random_range(0.15..0.8f32);
                    let sign = if th > 0.45 {
                        -1.0
                    } else if th < -0.45 || rng.random::<bool>() {
                        1.0
                    } else {
                        -1.0
                    };
                    target = sign / radius;
                    left_in_section = angle * radius;
                }
            }
            pts.push(p);
            heading.push(th);
            k += (target - k) * 0.12;
            let mid = th + 0.5 * k * DS;
            p += DS * Vec2::new(mid.cos(), mid.sin());
            th += k * DS;
            left_in_section -= DS;
        }
        Road { pts, heading }
    }

    pub fn len(&self) -> f32 {
        (self.pts.len() - 1) as f32 * DS
    }

    fn at(&self, s: f32) -> (Vec2, f32) {
        let x = (s / DS).clamp(0.0, (self.pts.len() - 1) as f32);
        let i = (x.floor() as usize).min(self.pts.len() - 2);
        let f = x - i as f32;
        (
            self.pts[i].lerp(self.pts[i + 1], f),
            self.heading[i] + f * (self.heading[i + 1] - self.heading[i]),
        )
    }

    /// The world point at arc length `s`, lateral offset `d` (left
    /// positive) and height `z`.
    pub fn point(&self, s: f32, d: f32, z: f32) -> Vec3 {
        let (p, th) = self.at(s);
        let n = Vec2::new(-th.sin(), th.cos());
        let q = p + d * n;
        Vec3::new(q.x, q.y, z)
    }

    /// A local frame at (s, d, z): x along the road turned by `yaw`, z up.
    pub fn frame(&self, s: f32, d: f32, z: f32, yaw: f32) -> Affine3A {
        let (_, th) = self.at(s);
        Affine3A::from_translation(self.point(s, d, z)) * Affine3A::from_rotation_z(th + yaw)
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Center {
    Dashed,
    Solid,
    Island,
}

struct CenterZone {
    s1: f32,
    kind: Center,
    road: u32,
}

#[derive(Clone, Copy, PartialEq)]
enum Frontage {
    Buildings,
    Yards,
    Park,
    Open,
}

struct SideZone {
    s0: f32,
    s1: f32,
    parking: bool,
    edge_line: bool,
    verge: u32,
    verge_rough: bool,
    frontage: Frontage,
    verge_trees: bool,
    strip: u32,
}

/// Cross-section of one side of the road (distances from the centreline).
struct Side {
    sign: f32,
    park_w: f32,
    walk_w: f32,
    verge_w: f32,
    zones: Vec<SideZone>,
}

impl Side {
    fn kerb(&self, lane_w: f32) -> f32 {
        lane_w + self.park_w
    }
    fn zone(&self, s: f32) -> &SideZone {
        self.zones
            .iter()
            .find(|z| s < z.s1)
            .unwrap_or(self.zones.last().unwrap())
    }
}

/// A moving thing: its mesh in its own frame and its path along the road.
pub(crate) struct Mover {
    pub mesh: Mesh,
    pub bvh: Bvh,
    pub center: Vec3,
    pub radius: f32,
    s_start: f32,
    /// Metres along the road per frame (negative: oncoming).
    speed: f32,
    d: f32,
    z: f32,
}

impl Mover {
    /// `world_from_local` at `frame`, `None` where it is off the modelled road.
    pub fn pose(&self, road: &Road, frame: usize) -> Option<Affine3A> {
        let s = self.s_start + self.speed * frame as f32;
        let yaw = if self.speed < 0.0 { PI } else { 0.0 };
        (s > 2.0 && s < road.len() - 2.0).then(|| road.frame(s, self.d, self.z, yaw))
    }
}

pub(crate) struct Scene {
    pub surfaces: Vec<Surface>,
    pub mesh: Mesh,
    pub movers: Vec<Mover>,
    pub road: Road,
    /// Sensor pose per frame in the simulator's world (z up, road at z = 0).
    pub world_from_velo: Vec<DMat4>,
}

struct Builder {
    rng: ChaCha8Rng,
    key: u64,
    surfaces: Vec<Surface>,
    next_instance: u32,
    mesh: Mesh,
}

impl Builder {
    fn r(&mut self, lo: f32, hi: f32) -> f32 {
        self.rng.random_range(lo..hi)
    }
    fn p(&mut self, p: f64) -> bool {
        self.rng.random_bool(p)
    }
    fn hrng(&mut self) -> HashRng {
        HashRng::new(self.key, self.rng.random(), 7)
    }
    fn surface(&mut self, raw: u32, remission: f32) -> u32 {
        let instance = if is_thing(raw) {
            let id = self.next_instance;
            self.next_instance = if self.next_instance >= 0xFFFF {
                1
            } else {
                self.next_instance + 1
            };
            id
        } else {
            0
        };
        let depth_scatter = if raw == VEGETATION { 0.12 } else { 0.0 };
        self.surfaces.push(Surface {
            label: raw | (instance << 16),
            remission,
            depth_scatter,
            extra_dropout: 0.0,
        });
        (self.surfaces.len() - 1) as u32
    }
    /// Window glass: part of the building, dark and mostly without return.
    fn glass(&mut self) -> u32 {
        let s = self.surf_r(BUILDING, 0.03, 0.1);
        self.surfaces[s as usize].extra_dropout = 0.6;
        s
    }
    fn surf_r(&mut self, raw: u32, lo: f32, hi: f32) -> u32 {
        let rem = self.r(lo, hi);
        self.surface(raw, rem)
    }
}

/// What kind of thing a vehicle-like object is.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Thing {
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
    fn length(self) -> f32 {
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
fn thing_mesh(b: &mut Builder, m: &mut Mesh, xf: &Affine3A, thing: Thing, s: u32) {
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
fn rider(b: &mut Builder, m: &mut Mesh, xf: &Affine3A, x: f32, z: f32, s: u32) {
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

fn thing_raw(thing: Thing, moving: bool) -> u32 {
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

fn thing_remission(b: &mut Builder, thing: Thing) -> f32 {
    match thing {
        Thing::Car | Thing::Truck | Thing::Bus => {
            // paint: dark to bright
            let u: f32 = b.r(0.0, 1.0);
            0.06 + 0.6 * u * u
        }
        Thing::Person | Thing::Bicyclist | Thing::Motorcyclist => b.r(0.15, 0.45),
        Thing::Bicycle | Thing::Motorcycle => b.r(0.15, 0.4),
    }
}

/// The ego speed (metres between consecutive frames): 0.5-1.5 m per frame
/// while cruising, with occasional stops.
fn ego_steps(frames: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    enum State {
        Cruise,
        Braking,
        Stopped(u32),
        Starting,
    }
    let mut steps = Vec::with_capacity(frames);
    let mut v: f32 = rng.random_range(0.7..1.3);
    let mut state = State::Cruise;
    let mut next_stop = rng.random_range(20..70usize);
    for f in 0..frames.saturating_sub(1) {
        match state {
            State::Cruise => {
                v = (v + rng.random_range(-0.08..0.08f32)).clamp(0.5, 1.5);
                if f >= next_stop {
                    state = State::Braking;
                }
            }
            State::Braking => {
                v *= 0.5;
                if v < 0.08 {
                    v = 0.0;
                    state = State::Stopped(rng.random_range(3..10));
                }
            }
            State::Stopped(n) => {
                v = 0.0;
                state = if n <= 1 {
                    State::Starting
                } else {
                    State::Stopped(n - 1)
                };
            }
            State::Starting => {
                v += 0.2;
                if v >= 0.5 {
                    state = State::Cruise;
                    next_stop = f + rng.random_range(40..120);
                }
            }
        }
        steps.push(v);
    }
    steps
}

impl Scene {
    pub fn generate(seed: u64, frames: usize) -> Scene {
        let mut b = Builder {
            rng: ChaCha8Rng::seed_from_u64(seed),
            key: seed,
            surfaces: Vec::new(),
            next_instance: 1,
            mesh: Mesh::default(),
        };

        // --- ego motion and road --------------------------------------
        let steps = ego_steps(frames, &mut b.rng);
        let travel: f32 = steps.iter().sum();
        let s0 = MARGIN;
        let road = Road::generate(s0 + travel + MARGIN, &mut b.rng);
        let len = road.len();

        let lane_w = b.r(3.3, 3.8);
        let kerb_h = b.r(0.12, 0.18);
        let island_h = b.r(0.1, 0.16);

        // --- zones ----------------------------------------------------
        let marking = b.surf_r(LANE_MARKING, 0.55, 0.8);
        let sidewalk = b.surf_r(SIDEWALK, 0.26, 0.4);
        let island = b.surf_r(OTHER_GROUND, 0.22, 0.35);
        let terrain = b.surf_r(TERRAIN, 0.33, 0.52);
        let mut center = Vec::new();
        let mut s = 0.0;
        while s < len {
            let s1 = s + b.r(30.0, 90.0);
            let u = b.r(0.0, 1.0);
            let kind = if s1 > s0 - 20.0 && s < s0 + 40.0 {
                Center::Dashed
            } else if u < 0.2 {
                Center::Island
            } else if u < 0.35 {
                Center::Solid
            } else {
                Center::Dashed
            };
            let road_surf = b.surf_r(ROAD, 0.16, 0.3);
            center.push(CenterZone {
                s1,
                kind,
                road: road_surf,
            });
            s = s1;
        }
        let mut sides = Vec::new();
        for sign in [-1.0f32, 1.0] {
            let mut zones = Vec::new();
            let mut s = 0.0;
            while s < len {
                let s1 = s + b.r(25.0, 75.0);
                let forced = sign < 0.0 && s1 > s0 - 10.0 && s < s0 + 10.0;
                let s1 = if forced { s1.max(s0 + 70.0) } else { s1 };
                let parking = forced || b.p(0.6);
                let edge_line = b.p(0.6);
                let verge_other = !forced && b.p(0.4);
                let verge = if verge_other {
                    b.surf_r(OTHER_GROUND, 0.22, 0.36)
                } else {
                    terrain
                };
                let u = b.r(0.0, 1.0);
                let frontage = if forced || u < 0.5 {
                    Frontage::Buildings
                } else if u < 0.72 {
                    Frontage::Yards
                } else if u < 0.9 {
                    Frontage::Park
                } else {
                    Frontage::Open
                };
                let verge_trees = forced || b.p(0.75);
                let strip = if parking {
                    b.surf_r(PARKING, 0.18, 0.33)
                } else {
                    b.surf_r(ROAD, 0.16, 0.3)
                };
                zones.push(SideZone {
                    s0: s,
                    s1,
                    parking,
                    edge_line,
                    verge,
                    verge_rough: !verge_other,
                    frontage,
                    verge_trees,
                    strip,
                });
                s = s1;
            }
            sides.push(Side {
                sign,
                park_w: b.r(2.0, 2.5),
                walk_w: b.r(2.0, 4.5),
                verge_w: b.r(0.6, 4.0),
                zones,
            });
        }

        // --- ground mesh ------------------------------------------------
        ground(
            &mut b, &road, &center, &sides, lane_w, kerb_h, island_h, marking, sidewalk, island,
            terrain,
        );

        // --- static things and structure --------------------------------
        for side in &sides {
            side_objects(&mut b, &road, side, lane_w, kerb_h, s0);
        }

        // --- ego poses ----------------------------------------------------
        let mut world_from_velo = Vec::with_capacity(frames);
        let mut s_e = s0;
        let (ph1, ph2, ph3) = (b.r(0.0, TAU), b.r(0.0, TAU), b.r(0.0, TAU));
        let d_base = -(lane_w / 2.0 - 0.15);
        for f in 0..frames {
            let d_of = |s: f32| d_base + 0.08 * (s / 23.0 + ph1).sin();
            let d_e = d_of(s_e);
            let slope = (d_of(s_e + 0.5) - d_of(s_e - 0.5)).atan();
            let (_, th) = road.at(s_e);
            let p = road.point(s_e, d_e, SENSOR_HEIGHT);
            let accel = if f > 0 && f < steps.len() {
                steps[f] - steps[f - 1]
            } else {
                0.0
            };
            let t = f as f32;
            let pitch = 0.003 * (t * 0.31 + ph2).sin() + 0.01 * accel;
            let roll = 0.003 * (t * 0.23 + ph3).sin();
            let q = DQuat::from_euler(
                EulerRot::ZYX,
                (th + slope) as f64,
                pitch as f64,
                roll as f64,
            );
            world_from_velo.push(DMat4::from_rotation_translation(
                q,
                DVec3::new(p.x as f64, p.y as f64, p.z as f64),
            ));
            if f < steps.len() {
                s_e += steps[f];
            }
        }

        // --- moving things --------------------------------------------------
        let movers = movers(&mut b, &road, &sides, lane_w, kerb_h, s0, frames);

        Scene {
            surfaces: b.surfaces,
            mesh: b.mesh,
            movers,
            road,
            world_from_velo,
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn ground(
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
        Verge,
        Far,
    }
    // Bands from the right far edge to the left far edge: (d0, d1, side, kind).
    let mut bands: Vec<(f32, f32, usize, Kind)> = Vec::new();
    for (si, side) in sides.iter().enumerate() {
        let k = side.kerb(lane_w);
        let e = k + side.walk_w;
        let v = e + side.verge_w;
        let mut list = vec![
            (0.075, 0.6, Kind::CenterOuter),
            (0.6, lane_w - 0.15, Kind::Lane),
            (lane_w - 0.15, lane_w, Kind::Edge),
            (lane_w, k, Kind::Strip),
            (k, e, Kind::Walk),
            (e, v, Kind::Verge),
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

/// A tree (trunk + crown) standing on the ground at `xf`.
fn tree(b: &mut Builder, xf: &Affine3A) {
    let trunk_s = b.surf_r(TRUNK, 0.28, 0.42);
    let crown_s = b.surf_r(VEGETATION, 0.4, 0.62);
    let r = b.r(0.1, 0.28);
    let h = b.r(1.8, 3.6);
    let rc = b.r(1.4, 3.4);
    let mut m = std::mem::take(&mut b.mesh);
    m.prism_z(xf, r, -0.2, h + rc * 0.5, 8, trunk_s);
    let mut hr = b.hrng();
    let c = *xf * Affine3A::from_translation(Vec3::new(0.0, 0.0, h + 0.6 * rc));
    let zr = rc * b.r(0.8, 1.3);
    m.blob(
        &c,
        Vec3::new(rc, rc * b.r(0.8, 1.2), zr),
        0.22,
        &mut hr,
        crown_s,
    );
    b.mesh = m;
}

fn bush(b: &mut Builder, xf: &Affine3A, r: f32) {
    let s = b.surf_r(VEGETATION, 0.4, 0.62);
    let mut hr = b.hrng();
    let c = *xf * Affine3A::from_translation(Vec3::new(0.0, 0.0, 0.55 * r));
    let rad = Vec3::new(r * b.r(0.8, 1.4), r * b.r(0.8, 1.2), r * b.r(0.6, 0.9));
    b.mesh.blob(&c, rad, 0.25, &mut hr, s);
}

/// A hedge along the road from s0 to s1 at |d| = `d` (outer side `sign`).
fn hedge(b: &mut Builder, road: &Road, sign: f32, s0: f32, s1: f32, d: f32, z: f32) {
    let s = b.surf_r(VEGETATION, 0.4, 0.6);
    let h = b.r(0.8, 1.8);
    let w = b.r(0.5, 0.9);
    let mut x = s0;
    while x < s1 {
        let mut hr = b.hrng();
        let xf = road.frame(x, sign * d, z + h * 0.5, 0.0);
        b.mesh
            .blob(&xf, Vec3::new(0.7, w, h * 0.55), 0.2, &mut hr, s);
        x += 0.9;
    }
}

/// A fence along the road (|d| = `d`) from s0 to s1, as straight panels.
fn fence_along(b: &mut Builder, road: &Road, sign: f32, s0: f32, s1: f32, d: f32, z: f32) {
    let s = b.surf_r(FENCE, 0.2, 0.5);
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
fn fence_panel(b: &mut Builder, a: Vec3, c: Vec3, h: f32, picket: bool, s: u32) {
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

/// Facade of one building section in its local frame (x along the road,
/// y into the building, front plane at y = `y`): bays (one window wide)
/// set forward or back by up to `bay_depth`, each with a recessed window
/// per floor; shop windows on the ground floor.
struct Facade {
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
fn facade(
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
fn building(
    b: &mut Builder,
    road: &Road,
    sign: f32,
    s0: f32,
    w: f32,
    front: f32,
    depth: f32,
    z: f32,
) {
    let s = b.surf_r(BUILDING, 0.12, 0.45);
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

fn side_objects(b: &mut Builder, road: &Road, side: &Side, lane_w: f32, kerb_h: f32, s_ego: f32) {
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
        let near_ego = zs1 > s_ego - 10.0 && zone.s0 < s_ego + 10.0 && sg < 0.0;

        // parked vehicles
        if zone.parking {
            let mut forced = if near_ego {
                vec![
                    Thing::Car,
                    Thing::Car,
                    Thing::Motorcycle,
                    Thing::Car,
                    Thing::Truck,
                    Thing::Car,
                    Thing::Car,
                    Thing::Bus,
                ]
            } else {
                Vec::new()
            };
            let mut x = if near_ego {
                s_ego - 4.0
            } else {
                zs0 + b.r(1.0, 6.0)
            };
            if near_ego {
                // a few cars behind the start, too
                let mut y = s_ego - 8.0;
                while y > zs0 + 3.0 {
                    let t = Thing::Car;
                    place_parked(
                        b,
                        road,
                        sg,
                        y - t.length() / 2.0,
                        lane_w + side.park_w / 2.0,
                        0.0,
                        park_yaw,
                        t,
                    );
                    y -= t.length() + b.r(0.6, 4.0);
                }
            }
            while x < zs1 - 5.0 {
                let thing = if !forced.is_empty() {
                    forced.remove(0)
                } else {
                    let u = b.r(0.0, 1.0);
                    if u < 0.22 {
                        x += b.r(4.0, 12.0); // empty space
                        continue;
                    } else if u < 0.8 {
                        Thing::Car
                    } else if u < 0.87 {
                        Thing::Truck
                    } else if u < 0.92 {
                        Thing::Bus
                    } else {
                        Thing::Motorcycle
                    }
                };
                let l = thing.length();
                if x + l > zs1 - 1.0 {
                    break;
                }
                let d = lane_w + side.park_w / 2.0 + b.r(-0.15, 0.15);
                let yaw = park_yaw + b.r(-0.03, 0.03);
                place_parked(b, road, sg, x + l / 2.0, d, 0.0, yaw, thing);
                x += l + b.r(0.6, 3.5);
            }
        }

        // street lights and signs near the kerb
        let mut x = zs0 + b.r(2.0, 20.0);
        while x < zs1 {
            let s_pole = b.surf_r(POLE, 0.22, 0.4);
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
            x = s_ego + 9.0;
        }
        while x < zs1 {
            let s_pole = b.surf_r(POLE, 0.22, 0.4);
            let s_sign = b.surf_r(TRAFFIC_SIGN, 0.8, 0.97);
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
        let n_bikes = if near_ego { 1 } else { usize::from(b.p(0.5)) };
        for g in 0..n_bikes {
            let mut x = if near_ego && g == 0 {
                s_ego + 4.0
            } else {
                b.r(zs0, zs1)
            };
            let count = b.rng.random_range(1..=4);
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
        let groups = if near_ego {
            3
        } else {
            b.rng.random_range(0..3)
        };
        for g in 0..groups {
            let x = if near_ego && g == 0 {
                s_ego + 14.0
            } else {
                b.r(zs0, zs1)
            };
            let count = b.rng.random_range(1..=3);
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
            let mut x = zs0 + b.r(1.0, 8.0);
            while x < zs1 {
                let xf = road.frame(x, sg * (e + side.verge_w / 2.0), z_walk, 0.0);
                if b.p(0.8) {
                    tree(b, &xf);
                } else {
                    let r = b.r(0.4, 0.9).min(side.verge_w * 0.5);
                    bush(b, &xf, r);
                }
                x += b.r(6.0, 14.0);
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
                    let sb = b.r(0.3, 5.0);
                    let depth = b.r(8.0, 18.0);
                    building(b, road, sg, x, w, v + sb, depth, z_far);
                    if sb > 2.0 && b.p(0.4) {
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
                            let s = b.surf_r(FENCE, 0.2, 0.5);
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
                if b.p(0.7) {
                    fence_along(b, road, sg, zs0, zs1, v + 0.3, z_far);
                } else {
                    hedge(b, road, sg, zs0, zs1, v + 0.6, z_far);
                }
                let mut x = zs0 + b.r(0.0, 4.0);
                while x < zs1 - 8.0 {
                    let lot = b.r(12.0, 24.0).min(zs1 - x);
                    // lot boundary fence, perpendicular to the road
                    let s = b.surf_r(FENCE, 0.2, 0.5);
                    let h = b.r(1.0, 1.9);
                    let back = b.r(18.0, 30.0);
                    fence_panel(
                        b,
                        road.point(x, sg * (v + 0.3), z_far),
                        road.point(x, sg * (v + back), z_far),
                        h,
                        false,
                        s,
                    );
                    if lot > 10.0 {
                        let w = b.r(7.0, (lot - 2.0).min(14.0));
                        let front = v + b.r(5.0, 12.0);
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
                if park && b.p(0.5) {
                    hedge(b, road, sg, zs0, zs1, v + 0.7, z_far);
                }
                let area = (zs1 - zs0) * (FAR - v);
                let n_trees = (area / if park { 120.0 } else { 500.0 }) as usize;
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

/// A static thing standing at height `z` at (s, |d|) of side `sign`.
#[allow(clippy::too_many_arguments)]
fn place_parked(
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

fn movers(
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
        } else if u < 0.8 {
            Thing::Car
        } else if u < 0.88 {
            Thing::Truck
        } else if u < 0.94 {
            Thing::Bus
        } else {
            Thing::Motorcyclist
        };
        first = false;
        specs.push((thing, s, -v_on, lane_w / 2.0, 0.0));
        s += thing.length() + b.r(12.0, 60.0);
    }
    let mut s = s_ego + b.r(10.0, 25.0);
    while s > 0.0 {
        s -= b.r(18.0, 60.0);
        specs.push((Thing::Car, s, -v_on, lane_w / 2.0, 0.0));
    }
    // traffic ahead of the ego in its own lane, faster than the ego
    let v_ahead = b.r(1.65, 2.1);
    let mut s = s_ego + b.r(14.0, 30.0);
    for _ in 0..b.rng.random_range(1..=3) {
        specs.push((Thing::Car, s, v_ahead, -lane_w / 2.0, 0.0));
        s += b.r(15.0, 40.0);
    }
    // cyclists at the lane edges
    let v_cyc = b.r(0.35, 0.6);
    let mut s = s_ego + b.r(8.0, 16.0);
    for _ in 0..b.rng.random_range(1..=2) {
        specs.push((Thing::Bicyclist, s, v_cyc, -(lane_w - 0.35), 0.0));
        s += b.r(12.0, 40.0);
    }
    let v_cyc2 = b.r(0.35, 0.6);
    let mut s = s_ego + b.r(20.0, 60.0);
    for _ in 0..b.rng.random_range(0..=2) {
        specs.push((Thing::Bicyclist, s, -v_cyc2, lane_w - 0.35, 0.0));
        s += b.r(15.0, 50.0);
    }
    // pedestrians on the sidewalks
    for side in sides {
        let k = side.kerb(lane_w);
        let n = (len / 28.0) as usize;
        for j in 0..n {
            let s = if j == 0 {
                s_ego + b.r(3.0, 12.0)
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
