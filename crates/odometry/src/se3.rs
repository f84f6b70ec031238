//! SE(3) on glam's `DAffine3`: the exponential and logarithm maps
//! (Sophus's tangent order: translation part first, then rotation), and
//! the angle of a rotation.
//!
//! glam is already in the tree (parry3d, every crate's poses); its
//! `DAffine3` product and point transform are what ICP runs per point.

use glam::{DAffine3, DMat3, DQuat, DVec3};

/// The skew-symmetric matrix of `v`: `hat(v) * p == v.cross(p)`.
pub fn hat(v: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, v.z, -v.y),
        DVec3::new(-v.z, 0.0, v.x),
        DVec3::new(v.y, -v.x, 0.0),
    )
}

/// Below this angle (radians) the series of the closed forms are used:
/// their next term is ~theta^4 / 120, far below f64's precision.
const SMALL_ANGLE: f64 = 1e-6;

/// `exp` of the tangent vector `[upsilon, omega]` (translation part,
/// rotation part): the rotation `exp(hat(omega))` and the translation
/// `V(omega) * upsilon`, `V` being SO(3)'s left Jacobian.
pub fn exp(upsilon: DVec3, omega: DVec3) -> DAffine3 {
    let theta = omega.length();
    let w = hat(omega);
    let w2 = w * w;
    let (rotation, v) = if theta < SMALL_ANGLE {
        (
            DMat3::IDENTITY + w + w2 * 0.5,
            DMat3::IDENTITY + w * 0.5 + w2 * (1.0 / 6.0),
        )
    } else {
        let (s, c) = theta.sin_cos();
        let t2 = theta * theta;
        (
            DMat3::from_axis_angle(omega / theta, theta),
            DMat3::IDENTITY + w * ((1.0 - c) / t2) + w2 * ((theta - s) / (t2 * theta)),
        )
    };
    DAffine3::from_mat3_translation(rotation, v * upsilon)
}

/// `log` of a rigid transform: `(upsilon, omega)` with
/// `exp(upsilon, omega) == t`.
pub fn log(t: &DAffine3) -> (DVec3, DVec3) {
    let (axis, angle) = DQuat::from_mat3(&t.matrix3).to_axis_angle();
    // to_axis_angle gives an angle in [0, 2 pi): the shortest rotation is
    // the one in (-pi, pi].
    let angle = if angle > std::f64::consts::PI {
        angle - 2.0 * std::f64::consts::PI
    } else {
        angle
    };
    let omega = axis * angle;
    let theta = omega.length();
    let w = hat(omega);
    let w2 = w * w;
    let v_inv = if theta < SMALL_ANGLE {
        DMat3::IDENTITY - w * 0.5 + w2 * (1.0 / 12.0)
    } else {
        let (s, c) = theta.sin_cos();
        DMat3::IDENTITY - w * 0.5 + w2 * ((1.0 - theta * s / (2.0 * (1.0 - c))) / (theta * theta))
    };
    (v_inv * t.translation, omega)
}

/// The angle (radians, in [0, pi]) of the rotation part of `t`, accurate
/// for small angles too (2 atan2 of the quaternion's parts, not the
/// ill-conditioned acos of the trace).
pub fn rotation_angle(t: &DAffine3) -> f64 {
    let q = DQuat::from_mat3(&t.matrix3);
    2.0 * DVec3::new(q.x, q.y, q.z).length().atan2(q.w.abs())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &DAffine3, b: &DAffine3, tol: f64) -> bool {
        a.to_cols_array()
            .iter()
            .zip(b.to_cols_array())
            .all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn exp_log_round_trip_and_hand_cases() {
        // A quarter turn about z with no translation part: R maps x to y.
        let t = exp(
            DVec3::ZERO,
            DVec3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        assert!((t.transform_point3(DVec3::X) - DVec3::Y).length() < 1e-12);
        // Pure translation.
        let t = exp(DVec3::new(1.0, 2.0, 3.0), DVec3::ZERO);
        assert_eq!(t.translation, DVec3::new(1.0, 2.0, 3.0));
        // Round trips, large and tiny angles (fixed values, no RNG).
        for (u, w) in [
            (DVec3::new(0.3, -1.2, 2.0), DVec3::new(0.4, -0.2, 1.1)),
            (DVec3::new(5.0, 0.1, -0.3), DVec3::new(1e-8, -2e-8, 3e-9)),
            (DVec3::new(-0.01, 0.02, 0.0), DVec3::new(0.0, 3.0, 0.0)),
        ] {
            let t = exp(u, w);
            let (u2, w2) = log(&t);
            assert!((u - u2).length() < 1e-9, "{u} {u2}");
            assert!((w - w2).length() < 1e-9, "{w} {w2}");
            assert!(close(&exp(u2, w2), &t, 1e-12));
            assert!((rotation_angle(&t) - w.length()).abs() < 1e-9);
        }
        // hat is the cross product.
        let (a, b) = (DVec3::new(1.0, -2.0, 0.5), DVec3::new(0.3, 0.7, -1.0));
        assert!((hat(a) * b - a.cross(b)).length() < 1e-15);
    }
}
