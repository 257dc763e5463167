//! Golden observation images for a fixed layout, compared exactly.
//! `BGE_BLESS=1 cargo test --release golden` rewrites them (look at them before committing).

use crate::{env_for, repo};

fn decode(path: &std::path::Path) -> Option<(usize, usize, Vec<u8>)> {
    crate::load_png(path).ok()
}

fn encode(w: u32, h: u32, channels: usize, data: &[u8]) -> Vec<u8> {
    let rgb: Vec<u8> = if channels == 1 { data.iter().flat_map(|&g| [g; 3]).collect() } else { data.to_vec() };
    bge::observe::png_rgb(w as usize, h as usize, &rgb).unwrap()
}

fn check(name: &str, w: u32, h: u32, channels: usize, data: &[u8]) {
    let path = repo(&format!("tests/golden/{name}.png"));
    let png = encode(w, h, channels, data);
    if std::env::var_os("BGE_BLESS").is_some() {
        std::fs::write(&path, &png).unwrap();
        return;
    }
    let want = decode(&path).unwrap_or_else(|| panic!("{} is missing: BGE_BLESS=1 writes it", path.display()));
    let tmp = crate::scratch(&format!("golden-{name}")).join(format!("{name}.png"));
    std::fs::write(&tmp, &png).unwrap();
    let got = decode(&tmp).unwrap();
    let diff = want.2.iter().zip(&got.2).filter(|(a, b)| a != b).count();
    assert!(
        want.0 == got.0 && want.1 == got.1 && want.2.len() == got.2.len() && diff == 0,
        "{name}: {diff} bytes differ from {}; the new image is {}. If the change is meant, BGE_BLESS=1 rewrites the goldens.",
        path.display(),
        tmp.display()
    );
}

/// The newest frame of the stack, interleaved.
fn newest(env: &bge::env::Env) -> Vec<u8> {
    let c = env.config().frame_channels();
    let obs = env.observation();
    let n = 84 * 84;
    let base = obs.len() - c * n;
    if c == 1 { obs[base..].to_vec() } else { (0..n).flat_map(|i| [obs[base + i], obs[base + n + i], obs[base + 2 * n + i]]).collect() }
}

#[test]
fn golden_observations() {
    for (name, sets) in [
        ("agent_gray", vec!["transpose=true", "grayscale=true"]),
        ("agent_rgb", vec!["transpose=true", "grayscale=false"]),
        ("fixed_gray", vec!["transpose=false", "grayscale=true"]),
        ("fixed_rgb", vec!["transpose=false", "grayscale=false"]),
    ] {
        let mut env = env_for("tests/levels/golden.ron", &sets);
        env.reset(Some(0)).unwrap();
        let c = env.config().frame_channels();
        check(name, 84, 84, c, &newest(&env));
        // The stack at reset holds copies of the same frame.
        let obs = env.observation();
        let n = c * 84 * 84;
        assert!(obs.chunks_exact(n).all(|f| f == &obs[..n]), "{name}: reset stack holds copies");
    }
    let mut env = env_for("tests/levels/golden.ron", &[]);
    env.reset(Some(0)).unwrap();
    let full = env.render().unwrap();
    assert_eq!(full.len(), 800 * 800 * 3);
    check("full", 800, 800, 3, &full);
}

#[test]
fn observation_pixels_have_the_spec_colours() {
    // In the fixed RGB view, the pixel under the goal's centre is goal green and the one
    // under the target's centre is target yellow; outside the world in the agent view is black.
    let mut env = env_for("tests/levels/golden.ron", &["transpose=false", "grayscale=false"]);
    env.reset(Some(0)).unwrap();
    let img = newest(&env);
    let px = |x: f32, y: f32| {
        let c = (x / 800.0 * 84.0) as usize;
        let r = ((800.0 - y) / 800.0 * 84.0) as usize;
        let i = (r * 84 + c) * 3;
        [img[i], img[i + 1], img[i + 2]]
    };
    assert_eq!(px(420.0, 470.0), [0, 200, 0]);
    assert_eq!(px(600.0, 600.0), [255, 255, 0]);
    assert_eq!(px(100.0, 700.0), [255, 255, 255]);
    assert_eq!(px(250.0, 250.0), [0, 0, 255]);
    let mut env = env_for("tests/levels/back_out.ron", &["grayscale=false"]);
    env.reset(Some(0)).unwrap();
    let img = newest(&env);
    // Gripper at x = 100 facing +x: the image's left is world y > 400 … its bottom is x < 100 − 400.
    let i = (83 * 84 + 42) * 3;
    assert_eq!(&img[i..i + 3], &[0, 0, 0], "behind the gripper, 400 px back, is outside the world");
    let i = (42 * 84 + 42) * 3;
    assert_eq!(&img[i..i + 3], &[255, 255, 255], "the mouth's centre is open table");
}
