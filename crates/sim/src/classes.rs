//! Raw SemanticKITTI ids written by the simulator.

/// Unlabelled points: what the annotators left out, mostly far
/// background (train id 0, not scored).
pub const UNLABELED: u32 = 0;
/// Unlabelled clutter near the road (bins, boxes, benches; train id 0).
pub const OTHER_OBJECT: u32 = 99;

pub const ROAD: u32 = 40;
pub const LANE_MARKING: u32 = 60;
pub const PARKING: u32 = 44;
pub const SIDEWALK: u32 = 48;
pub const OTHER_GROUND: u32 = 49;
pub const BUILDING: u32 = 50;
pub const FENCE: u32 = 51;
pub const VEGETATION: u32 = 70;
pub const TRUNK: u32 = 71;
pub const TERRAIN: u32 = 72;
pub const POLE: u32 = 80;
pub const TRAFFIC_SIGN: u32 = 81;

pub const CAR: u32 = 10;
pub const BICYCLE: u32 = 11;
pub const BUS: u32 = 13;
pub const MOTORCYCLE: u32 = 15;
pub const TRUCK: u32 = 18;
pub const PERSON: u32 = 30;
pub const BICYCLIST: u32 = 31;
pub const MOTORCYCLIST: u32 = 32;

pub const MOVING_CAR: u32 = 252;
pub const MOVING_BICYCLIST: u32 = 253;
pub const MOVING_PERSON: u32 = 254;
pub const MOVING_MOTORCYCLIST: u32 = 255;
pub const MOVING_BUS: u32 = 257;
pub const MOVING_TRUCK: u32 = 258;

/// Whether a raw id is a "thing" (train classes 1-8), which carries an
/// instance id.
pub fn is_thing(raw: u32) -> bool {
    matches!(raw, 10..=32 | 252..=259)
}

/// Whether a raw id is one of the moving-* classes.
pub fn is_moving(raw: u32) -> bool {
    (252..=259).contains(&raw)
}
