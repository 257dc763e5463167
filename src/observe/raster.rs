//! The rasteriser (SPEC §4): a [`Scene`] drawn without anti-aliasing into a square frame
//! of any side, written here from the spec's rule.
//!
//! **The rule.** Pixel (row r, column c) of a frame of side n has its sample point at
//! (c + ½, r + ½) in the frame's pixel coordinates (the 800 × 800 reference frame scaled
//! by n / 800); it takes the colour of the topmost shape that contains that point. Every
//! shape is convex: a rectangle, given in pixel coordinates by its centre p, its unit axes
//! a and b and its half extents (hu, hv), contains the sample point s when
//! |(s − p)·a| ≤ hu and |(s − p)·b| ≤ hv; a disc of centre p and radius ρ contains s when
//! |s − p|² ≤ ρ². A point exactly on a shape's edge is inside it (the shapes are closed).
//! Everything is evaluated in f64, in the order the formulas are written: `u = dx·ax + dy·ay`
//! with `dx = (c + ½) − px`, `dy = (r + ½) − py`; `dx·dx + dy·dy ≤ ρ²`.
//!
//! **Spans.** On one row `dy` is fixed, so `u` (and `v`) is `fl(fl(dx·ax) + K)` with
//! `dx = fl((c + ½) − px)`: a composition of monotone roundings, so each of the conditions
//! `u ≥ −hu`, `u ≤ hu` holds on a half-line of columns, and a rectangle covers one interval of
//! the row. A disc's `fl(fl(dx·dx) + K)` falls, then rises, with `c` (it is monotone in
//! `|dx|`), so a disc covers one interval too. Each interval's ends are estimated by the
//! exact line (or chord) crossing, then settled by evaluating the very condition at the
//! estimate and its neighbour ([`first_true`], which gallops if an estimate is off): the
//! filler paints exactly the pixels the per-pixel rule paints, and its set-up per shape is
//! a few multiplies. Rows are filled as spans, back to front.

use crate::WORLD_SIZE;
use crate::sim::{GRIPPER_PARTS, Palette};
use serde::{Deserialize, Serialize};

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

    /// World → pixel map for a square frame of side `side`.
    pub fn map(self, side: usize) -> ViewMap {
        let k = side as f64 / WORLD_SIZE as f64;
        let half = side as f64 / 2.0;
        match self {
            // y flips: world y up, image rows down.
            View::Fixed => ViewMap { k, q: [1.0, 0.0, 0.0, -1.0], origin: [0.0, 0.0], offset: [0.0, side as f64] },
            View::Agent { x, y, heading } => {
                // Turn by π/2 − heading so the heading points up the image, then flip y.
                let (s, c) = (std::f64::consts::FRAC_PI_2 - heading as f64).sin_cos();
                ViewMap { k, q: [c, -s, -s, -c], origin: [x as f64, y as f64], offset: [half, half] }
            }
        }
    }
}

/// A view's world → pixel map: `pixel = k · Q · (world − origin) + offset`, with `Q`
/// orthogonal (a rotation and the flip of y) and `k` = side / 800.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewMap {
    /// Pixels per world unit.
    pub k: f64,
    /// `Q` row-major: `[q00, q01, q10, q11]`.
    pub q: [f64; 4],
    /// World point mapped to `offset`.
    pub origin: [f64; 2],
    /// Pixel position of `origin`.
    pub offset: [f64; 2],
}

impl ViewMap {
    /// A world point in pixel coordinates.
    pub fn point(&self, x: f64, y: f64) -> [f64; 2] {
        let (dx, dy) = (x - self.origin[0], y - self.origin[1]);
        [self.k * (self.q[0] * dx + self.q[1] * dy) + self.offset[0], self.k * (self.q[2] * dx + self.q[3] * dy) + self.offset[1]]
    }
    /// A world direction (unit) in pixel coordinates (unit: `Q` keeps lengths).
    pub fn dir(&self, x: f64, y: f64) -> [f64; 2] {
        [self.q[0] * x + self.q[1] * y, self.q[2] * x + self.q[3] * y]
    }
    /// The rectangle of world half extents `half` centred at world `centre`, its axes at
    /// world angle `angle`, in pixel coordinates.
    pub fn rect(&self, centre: [f64; 2], angle: f64, half: [f32; 2]) -> Shape {
        let (s, c) = angle.sin_cos();
        Shape::Rect(Rect { p: self.point(centre[0], centre[1]), a: self.dir(c, s), b: self.dir(-s, c), h: [self.k * half[0] as f64, self.k * half[1] as f64] })
    }
}

