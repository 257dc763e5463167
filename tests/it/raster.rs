//! The rasteriser against the rule itself (SPEC §4.3): a deliberately naive reference that
//! tests every pixel's sample point against every shape, topmost first, in f64.

use bge::observe::{Frame, Layout, Scene, SceneBox, Shape, View, render_with, shapes};
use bge::sim::Palette;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Whether `shape` contains the point (x, y) of the frame: SPEC §4.3's test, written out.
fn contains(shape: &Shape, x: f64, y: f64) -> bool {
    match *shape {
        Shape::All => true,
        Shape::Rect(r) => {
            let (dx, dy) = (x - r.p[0], y - r.p[1]);
            let u = dx * r.a[0] + dy * r.a[1];
            let v = dx * r.b[0] + dy * r.b[1];
            u.abs() <= r.h[0] && v.abs() <= r.h[1]
        }
        Shape::Disc { p, r2 } => {
            let (dx, dy) = (x - p[0], y - p[1]);
            dx * dx + dy * dy <= r2
        }
    }
}

/// The frame by the rule: for every pixel, the colour of the topmost shape holding its
/// sample point (RGB per pixel; `None` where no shape does).
fn reference(scene: &Scene, view: View, side: usize, pal: &Palette) -> Vec<Option<[u8; 3]>> {
    let mut all = Vec::new();
    shapes(scene, view, side, pal, |s, c| all.push((s, c)));
    let mut out = Vec::with_capacity(side * side);
    for r in 0..side {
        for c in 0..side {
            let (x, y) = (c as f64 + 0.5, r as f64 + 0.5);
            out.push(all.iter().rev().find(|(s, _)| contains(s, x, y)).map(|(_, rgb)| *rgb));
        }
    }
    out
}

/// The fast rasteriser's frame, read back per pixel (the first component only for one plane).
fn fast(scene: &Scene, view: View, side: usize, pal: &Palette, layout: Layout) -> Vec<[u8; 3]> {
    let mut data = vec![0x5a; Frame::len(side, layout)];
    render_with(&mut Frame { data: &mut data, side, layout }, scene, view, pal);
    let n = side * side;
    (0..n)
        .map(|i| match layout {
            Layout::Rgb => [data[3 * i], data[3 * i + 1], data[3 * i + 2]],
            Layout::Planar(1) => [data[i], 0, 0],
            Layout::Planar(_) => [data[i], data[n + i], data[2 * n + i]],
        })
        .collect()
}

fn check(case: usize, scene: &Scene, view: View, side: usize, pal: &Palette, layout: Layout) {
    let want = reference(scene, view, side, pal);
    let got = fast(scene, view, side, pal, layout);
    let mut bad = 0;
    let mut first = None;
    for (i, (w, g)) in want.iter().zip(&got).enumerate() {
        // The frame's first shape covers everything: every pixel has a colour.
        let w = w.expect("the out-of-world shape covers every pixel");
        let w = if layout == Layout::Planar(1) { [w[0], 0, 0] } else { w };
        if w != *g {
            bad += 1;
            first.get_or_insert((i / side, i % side, w, *g));
        }
    }
    assert!(bad == 0, "case {case}: side {side}, {view:?}, {layout:?}: {bad} pixels differ, first (row, col, want, got) {first:?} in {scene:?}");
}

/// A coordinate: mostly in and around the world, sometimes far, huge, or not finite.
fn coord(rng: &mut ChaCha8Rng) -> f32 {
    match rng.random_range(0..40) {
        0 => [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, -f32::MAX][rng.random_range(0..5)],
        1 => rng.random_range(-1e30..1e30),
        2 => rng.random_range(-1e7..1e7),
        3 => rng.random_range(-3000.0..3000.0),
        // On the sample lattice of a 800, 400 or 200 px fixed frame: edges land on sample points.
        4..=9 => rng.random_range(0..800) as f32 + [0.5, 0.0, 1.0, 0.25][rng.random_range(0..4)],
        _ => rng.random_range(-150.0..950.0),
    }
}

