//! What the annotators left unlabelled: the far background behind the
//! modelled street (woods, hills, distant blocks) and small clutter by the
//! road (bins, boxes, benches). About one real point in twenty is
//! unlabelled, most of them far away and too dim to read a remission.

use super::*;

/// A ragged wall of unlabelled background on both sides, just beyond the
/// modelled world (|d| > `FAR`): it catches the upper beams that would
/// otherwise see sky, as the real scans' upper beams mostly return.
pub(super) fn backdrop(b: &mut Builder, road: &Road, z: f32) {
    for sign in [-1.0f32, 1.0] {
        let mut x = b.r(0.0, 6.0);
        while x < road.len() {
            let s = b.surf_r(UNLABELED, 0.02, 0.3);
            let (rx, ry, rz) = (b.r(4.0, 8.0), b.r(3.0, 6.0), b.r(5.0, 12.0));
            let xf = road.frame(x, sign * (FAR + ry + b.r(0.0, 15.0)), z + 0.4 * rz, 0.0);
            let mut hr = b.hrng();
            b.mesh.blob(&xf, Vec3::new(rx, ry, rz), 0.25, &mut hr, s);
            x += b.r(0.8, 1.4) * rx;
        }
    }
}

/// Unlabelled clutter at the back of the sidewalk: bins and boxes.
pub(super) fn clutter(b: &mut Builder, road: &Road, side: &Side, lane_w: f32, z: f32) {
    let back = side.kerb(lane_w) + side.walk_w - 0.4;
    let mut x = b.r(2.0, 20.0);
    while x < road.len() - 1.0 {
        let s = b.surf_r(OTHER_OBJECT, 0.15, 0.5);
        let (w, h) = (b.r(0.4, 0.9), b.r(0.6, 1.3));
        let xf = road.frame(x, side.sign * back, z, b.r(-0.3, 0.3));
        b.mesh.cuboid(
            &xf,
            Vec3::new(-w / 2.0, -w / 2.0, 0.0),
            Vec3::new(w / 2.0, w / 2.0, h),
            s,
        );
        x += b.r(5.0, 20.0);
    }
}