/// A rectangle in pixel coordinates: centre `p`, unit axes `a`, `b`, half extents `h`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Centre.
    pub p: [f64; 2],
    /// First axis (unit).
    pub a: [f64; 2],
    /// Second axis (unit).
    pub b: [f64; 2],
    /// Half extents along `a` and `b`.
    pub h: [f64; 2],
}

/// A shape in a frame's pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// The whole frame.
    All,
    /// A rectangle.
    Rect(Rect),
    /// A disc: centre and squared radius.
    Disc {
        /// Centre.
        p: [f64; 2],
        /// Radius squared, px².
        r2: f64,
    },
}

/// The scene's shapes for a frame of side `side`, back to front (SPEC §4.1's order:
/// out-of-world, background, target, clutter, goal, the gripper's three parts, the four
/// sides of the border line), each with its colour in `pal`.
pub fn shapes(scene: &Scene, view: View, side: usize, pal: &Palette, mut f: impl FnMut(Shape, [u8; 3])) {
    let m = view.map(side);
    let (w, half) = (WORLD_SIZE as f64, WORLD_SIZE / 2.0);
    let world_box = |f: &mut dyn FnMut(Shape, [u8; 3]), cx: f64, cy: f64, hx: f32, hy: f32, rgb| f(m.rect([cx, cy], 0.0, [hx, hy]), rgb);
    let scene_box = |b: &SceneBox| m.rect([b.pose[0] as f64, b.pose[1] as f64], b.pose[2] as f64, b.half);
    f(Shape::All, pal.out_of_world);
    world_box(&mut f, w / 2.0, w / 2.0, half, half, pal.background);
    let r = m.k * scene.target_radius as f64;
    f(Shape::Disc { p: m.point(scene.target[0] as f64, scene.target[1] as f64), r2: r * r }, pal.target);
    for b in &scene.clutter {
        f(scene_box(b), pal.clutter);
    }
    f(scene_box(&scene.goal), pal.goal);
    let [gx, gy, gth] = scene.gripper.map(|v| v as f64);
    let (s, c) = gth.sin_cos();
    for &(x, y, hx, hy) in &GRIPPER_PARTS {
        let (x, y) = (x as f64, y as f64);
        f(m.rect([gx + c * x - s * y, gy + s * x + c * y], gth, [hx, hy]), pal.gripper);
    }
    let s = 2.0f32; // half the border line's 4 px
    let (lo, hi) = (s as f64, w - s as f64);
    world_box(&mut f, w / 2.0, lo, half, s, pal.border);
    world_box(&mut f, w / 2.0, hi, half, s, pal.border);
    world_box(&mut f, lo, w / 2.0, s, half, pal.border);
    world_box(&mut f, hi, w / 2.0, s, half, pal.border);
}

/// How a frame's bytes hold its pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `planes` planes of side × side bytes, one per channel (1: gray, drawn in the
    /// colour's first component; 3: R, G, B).
    Planar(usize),
    /// side × side RGB triples, row-major.
    Rgb,
}

/// A square frame to draw into.
pub struct Frame<'a> {
    /// The pixels.
    pub data: &'a mut [u8],
    /// Side, px.
    pub side: usize,
    /// How `data` holds them.
    pub layout: Layout,
}

