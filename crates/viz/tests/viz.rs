use p2net_kitti::LabelConfig;
use p2net_viz::*;

#[test]
fn bev_maps_forward_up_and_left_left() {
    let view = BevView {
        center: [0.0, 0.0],
        half_extent_m: 10.0,
        pixels: 100,
    };
    // The centre is in the middle; 5 m forward is 25 px up; 5 m left is 25 px left.
    assert_eq!(view.pixel([0.0, 0.0, 0.0]), Some((50, 50)));
    assert_eq!(view.pixel([5.0, 0.0, 0.0]), Some((50, 25)));
    assert_eq!(view.pixel([0.0, 5.0, 0.0]), Some((25, 50)));
    assert_eq!(view.pixel([10.5, 0.0, 0.0]), None);
    assert_eq!(view.pixel([0.0, -10.0, 0.0]), None);
}

#[test]
fn panel_draws_higher_points_on_top() {
    let view = BevView {
        center: [0.0, 0.0],
        half_extent_m: 10.0,
        pixels: 100,
    };
    let xyz = [[5.0, 5.0, 3.0], [5.0, 5.0, 0.0]];
    let img = render_panel(&xyz, &[[1, 2, 3], [9, 9, 9]], &view, "t");
    let title_h = img.height() - 100;
    assert_eq!(img.get_pixel(25, 25 + title_h).0, [1, 2, 3]);
    assert_eq!(img.get_pixel(80, 80 + title_h).0, BACKGROUND);
}

#[test]
fn class_colours_are_rgb_and_ignored_is_grey() {
    let c = LabelConfig::semantic_kitti();
    // car (raw 10) and moving-car (raw 252) share the car colour, RGB.
    let colors = class_colors(&c, &[10, 252 | (5 << 16), 0, 52, 300]);
    assert_eq!(colors[0], [100, 150, 245]);
    assert_eq!(colors[1], [100, 150, 245]);
    assert_eq!(&colors[2..], &[NEUTRAL; 3]);
}

#[test]
fn ply_has_the_documented_layout() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.ply");
    let xyz = [[1.0f32, 2.0, 3.0], [-4.0, 5.5, 0.25]];
    write_ply(
        &path,
        &xyz,
        &[[10, 20, 30], [40, 50, 60]],
        &[
            PlyProperty::F32("intensity", &[0.5, 0.75]),
            PlyProperty::U32("label", &[10, 252]),
        ],
    )
    .unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let end = b"end_header\n";
    let pos = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
    let header = String::from_utf8_lossy(&bytes[..pos]);
    assert!(header.starts_with("ply\nformat binary_little_endian 1.0\n"));
    assert!(header.contains("element vertex 2\n") && header.contains("property uint label\n"));
    let body = &bytes[pos..];
    let stride = 12 + 3 + 4 + 4;
    assert_eq!(body.len(), 2 * stride);
    let f = |o: usize| f32::from_le_bytes(body[o..o + 4].try_into().unwrap());
    assert_eq!([f(stride), f(stride + 4), f(stride + 8)], xyz[1]);
    assert_eq!(&body[stride + 12..stride + 15], &[40, 50, 60]);
    assert_eq!(f(stride + 15), 0.75);
    assert_eq!(
        u32::from_le_bytes(body[stride + 19..stride + 23].try_into().unwrap()),
        252
    );
    let e = write_ply(&path, &xyz, &[[0, 0, 0]], &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("1 values for 2 points"), "{e}");
}

#[test]
fn figure_has_a_panel_per_input_and_marks_changes() {
    let c = LabelConfig::semantic_kitti();
    let xyz: Vec<[f32; 3]> = (0..50).map(|i| [i as f32 * 0.5, 0.0, 0.0]).collect();
    let gt = vec![10u32; 50];
    let pred: Vec<u32> = (0..50).map(|i| if i < 25 { 10 } else { 40 }).collect();
    let refined = vec![10u32; 50];
    let view = BevView {
        center: [10.0, 0.0],
        half_extent_m: 20.0,
        pixels: 120,
    };
    let fig = FrameFigure {
        config: &c,
        view,
        xyz: &xyz,
        ground_truth: Some(&gt),
        prediction: Some(&pred),
        refined: Some(&refined),
        previous: vec![],
        refined_name: "p2net".into(),
    }
    .render();
    // 3 class panels on the first row, 3 maps on the second.
    assert!(
        fig.width() >= 3 * 120 && fig.height() >= 2 * 120,
        "{}x{}",
        fig.width(),
        fig.height()
    );
    let has = |rgb: [u8; 3]| fig.pixels().any(|p| p.0 == rgb);
    assert!(has(CHANGED) && has(WRONG) && has(CORRECT) && has([100, 150, 245]));
}
