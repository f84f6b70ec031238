//! Vegetation: trees (trunk and crown), bushes and hedges.

use super::*;

/// A tree (trunk + crown) standing on the ground at `xf`.
pub(super) fn tree(b: &mut Builder, xf: &Affine3A) {
    let trunk_s = b.surf_r(TRUNK, 0.3, 0.46);
    let crown_s = b.surf_r(VEGETATION, 0.24, 0.5);
    let r = b.r(0.08, 0.2);
    let h = b.r(1.8, 3.6);
    let rc = b.r(1.6, 3.8);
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

pub(super) fn bush(b: &mut Builder, xf: &Affine3A, r: f32) {
    let s = b.surf_r(VEGETATION, 0.24, 0.5);
    let mut hr = b.hrng();
    let c = *xf * Affine3A::from_translation(Vec3::new(0.0, 0.0, 0.55 * r));
    let rad = Vec3::new(r * b.r(0.8, 1.4), r * b.r(0.8, 1.2), r * b.r(0.6, 0.9));
    b.mesh.blob(&c, rad, 0.25, &mut hr, s);
}

/// A hedge along the road from s0 to s1 at |d| = `d` (outer side `sign`).
pub(super) fn hedge(b: &mut Builder, road: &Road, sign: f32, s0: f32, s1: f32, d: f32, z: f32) {
    let s = b.surf_r(VEGETATION, 0.24, 0.5);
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