impl Frame<'_> {
    /// Bytes the frame needs.
    pub fn len(side: usize, layout: Layout) -> usize {
        side * side
            * match layout {
                Layout::Planar(p) => p,
                Layout::Rgb => 3,
            }
    }

    /// Columns `lo..=hi` of row `r` set to `rgb`.
    #[inline(always)]
    fn span(&mut self, r: usize, lo: usize, hi: usize, rgb: [u8; 3]) {
        let n = self.side;
        match self.layout {
            Layout::Planar(planes) => {
                for (k, &v) in rgb.iter().enumerate().take(planes) {
                    let row = k * n * n + r * n;
                    self.data[row + lo..=row + hi].fill(v);
                }
            }
            Layout::Rgb => {
                let row = 3 * r * n;
                for px in self.data[row + 3 * lo..row + 3 * hi + 3].chunks_exact_mut(3) {
                    px.copy_from_slice(&rgb);
                }
            }
        }
    }

    /// Fills `shape` with `rgb`: exactly the pixels whose sample point it contains.
    pub fn fill(&mut self, shape: &Shape, rgb: [u8; 3]) {
        let n = self.side;
        if n == 0 || self.data.len() < Frame::len(n, self.layout) {
            return;
        }
        let ni = n as i64;
        match shape {
            Shape::All => match self.layout {
                Layout::Planar(planes) => {
                    for (plane, &v) in self.data.chunks_exact_mut(n * n).zip(&rgb).take(planes) {
                        plane.fill(v);
                    }
                }
                Layout::Rgb => {
                    for r in 0..n {
                        self.span(r, 0, n - 1, rgb);
                    }
                }
            },
            Shape::Rect(rect) => {
                let ext = rect.h[0] * rect.a[1].abs() + rect.h[1] * rect.b[1].abs();
                let rows = rows(n, rect.p[1], ext, rect.p[0].abs().max(rect.h[0]).max(rect.h[1]));
                // The narrower axis first: its span is more often empty, which ends the row.
                let (u, v) = (Axis::new(rect.p, rect.a, rect.h[0], n), Axis::new(rect.p, rect.b, rect.h[1], n));
                let (u, v) = if rect.h[1] < rect.h[0] { (v, u) } else { (u, v) };
                for r in rows {
                    let dy = sample(r as i64) - rect.p[1];
                    let Some((lo_u, hi_u)) = u.span(dy, ni) else { continue };
                    let Some((lo_v, hi_v)) = v.span(dy, ni) else { continue };
                    let (lo, hi) = (lo_u.max(lo_v), hi_u.min(hi_v));
                    if lo <= hi {
                        self.span(r, lo as usize, hi as usize, rgb);
                    }
                }
            }
            &Shape::Disc { p, r2 } => {
                let rows = rows(n, p[1], r2.sqrt(), p[0].abs().max(r2.sqrt()));
                let finite = p[0].is_finite() && p[1].is_finite() && r2.is_finite();
                for r in rows {
                    if let Some((lo, hi)) = disc_span(p, r2, finite, r, ni) {
                        self.span(r, lo as usize, hi as usize, rgb);
                    }
                }
            }
        }
    }
}

/// Relative slack of the fast path's estimates: far above f64's rounding (2⁻⁵³ per
/// operation, a handful of operations), so an estimate this far from a sample point is
/// on the side of it the rule's own evaluation gives.
const SLACK: f64 = 1.0 / (1u64 << 30) as f64;

/// The rows a shape centred on row coordinate `py`, reaching `ext` px above and below it,
/// can cover. A row farther than `ext` plus a margin from `py` cannot: the margin (2⁻²⁰ px,
/// and 2⁻⁴⁰ of the largest magnitude `mag` in play) is far beyond the rounding of f64 at
/// these magnitudes. A shape with a non-finite value is tried on every row.
fn rows(n: usize, py: f64, ext: f64, mag: f64) -> std::ops::Range<usize> {
    if !(py.is_finite() && ext.is_finite() && mag.is_finite()) {
        return 0..n;
    }
    let margin = (1.0 / (1u64 << 20) as f64) + (mag.max(py.abs()).max(ext) + n as f64) * (1.0 / (1u64 << 40) as f64);
    // Rows whose sample r + ½ lies in [py − ext − margin, py + ext + margin].
    let (lo, hi) = (py - ext - margin - 0.5, py + ext + margin - 0.5);
    if hi < 0.0 || lo > (n - 1) as f64 || lo > hi {
        return 0..0;
    }
    // ceil(lo) and floor(hi) within 0..n, by truncation (cheaper than ceil and floor on CPUs
    // without SSE4.1): both are > −1 here.
    let (lo, hi) = (lo.max(-0.5), hi.min(n as f64));
    let t = (lo + 1.0) as i64 - 1;
    let first = t + (lo > t as f64) as i64;
    let last = (hi + 1.0) as i64 - 1;
    first.max(0) as usize..(last + 1).clamp(0, n as i64) as usize
}

/// The sample coordinate of column or row `i`.
#[inline(always)]
fn sample(i: i64) -> f64 {
    i as f64 + 0.5
}

/// One axis of a rectangle: the condition `−h ≤ fl(fl(dx·a₀) + fl(dy·a₁)) ≤ h` on a row
/// (`dx = (c + ½) − px`, `dy` the row's), with the lines `u = ±h` written as the columns
/// where they cross a row, `x = c_lo + dy·slope` and `x = c_hi + dy·slope`.
struct Axis {
    px: f64,
    a: [f64; 2],
    h: f64,
    c_lo: f64,
    c_hi: f64,
    slope: f64,
    /// How far (in columns) an estimated crossing may be from the rule's own; NaN when
    /// every row is settled by the rule (a value is not finite).
    tol: f64,
}