fn half(rng: &mut ChaCha8Rng) -> f32 {
    match rng.random_range(0..40) {
        0 => [f32::NAN, f32::INFINITY, 0.0, -5.0, f32::MAX, -0.0][rng.random_range(0..6)],
        1 => rng.random_range(0.0..1e30),
        2 => rng.random_range(400.0..5000.0),
        3 => rng.random_range(0.0..1.0),
        4..=9 => rng.random_range(0..60) as f32 + [0.0, 0.5][rng.random_range(0..2)],
        _ => rng.random_range(7.5..40.0),
    }
}

fn angle(rng: &mut ChaCha8Rng) -> f32 {
    match rng.random_range(0..10) {
        0 => 0.0,
        1 => std::f32::consts::FRAC_PI_2 * rng.random_range(-8..8) as f32,
        2 => std::f32::consts::FRAC_PI_4 * rng.random_range(-8..8) as f32,
        3 => [f32::NAN, 1e10, -1e30, f32::INFINITY][rng.random_range(0..4)],
        _ => rng.random_range(-7.0..7.0),
    }
}

fn scene_box(rng: &mut ChaCha8Rng) -> SceneBox {
    SceneBox { pose: [coord(rng), coord(rng), angle(rng)], half: [half(rng), half(rng)] }
}

fn random_scene(rng: &mut ChaCha8Rng) -> Scene {
    let mut palette = Palette::default();
    if rng.random_bool(0.3) {
        let mut c = [[0u8; 3]; 7];
        c.iter_mut().for_each(|c| *c = [rng.random(), rng.random(), rng.random()]);
        let [background, target, goal, clutter, gripper, border, out_of_world] = c;
        palette = Palette { background, target, goal, clutter, gripper, border, out_of_world };
    }
    let clutter = (0..rng.random_range(0..12)).map(|_| scene_box(rng)).collect();
    let goal = if rng.random_bool(0.9) { SceneBox { half: [20.0; 2], ..scene_box(rng) } } else { scene_box(rng) };
    Scene {
        gripper: [coord(rng), coord(rng), angle(rng)],
        goal,
        target: [coord(rng), coord(rng)],
        target_radius: match rng.random_range(0..10) {
            0 => half(rng),
            1 => rng.random_range(0..400) as f32,
            _ => 30.0,
        },
        clutter,
        palette,
    }
}

#[test]
fn the_span_filler_paints_exactly_what_the_rule_paints() {
    let mut rng = ChaCha8Rng::seed_from_u64(35);
    let cases = 100_000;
    for case in 0..cases {
        let scene = random_scene(&mut rng);
        let side = match rng.random_range(0..1000) {
            0 => [800, 400, 200][rng.random_range(0..3)],
            1..=200 => 84,
            201..=260 => [168, 100, 127][rng.random_range(0..3)],
            _ => rng.random_range(1..=48),
        };
        let view = if rng.random_bool(0.5) {
            View::Fixed
        } else if rng.random_bool(0.8) {
            View::agent(scene.gripper)
        } else {
            View::agent([coord(&mut rng), coord(&mut rng), angle(&mut rng)])
        };
        let layout = [Layout::Rgb, Layout::Planar(1), Layout::Planar(3)][case % 3];
        let pal = if layout == Layout::Planar(1) { scene.palette.map(|c| [bge::observe::gray(c); 3]) } else { scene.palette };
        check(case, &scene, view, side, &pal, layout);
    }
}

/// A scene of the default palette with one clutter box, the target elsewhere.
fn one_box(b: SceneBox, target: [f32; 2], radius: f32) -> Scene {
    Scene {
        gripper: [-500.0, -500.0, 0.0],
        goal: SceneBox { pose: [-900.0, -900.0, 0.0], half: [20.0; 2] },
        target,
        target_radius: radius,
        clutter: vec![b],
        palette: Palette::default(),
    }
}

