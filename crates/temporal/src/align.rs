use glam::{DMat4, DVec3};
use rayon::prelude::*;

/// Rows per rayon task in the per-point loops: large enough that the task
/// overhead vanishes, small enough to balance two to a few dozen threads.
pub(crate) const CHUNK: usize = 4096;

/// Applies a rigid transform to points, in float64, rounding the result to
/// float32: `out[i] = m * p[i]`.
pub fn transform_points(m: DMat4, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let mut out = vec![[0.0f32; 3]; points.len()];
    transform_points_into(m, points, &mut out);
    out
}

/// [`transform_points`] into a buffer of the same length.
pub fn transform_points_into(m: DMat4, points: &[[f32; 3]], out: &mut [[f32; 3]]) {
    assert_eq!(points.len(), out.len());
    out.par_chunks_mut(CHUNK)
        .zip(points.par_chunks(CHUNK))
        .for_each(|(o, p)| {
            for (o, p) in o.iter_mut().zip(p) {
                let v = transform(&m, p);
                *o = [v.x as f32, v.y as f32, v.z as f32];
            }
        });
}

#[inline(always)]
pub(crate) fn transform(m: &DMat4, p: &[f32; 3]) -> DVec3 {
    m.transform_point3(DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
}
