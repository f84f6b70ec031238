//! The procedural scene of one sequence: road layout, static structure,
//! parked and moving things, and the ego trajectory. This file holds the
//! road, its cross-section zones, the mesh builder and [`Scene::generate`],
//! which composes what the submodules build (one per kind of thing).

use std::f32::consts::{FRAC_PI_2, PI, TAU};

use glam::{Affine3A, DMat4, DQuat, DVec3, EulerRot, Vec2, Vec3};
use parry3d::partitioning::Bvh;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::classes::*;
use crate::mesh::{Mesh, Surface};
use crate::rng::{HashRng, lattice_noise};

mod backdrop;
mod buildings;
mod furniture;
mod ground;
mod movers;
mod vegetation;
mod vehicles;

use backdrop::*;
use buildings::*;
use furniture::*;
use ground::*;
use movers::*;
use vegetation::*;
use vehicles::*;

/// Height of the sensor above the road (KITTI: 1.73 m).
pub(crate) const SENSOR_HEIGHT: f32 = 1.73;
/// Lateral extent of the modelled world on each side of the road.
const FAR: f32 = 45.0;
/// Road length modelled before the first and after the last ego position.
const MARGIN: f32 = 140.0;
const DS: f32 = 1.0;
/// Where the right side's forced zone begins, metres ahead of the ego's
/// start: it holds one of each parked kind, so that short sequences hold
/// every class, but far enough ahead that the first frames are not all
/// parking lane and parked trucks.
pub(super) const FORCED_AHEAD: f32 = 20.0;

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
    /// Vehicles parked at the kerb, on a parking lane or on the road edge.
    parked: bool,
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
    /// A gravel edge (other-ground) between the sidewalk and the verge:
    /// other-ground is about 1 % of the real points, on every kind of street.
    gravel_w: f32,
    gravel: u32,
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
        self.surfaces[s as usize].extra_dropout = 0.3;
        s
    }
    fn surf_r(&mut self, raw: u32, lo: f32, hi: f32) -> u32 {
        let rem = self.r(lo, hi);
        self.surface(raw, rem)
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
        // Base remissions: the real frames' median per class over the
        // sensor's mean loss (about 0.85), spread from zone to zone.
        let marking = b.surf_r(LANE_MARKING, 0.5, 0.75);
        let sidewalk = b.surf_r(SIDEWALK, 0.32, 0.42);
        let island = b.surf_r(OTHER_GROUND, 0.28, 0.4);
        let terrain = b.surf_r(TERRAIN, 0.36, 0.46);
        let mut center = Vec::new();
        let mut s = 0.0;
        while s < len {
            let s1 = s + b.r(30.0, 90.0);
            let u = b.r(0.0, 1.0);
            let kind = if s1 > s0 - 20.0 && s < s0 + 40.0 {
                Center::Dashed
            } else if u < 0.1 {
                // islands are other-ground, 1 % of the real points
                Center::Island
            } else if u < 0.3 {
                Center::Solid
            } else {
                Center::Dashed
            };
            let road_surf = b.surf_r(ROAD, 0.24, 0.34);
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
            let forced_from = (sign < 0.0).then_some(s0 + FORCED_AHEAD);
            let mut s = 0.0;
            while s < len {
                let mut s1 = s + b.r(25.0, 75.0);
                // the zone before the forced one ends where it begins
                let forced = forced_from == Some(s);
                if let Some(f) = forced_from {
                    if s < f && s1 > f {
                        s1 = f;
                    } else if forced {
                        s1 = s1.max(f + 80.0);
                    }
                }
                // Real streets have few marked parking lanes (about 1 % of
                // the points, against 28 % road): short bays, often. The
                // forced zone parks its vehicles on the road edge.
                let parking = !forced && b.p(0.2);
                if parking {
                    s1 = s + b.r(12.0, 25.0);
                }
                let edge_line = b.p(0.6);
                let verge_other = !forced && b.p(0.05);
                let verge = if verge_other {
                    b.surf_r(OTHER_GROUND, 0.28, 0.4)
                } else {
                    terrain
                };
                let u = b.r(0.0, 1.0);
                // Mostly green frontage: the real frames are a fifth
                // vegetation and a sixth terrain, buildings a thirteenth.
                let frontage = if u < 0.32 {
                    Frontage::Buildings
                } else if u < 0.5 {
                    Frontage::Yards
                } else if u < 0.88 {
                    Frontage::Park
                } else {
                    Frontage::Open
                };
                let verge_trees = forced || b.p(0.85);
                let strip = if parking {
                    b.surf_r(PARKING, 0.32, 0.42)
                } else {
                    b.surf_r(ROAD, 0.24, 0.34)
                };
                zones.push(SideZone {
                    s0: s,
                    s1,
                    parked: forced || parking,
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
                walk_w: b.r(1.5, 4.0),
                verge_w: b.r(1.5, 7.0),
                gravel_w: b.r(0.25, 0.45),
                gravel: b.surf_r(OTHER_GROUND, 0.28, 0.4),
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
        for side in &sides {
            clutter(&mut b, &road, side, lane_w, kerb_h);
        }
        backdrop(&mut b, &road, kerb_h + 0.05);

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
