//! The rasteriser: a [`Scene`] drawn without anti-aliasing onto a [`Canvas`]: tiny-skia's
//! pixmap, or the observation's span filler ([`super::spans`]), which fills the same pixels.
//!
//! tiny-skia fills exactly the pixels whose centres lie inside a shape, so drawing
//! straight into an 84 × 84 pixmap samples the 800 × 800 frame at
//! `((c + ½)·800/84, (r + ½)·800/84)`, as SPEC §4 asks, without drawing the big frame.

use crate::WORLD_SIZE;
use crate::sim::{GRIPPER_PARTS, Palette};
use serde::{Deserialize, Serialize};
use tiny_skia::{FillRule, Paint, PathBuilder, Pixmap, Rect, Transform};

/// A rectangle of the scene: pose (x, y, angle) and half extents.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SceneBox {
    /// Centre x, y and rotation (radians).
    pub pose: [f32; 3],
    /// Half width and half height.
    pub half: [f32; 2],
}

/// Everything the renderer draws.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Scene {
    /// Gripper mouth centre and heading.
    pub gripper: [f32; 3],
    /// The goal object.
    pub goal: SceneBox,
    /// Target centre.
    pub target: [f32; 2],
    /// Target radius.
    pub target_radius: f32,
    /// Clutter, by index.
    pub clutter: Vec<SceneBox>,
    /// Colours.
    pub palette: Palette,
}

/// Which 800 × 800 square of world a frame shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum View {
    /// The world frame [0, 800]².
    Fixed,
    /// Centred on the gripper, its heading pointing up the image.
    Agent {
        /// Gripper x.
        x: f32,
        /// Gripper y.
        y: f32,
        /// Gripper heading.
        heading: f32,
    },
}

impl View {
    /// The agent-centric view of a gripper pose.
    pub fn agent(gripper: [f32; 3]) -> View {
        View::Agent { x: gripper[0], y: gripper[1], heading: gripper[2] }
    }

    /// World → pixel transform for a square pixmap of side `size`.
    pub fn transform(self, size: f32) -> Affine {
        let k = size / WORLD_SIZE;
        match self {
            View::Fixed => Affine { a: k, b: 0.0, c: 0.0, d: 0.0, e: -k, f: WORLD_SIZE * k },
            View::Agent { x, y, heading } => {
                let phi = std::f32::consts::FRAC_PI_2 - heading;
                let (s, co) = phi.sin_cos();
                let half = WORLD_SIZE / 2.0;
                Affine {
                    a: k * co,
                    b: -k * s,
                    c: k * (half - (co * x - s * y)),
                    d: -k * s,
                    e: -k * co,
                    f: k * (half + (s * x + co * y)),
                }
            }
        }
    }
}

/// A 2-D affine map `x' = a x + b y + c`, `y' = d x + e y + f`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine {
    /// Row 1.
    pub a: f32,
    /// Row 1.
    pub b: f32,
    /// Row 1.
    pub c: f32,
    /// Row 2.
    pub d: f32,
    /// Row 2.
    pub e: f32,
    /// Row 2.
    pub f: f32,
}

impl Affine {
    /// A body's local → world map.
    pub fn pose(p: [f32; 3]) -> Affine {
        let (s, c) = p[2].sin_cos();
        Affine { a: c, b: -s, c: p[0], d: s, e: c, f: p[1] }
    }
    /// `self ∘ other`: `other` first.
    pub fn then_after(self, o: Affine) -> Affine {
        Affine {
            a: self.a * o.a + self.b * o.d,
            b: self.a * o.b + self.b * o.e,
            c: self.a * o.c + self.b * o.f + self.c,
            d: self.d * o.a + self.e * o.d,
            e: self.d * o.b + self.e * o.e,
            f: self.d * o.c + self.e * o.f + self.f,
        }
    }
    /// Applies the map to a point.
    pub fn apply(self, x: f32, y: f32) -> (f32, f32) {
        (self.a * x + self.b * y + self.c, self.d * x + self.e * y + self.f)
    }
    pub(crate) fn skia(self) -> Transform {
        Transform::from_row(self.a, self.d, self.b, self.e, self.c, self.f)
    }
}

