//! The RangeNet++ kNN on small hand-made range images, each case worked out
//! by hand. Points are put at the centre of a chosen pixel at a chosen
//! range. With a 3 x 3 window and sigma 1 the inverse-Gaussian weights are
//! 1 - g: centre 0.79582, edges 0.87616, corners 0.92489
//! (g = e^(-d2/2) / (1 + 4 e^-0.5 + 4 e^-1)).

use glam::{DMat4, DVec3};
use p2net_kitti::Scores;
use p2net_temporal::{RangeProjection, RangenetKnn, RangenetKnnStream, rangenet_knn};

const Q: usize = 6;

/// A small image: 4 rows over +2 .. -2 degrees, 8 columns.
const SMALL: RangeProjection = RangeProjection {
    height: 4,
    width: 8,
    fov_up: 2.0,
    fov_down: -2.0,
};

fn params(k: usize, cutoff: f32) -> RangenetKnn {
    RangenetKnn {
        k,
        search: 3,
        sigma: 1.0,
        cutoff,
        projection: SMALL,
    }
}

/// The point at the centre of pixel (row, col), `range` metres away.
fn point_at(proj: &RangeProjection, row: usize, col: usize, range: f64) -> [f32; 3] {
    let (up, down) = (
        (proj.fov_up as f64).to_radians(),
        (proj.fov_down as f64).to_radians(),
    );
    let pitch = (1.0 - (row as f64 + 0.5) / proj.height as f64) * (up - down) + down;
    let yaw = ((col as f64 + 0.5) / proj.width as f64 * 2.0 - 1.0) * std::f64::consts::PI;
    let (x, y, z) = (
        range * pitch.cos() * (-yaw).cos(),
        range * pitch.cos() * (-yaw).sin(),
        range * pitch.sin(),
    );
    [x as f32, y as f32, z as f32]
}

/// Scores whose argmax is `label` for each point.
fn one_hot(labels: &[usize]) -> Scores {
    let mut data = vec![0.0f32; labels.len() * Q];
    for (i, &l) in labels.iter().enumerate() {
        data[i * Q + l] = 1.0;
    }
    Scores::new(labels.len(), Q, data)
}

/// (row, col, range, label) per point.
fn frame(points: &[(usize, usize, f64, usize)]) -> (Vec<[f32; 3]>, Scores) {
    let xyz = points
        .iter()
        .map(|&(r, c, range, _)| point_at(&SMALL, r, c, range))
        .collect();
    let labels: Vec<usize> = points.iter().map(|p| p.3).collect();
    (xyz, one_hot(&labels))
}

#[test]
fn projection_of_the_hdl64_puts_points_where_the_reference_does() {
    let p = RangeProjection::HDL64;
    // Straight ahead on the horizon: column W/2, row floor(64 * 3/28) = 6.
    let (r, px) = p.project(&[10.0, 0.0, 0.0]);
    assert_eq!(r, 10.0);
    assert_eq!((px / 2048, px % 2048), (6, 1024));
    // To the left (y > 0) the yaw is negative: smaller columns.
    let (_, px) = p.project(&[0.0, 10.0, 0.0]);
    assert_eq!((px / 2048, px % 2048), (6, 512));
    // Far below the field of view: clamped onto the last row.
    let (_, px) = p.project(&[1.0, 0.0, -10.0]);
    assert_eq!(px / 2048, 63);
    // Above it: the first row.
    let (_, px) = p.project(&[10.0, 0.0, 5.0]);
    assert_eq!(px / 2048, 0);
    // The helper used below lands every point in its pixel.
    for (row, col) in [(0, 0), (1, 3), (3, 7)] {
        let (r, px) = SMALL.project(&point_at(&SMALL, row, col, 7.0));
        assert!((r - 7.0).abs() < 1e-5);
        assert_eq!(px, row * 8 + col);
    }
}