impl Axis {
    fn new(p: [f64; 2], a: [f64; 2], h: f64, n: usize) -> Axis {
        let inv = 1.0 / a[0];
        let (c_lo, c_hi) = if a[0] > 0.0 { (p[0] - h * inv, p[0] + h * inv) } else { (p[0] + h * inv, p[0] - h * inv) };
        let slope = -a[1] * inv;
        let n = n as f64;
        let mag = p[0].abs() + p[1].abs() + h.abs() + 2.0 * n + 1.0 + c_lo.abs() + c_hi.abs() + slope.abs() * (p[1].abs() + n);
        let finite = [p[0], p[1], a[0], a[1], h, inv].iter().all(|v| v.is_finite());
        let tol = if finite { mag * SLACK * (1.0 + inv.abs()) } else { f64::NAN };
        Axis { px: p[0], a, h, c_lo, c_hi, slope, tol }
    }

    /// The columns of a row (`dy` its sample's offset from the centre) where the condition
    /// holds: one interval, since the expression is monotone in the column.
    // The negated comparisons are the rule's own: a NaN is never within the bounds.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    #[inline(always)]
    fn span(&self, dy: f64, n: i64) -> Option<(i64, i64)> {
        let (px, a0, h) = (self.px, self.a[0], self.h);
        let k = dy * self.a[1];
        let f = |c: i64| (sample(c) - px) * a0 + k;
        if a0 == 0.0 {
            // Constant along the row (also when a0 is -0.0).
            let u = f(0);
            return (-h <= u && u <= h).then_some((0, n - 1));
        }
        let off = dy * self.slope;
        let (lo, hi) = if a0 > 0.0 {
            (
                first_column(self.c_lo + off - 0.5, self.tol, n, |g| first_true(0, n, g, |c| -h <= f(c))),
                last_column(self.c_hi + off - 0.5, self.tol, n, |g| first_true(0, n, g + 1, |c| !(f(c) <= h)) - 1),
            )
        } else {
            (
                first_column(self.c_lo + off - 0.5, self.tol, n, |g| first_true(0, n, g, |c| f(c) <= h)),
                last_column(self.c_hi + off - 0.5, self.tol, n, |g| first_true(0, n, g + 1, |c| !(-h <= f(c))) - 1),
            )
        };
        // A NaN makes the lower condition fail everywhere: lo = n, and the interval is empty.
        (lo <= hi).then_some((lo, hi))
    }
}

/// `ceil(y)` clamped to `0..=n`: the first column at or right of a crossing at column
/// coordinate `y` (estimated to within `tol`). Where the estimate is too close to a
/// column to tell, `exact(guess)` settles it by the rule itself.
///
/// Why it is exact: the rule's own evaluation at a column differs from exact arithmetic
/// only within rounding distance of the crossing, far less than `tol`; so when both
/// columns around the estimate are more than `tol` from it, the rule gives what exact
/// arithmetic gives there, and by monotonicity everywhere else.
#[inline(always)]
fn first_column(y: f64, tol: f64, n: i64, exact: impl FnOnce(i64) -> i64) -> i64 {
    if y + tol < 0.0 {
        return 0;
    }
    if y - tol > (n - 1) as f64 {
        return n;
    }
    // floor(y) by truncation (y > −1 here, or NaN, which goes to `exact`).
    let t = (y + 1.0) as i64 - 1;
    let frac = y - t as f64;
    if tol < 0.25 && frac > tol && frac < 1.0 - tol { t + 1 } else { exact(t + 1) }
}

/// `floor(y)` clamped to `-1..=n - 1`: the last column at or left of a crossing at column
/// coordinate `y`, as [`first_column`] (`exact` gets the estimated last column).
#[inline(always)]
fn last_column(y: f64, tol: f64, n: i64, exact: impl FnOnce(i64) -> i64) -> i64 {
    if y + tol < 0.0 {
        return -1;
    }
    if y - tol > (n - 1) as f64 {
        return n - 1;
    }
    let t = (y + 1.0) as i64 - 1;
    let frac = y - t as f64;
    if tol < 0.25 && frac > tol && frac < 1.0 - tol { t } else { exact(t) }
}