/// What a scene is drawn onto: a square of `side` px that takes solid, unblended fills of
/// rectangles and discs under an affine map. tiny-skia's [`Pixmap`] is one (the full frame,
/// pictures); [`super::spans::SpanCanvas`] is the observation's (the same pixels, planar).
pub trait Canvas {
    /// Side of the square, px.
    fn side(&self) -> f32;
    /// Every pixel set to `rgb`.
    fn clear(&mut self, rgb: [u8; 3]);
    /// The rectangle `[x0, x1] × [y0, y1]` mapped by `t`, filled with `rgb`.
    fn rect(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, t: Affine, rgb: [u8; 3]);
    /// The disc of radius `r` at `(cx, cy)` mapped by `t`, filled with `rgb`.
    fn disc(&mut self, cx: f32, cy: f32, r: f32, t: Affine, rgb: [u8; 3]);
}

fn paint(rgb: [u8; 3]) -> Paint<'static> {
    let mut p = Paint { anti_alias: false, ..Paint::default() };
    p.set_color_rgba8(rgb[0], rgb[1], rgb[2], 255);
    p
}

impl Canvas for Pixmap {
    fn side(&self) -> f32 {
        self.width() as f32
    }
    fn clear(&mut self, [r, g, b]: [u8; 3]) {
        self.fill(tiny_skia::Color::from_rgba8(r, g, b, 255));
    }
    fn rect(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, t: Affine, rgb: [u8; 3]) {
        let Some(rect) = Rect::from_ltrb(x0, y0, x1, y1) else { return };
        let path = PathBuilder::from_rect(rect);
        self.fill_path(&path, &paint(rgb), FillRule::Winding, t.skia(), None);
    }
    fn disc(&mut self, cx: f32, cy: f32, r: f32, t: Affine, rgb: [u8; 3]) {
        if let Some(circle) = PathBuilder::from_circle(cx, cy, r) {
            self.fill_path(&circle, &paint(rgb), FillRule::Winding, t.skia(), None);
        }
    }
}

fn fill_box(c: &mut impl Canvas, b: &SceneBox, view: Affine, rgb: [u8; 3]) {
    let t = view.then_after(Affine::pose(b.pose));
    c.rect(-b.half[0], -b.half[1], b.half[0], b.half[1], t, rgb);
}

/// Draws `scene` onto `c` (any square size) in SPEC §4's order: out-of-world,
/// background, target, clutter, goal, gripper, border line.
pub fn render_rgb(c: &mut impl Canvas, scene: &Scene, view: View) {
    render_with(c, scene, view, &scene.palette);
}

/// [`render_rgb`] in the colours of `pal` instead of the scene's own.
pub fn render_with(c: &mut impl Canvas, scene: &Scene, view: View, pal: &Palette) {
    let v = view.transform(c.side());
    c.clear(pal.out_of_world);
    c.rect(0.0, 0.0, WORLD_SIZE, WORLD_SIZE, v, pal.background);
    c.disc(scene.target[0], scene.target[1], scene.target_radius, v, pal.target);
    for b in &scene.clutter {
        fill_box(c, b, v, pal.clutter);
    }
    fill_box(c, &scene.goal, v, pal.goal);
    let gt = v.then_after(Affine::pose(scene.gripper));
    for &(x, y, hx, hy) in &GRIPPER_PARTS {
        c.rect(x - hx, y - hy, x + hx, y + hy, gt, pal.gripper);
    }
    let (w, s) = (WORLD_SIZE, 4.0);
    c.rect(0.0, 0.0, w, s, v, pal.border);
    c.rect(0.0, w - s, w, w, v, pal.border);
    c.rect(0.0, 0.0, s, w, v, pal.border);
    c.rect(w - s, 0.0, w, w, v, pal.border);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agent_view_puts_the_gripper_in_the_middle_heading_up() {
        let t = View::agent([200.0, 300.0, 0.3]).transform(800.0);
        let (x, y) = t.apply(200.0, 300.0);
        assert!((x - 400.0).abs() < 1e-3 && (y - 400.0).abs() < 1e-3);
        // 100 px along the heading is 100 px up the image.
        let (x, y) = t.apply(200.0 + 100.0 * 0.3f32.cos(), 300.0 + 100.0 * 0.3f32.sin());
        assert!((x - 400.0).abs() < 1e-3 && (y - 300.0).abs() < 1e-3, "{x} {y}");
    }

    #[test]
    fn fixed_view_flips_y() {
        let t = View::Fixed.transform(84.0);
        let (x, y) = t.apply(0.0, 800.0);
        assert_eq!((x, y), (0.0, 0.0));
    }
}