#[test]
fn window_neighbours_outvote_the_point_and_ties_go_to_the_lower_class() {
    // P at (1,1), 10 m, class 2; (0,1) at 10.2 m and (1,0) at 10.1 m, class 3
    // (edges: weighted distances 0.175 and 0.0876); (2,2) at 15 m, class 2
    // (corner: 4.62). k = 3 takes P (0), 0.0876, 0.175: class 3 wins 2 to 1.
    let pts = [
        (1, 1, 10.0, 2),
        (0, 1, 10.2, 3),
        (1, 0, 10.1, 3),
        (2, 2, 15.0, 2),
    ];
    let (xyz, scores) = frame(&pts);
    let out = rangenet_knn(&xyz, &scores, &params(3, 1.0)).unwrap();
    assert_eq!(out[0], 3);
    // (2,2) sees only P at 4.62 > cut-off and empty pixels: its own class.
    assert_eq!(out[3], 2);
    // Cut-off 0.1 m leaves (0,1) out: 2 and 3 have one vote each, and the
    // tie goes to the lower class.
    let out = rangenet_knn(&xyz, &scores, &params(3, 0.1)).unwrap();
    assert_eq!(out[0], 2);
    // Without a cut-off (<= 0) the 4.62 m neighbour votes too: with k = 4,
    // class 2 gets P and (2,2), class 3 two votes: a tie, so 2.
    let out = rangenet_knn(&xyz, &scores, &params(4, 0.0)).unwrap();
    assert_eq!(out[0], 2);
    // With k = 1 every point keeps its own class.
    let out = rangenet_knn(&xyz, &scores, &params(1, 1.0)).unwrap();
    assert_eq!(out, vec![2, 3, 3, 2]);
}

#[test]
fn the_closest_point_holds_the_pixel() {
    // Two points in pixel (1,1): 10 m class 4 and 20 m class 5. The pixel
    // holds the 10 m one, so the 20 m point's centre (its own range, the
    // pixel's class 4) is its only vote within the cut-off.
    let (xyz, scores) = frame(&[(1, 1, 20.0, 5), (1, 1, 10.0, 4)]);
    let out = rangenet_knn(&xyz, &scores, &params(3, 1.0)).unwrap();
    assert_eq!(out, vec![4, 4]);
}

#[test]
fn class_zero_never_wins_and_no_vote_gives_class_one() {
    // A lone point of class 0: its vote is dropped with class 0, nothing
    // else is within the cut-off, and the reference's argmax over the
    // empty vote gives class 1.
    let (xyz, scores) = frame(&[(1, 4, 8.0, 0)]);
    assert_eq!(
        rangenet_knn(&xyz, &scores, &params(5, 1.0)).unwrap(),
        vec![1]
    );
    // Two class-0 neighbours and one of class 5: 5 wins with one vote.
    let (xyz, scores) = frame(&[(1, 4, 8.0, 0), (1, 5, 8.1, 0), (2, 4, 8.2, 5)]);
    assert_eq!(rangenet_knn(&xyz, &scores, &params(3, 1.0)).unwrap()[0], 5);
}

#[test]
fn outside_the_image_counts_as_range_zero_and_class_zero() {
    // A point of class 0 at (0,0), 0.4 m; its one real neighbour, (1,1) at
    // 0.9 m, class 5, is 0.5 * 0.92489 = 0.462 away. The zero padding above
    // and left is 0.4 * 0.87616 = 0.350 away: with k = 2 it takes the second
    // slot, votes class 0, and the point gets class 1. (Padding read as
    // empty would let class 5 win.)
    let (xyz, scores) = frame(&[(0, 0, 0.4, 0), (1, 1, 0.9, 5)]);
    let out = rangenet_knn(&xyz, &scores, &params(2, 1.0)).unwrap();
    assert_eq!(out[0], 1);
    // The image does not wrap around in yaw: at (1,7) a point of class 0
    // with a class-5 neighbour at (1,0) (adjacent only across the wrap)
    // gets no vote from it.
    let (xyz, scores) = frame(&[(1, 7, 5.0, 0), (1, 0, 5.0, 5)]);
    let out = rangenet_knn(&xyz, &scores, &params(3, 1.0)).unwrap();
    assert_eq!(out[0], 1);
}