/// Columns of row `r` in colour `rgb` (RGB frame of side `side`).
fn run_of(frame: &[u8], side: usize, r: usize, rgb: [u8; 3]) -> Vec<usize> {
    (0..side).filter(|&c| frame[3 * (r * side + c)..3 * (r * side + c) + 3] == rgb).collect()
}

#[test]
fn a_sample_point_on_an_edge_is_inside_the_shape() {
    // Fixed view at 800 px: pixel coordinates are world x and 800 − world y, so a box
    // centred on a sample point with an integer half extent has its edges on sample points.
    let pal = Palette::default();
    let scene = one_box(SceneBox { pose: [100.5, 699.5, 0.0], half: [10.0, 3.0] }, [400.5, 400.5], 30.0);
    let frame = bge::observe::rgb_frame(&scene, View::Fixed, 800);
    // Row 100 holds the box's centre (800 − 699.5 = 100.5): columns 90..=110, both edges in.
    assert_eq!(run_of(&frame, 800, 100, pal.clutter), (90..=110).collect::<Vec<_>>());
    // Rows 97 and 103 lie exactly on its top and bottom edges; 96 and 104 are outside.
    assert_eq!(run_of(&frame, 800, 97, pal.clutter).len(), 21);
    assert_eq!(run_of(&frame, 800, 103, pal.clutter).len(), 21);
    assert!(run_of(&frame, 800, 96, pal.clutter).is_empty() && run_of(&frame, 800, 104, pal.clutter).is_empty());
    // The disc: centre on sample (400, 399), radius 30: the points 30 px left and right are in.
    assert_eq!(run_of(&frame, 800, 399, pal.target), (370..=430).collect::<Vec<_>>());
    // 30 px up and down: the single sample points on the circle.
    assert_eq!(run_of(&frame, 800, 369, pal.target), vec![400]);
    assert_eq!(run_of(&frame, 800, 429, pal.target), vec![400]);
    assert!(run_of(&frame, 800, 368, pal.target).is_empty());
    // A box of zero width is the segment itself: exactly the samples on it.
    let scene = one_box(SceneBox { pose: [200.5, 599.5, 0.0], half: [0.0, 2.0] }, [-400.0, -400.0], 30.0);
    let frame = bge::observe::rgb_frame(&scene, View::Fixed, 800);
    for r in 198..=202 {
        assert_eq!(run_of(&frame, 800, r, pal.clutter), vec![200], "row {r}");
    }
}

#[test]
fn every_frame_size_draws_the_same_scene() {
    // The 84 × 84 observation is the rule at side 84, the full frame at 800: a scene drawn at
    // 84 equals the 800 frame sampled at the 84 grid wherever the 800 frame is flat around
    // the sample (pixels near an edge may fall either side between the two grids).
    let mut env = crate::env_for("levels/exp3.ron", &[]);
    env.reset(Some(3)).unwrap();
    let scene = env.scene().unwrap();
    let big = bge::observe::rgb_frame(&scene, View::Fixed, 800);
    let small = bge::observe::rgb_frame(&scene, View::Fixed, 84);
    let px = |x: usize, y: usize| &big[3 * (y * 800 + x)..3 * (y * 800 + x) + 3];
    let mut compared = 0;
    for r in 0..84 {
        for c in 0..84 {
            let (x, y) = (((c as f64 + 0.5) * 800.0 / 84.0) as usize, ((r as f64 + 0.5) * 800.0 / 84.0) as usize);
            let around = [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1), (x, y)];
            if around.iter().all(|&(a, b)| px(a, b) == px(x, y)) {
                compared += 1;
                assert_eq!(&small[3 * (r * 84 + c)..3 * (r * 84 + c) + 3], px(x, y), "pixel ({r}, {c})");
            }
        }
    }
    assert!(compared > 6000, "{compared}");
}