/// The columns of row `r` the disc covers: where `fl(fl(dx·dx) + fl(dy·dy)) ≤ r2`.
#[inline(always)]
fn disc_span(p: [f64; 2], r2: f64, finite: bool, r: usize, n: i64) -> Option<(i64, i64)> {
    let dy = sample(r as i64) - p[1];
    let ky = dy * dy;
    if ky > r2 {
        // dx·dx ≥ 0, and rounding is monotone: no column reaches r2.
        return None;
    }
    let inside = |c: i64| {
        let dx = sample(c) - p[0];
        dx * dx + ky <= r2
    };
    // dx < 0 left of `split`, ≥ 0 from it on: the expression falls, then rises. Found only
    // when a crossing is settled by the rule.
    let split = || first_true(0, n, (p[0] + 0.5) as i64, |c| sample(c) - p[0] >= 0.0);
    let w = (r2 - ky).sqrt();
    // The chord's ends are off by the rounding of dx·dx + ky (relative to r2) divided by
    // its slope 2w, and by that of w itself.
    let tol = if finite { SLACK * ((r2 + 1.0) / w + p[0].abs() + w + n as f64) } else { f64::NAN };
    let lo = first_column(p[0] - w - 0.5, tol, n, |g| first_true(0, split(), g, inside));
    let hi = last_column(p[0] + w - 0.5, tol, n, |g| {
        let s = split();
        first_true(s, n, g + 1, |c| !inside(c)) - 1
    });
    (lo <= hi).then_some((lo, hi))
}

/// The first `c` in `a..b` where `p` holds, `p` being monotone there (false, then true);
/// `b` when it never does. Starts at `guess` and gallops away from it, so a good guess
/// costs two evaluations and a bad one a logarithm of its error.
#[inline(always)]
fn first_true(a: i64, b: i64, guess: i64, p: impl Fn(i64) -> bool) -> i64 {
    if a >= b {
        return b;
    }
    let g = guess.clamp(a, b);
    // Narrow to (lo, hi] with p false at lo (or lo = a − 1) and true at hi (or hi = b).
    let (mut lo, mut hi);
    if g == b || p(g) {
        hi = g;
        let mut step = 1;
        loop {
            let c = hi - step;
            if c < a {
                lo = a - 1;
                break;
            }
            if !p(c) {
                lo = c;
                break;
            }
            hi = c;
            step *= 2;
        }
    } else {
        lo = g;
        let mut step = 1;
        loop {
            let c = lo + step;
            if c >= b {
                hi = b;
                break;
            }
            if p(c) {
                hi = c;
                break;
            }
            lo = c;
            step *= 2;
        }
    }
    while hi - lo > 1 {
        let m = lo + (hi - lo) / 2;
        if p(m) {
            hi = m;
        } else {
            lo = m;
        }
    }
    hi
}

/// Draws `scene` into `frame` (any side) in its own colours.
pub fn render_rgb(frame: &mut Frame, scene: &Scene, view: View) {
    render_with(frame, scene, view, &scene.palette);
}

/// [`render_rgb`] in the colours of `pal` instead of the scene's own.
pub fn render_with(frame: &mut Frame, scene: &Scene, view: View, pal: &Palette) {
    shapes(scene, view, frame.side, pal, |shape, rgb| frame.fill(&shape, rgb));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agent_view_puts_the_gripper_in_the_middle_heading_up() {
        let m = View::agent([200.0, 300.0, 0.3]).map(800);
        let [x, y] = m.point(200.0, 300.0);
        assert!((x - 400.0).abs() < 1e-9 && (y - 400.0).abs() < 1e-9);
        // 100 px along the heading is 100 px up the image.
        let h = 0.3f32 as f64;
        let [x, y] = m.point(200.0 + 100.0 * h.cos(), 300.0 + 100.0 * h.sin());
        assert!((x - 400.0).abs() < 1e-9 && (y - 300.0).abs() < 1e-9, "{x} {y}");
    }

    #[test]
    fn fixed_view_flips_y() {
        let m = View::Fixed.map(84);
        assert_eq!(m.point(0.0, 800.0), [0.0, 0.0]);
        assert_eq!(m.point(800.0, 0.0), [84.0, 84.0]);
    }

    #[test]
    fn first_true_finds_the_boundary_from_any_guess() {
        for b in 0..40i64 {
            for edge in 0..=b {
                for guess in [-1000, -1, 0, edge - 3, edge - 1, edge, edge + 1, edge + 7, b, b + 1, i64::MIN, i64::MAX] {
                    let calls = std::cell::Cell::new(0);
                    let got = first_true(0, b, guess, |c| {
                        assert!((0..b).contains(&c), "evaluated outside the range: {c}");
                        calls.set(calls.get() + 1);
                        c >= edge
                    });
                    assert_eq!(got, edge, "b {b} edge {edge} guess {guess}");
                    if guess == edge && edge < b {
                        assert!(calls.get() <= 2, "an exact guess costs {} evaluations", calls.get());
                    }
                }
            }
        }
    }
}