#[test]
fn bad_parameters_are_refused() {
    let (xyz, scores) = frame(&[(1, 1, 5.0, 2)]);
    let mut p = params(3, 1.0);
    p.search = 4;
    let e = rangenet_knn(&xyz, &scores, &p).unwrap_err().to_string();
    assert!(e.contains("odd"), "{e}");
    let e = rangenet_knn(&xyz, &scores, &params(10, 1.0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("1..=9"), "{e}");
    let mut p = params(3, 1.0);
    p.sigma = 0.0;
    assert!(rangenet_knn(&xyz, &scores, &p).is_err());
    p = params(3, 1.0);
    p.projection.fov_down = 5.0;
    let e = rangenet_knn(&xyz, &scores, &p).unwrap_err().to_string();
    assert!(e.contains("field of view"), "{e}");
    // The temporal vote may take up to (1 + K) S^2 neighbours.
    assert!(RangenetKnnStream::new(params(18, 1.0), 1).is_ok());
    assert!(RangenetKnnStream::new(params(19, 1.0), 1).is_err());
    assert!(RangenetKnnStream::new(params(3, 1.0), 0).is_err());
}

#[test]
fn temporal_vote_adds_the_aligned_previous_frames() {
    // Frame t-1's sensor sits 1 m behind frame t's (world_from_velo moves
    // its points +1 m in x less), so its points are given 1 m farther along
    // x. Frame t: P at (1,1), 10 m, class 2, alone. Frame t-1 saw the same
    // surface as class 3 at P's pixel and its right neighbour.
    let t_pose = DMat4::from_translation(DVec3::new(1.0, 0.0, 0.0));
    let prev_pose = DMat4::IDENTITY;
    let in_t = [point_at(&SMALL, 1, 1, 10.0), point_at(&SMALL, 1, 2, 10.05)];
    let to_prev = |p: [f32; 3]| [p[0] + 1.0, p[1], p[2]];
    let prev_xyz: Vec<[f32; 3]> = in_t.iter().map(|&p| to_prev(p)).collect();
    let prev_scores = one_hot(&[3, 3]);
    let (xyz, scores) = frame(&[(1, 1, 10.0, 2)]);
    // Cut-off 0.3 m: without the pose the old points would be ~1 m off.
    let p = params(3, 0.3);
    let mut stream = RangenetKnnStream::new(p, 2).unwrap();
    // The first frame of a sequence is the single-frame vote.
    assert_eq!(
        stream.push(prev_pose, &prev_xyz, &prev_scores).unwrap(),
        rangenet_knn(&prev_xyz, &prev_scores, &p).unwrap()
    );
    let out = stream.push(t_pose, &xyz, &scores).unwrap();
    assert_eq!(rangenet_knn(&xyz, &scores, &p).unwrap(), vec![2]);
    assert_eq!(out, vec![3], "P, and t-1's two class-3 points: 3 wins");

    // Without the poses (both identity) t-1's points are 1 m off: too far.
    let mut stream = RangenetKnnStream::new(p, 2).unwrap();
    stream
        .observe(DMat4::IDENTITY, &prev_xyz, &prev_scores)
        .unwrap();
    assert_eq!(
        stream.push(DMat4::IDENTITY, &xyz, &scores).unwrap(),
        vec![2]
    );

    // After reset the history is gone.
    let mut stream = RangenetKnnStream::new(p, 1).unwrap();
    stream.observe(prev_pose, &prev_xyz, &prev_scores).unwrap();
    stream.reset();
    assert_eq!(stream.push(t_pose, &xyz, &scores).unwrap(), vec![2]);
}
