//! The observation's span filler: the scene's rectangles drawn straight into planar `u8`
//! frames (one plane per channel), pixel for pixel as tiny-skia fills them without
//! anti-aliasing, with no heap allocation and no RGBA pixmap to convert afterwards.
//!
//! Why by hand: tiny-skia is general (any path, any paint), so each fill clones and
//! transforms a path, builds an edge list on the heap and compiles a raster pipeline; for
//! 84 × 84 frames of a dozen rectangles that set-up was most of the raster's cost (and
//! about three quarters of a step's allocations). A rectangle under an affine map is four
//! line edges, so this module does exactly what tiny-skia does for such a path: its public
//! steps called as they are (`Rect`, `Transform::map_points`, `Rect::from_points`), its
//! private ones in the same arithmetic: the bounds rounded conservatively, lines clipped by the same float steps when the shape leaves the
//! frame, edges in 26.6 and 16.16 fixed point, vertical edges combined, and spans filled
//! between winding crossings at pixel centres. `tests` checks it against tiny-skia on
//! random rectangles and scenes, bit for bit. The one curved shape, the target's disc, is
//! built by tiny-skia (`PathBuilder::push_circle`, its quads, mapped in place) and filled
//! here with tiny-skia's quadratic edges (`QuadraticEdge`, chopped at y extrema) when it
//! lies inside the frame; when it crosses the frame's edge tiny-skia fills it into a reused
//! coverage mask, since its curve clipping is not ported (about one step in eight on
//! default.ron). `tests` checks discs bit for bit too.

use super::raster::{Affine, Canvas};

/// A planar frame to draw into: `planes` channels of `size × size` bytes, one after another.
pub struct Planes<'a> {
    /// The bytes, plane after plane.
    pub data: &'a mut [u8],
    /// Side of the (square) frame, px.
    pub size: usize,
    /// Planes (1 gray, 3 RGB): plane `p` receives channel `p` of each colour.
    pub planes: usize,
}

impl Planes<'_> {
    /// Every pixel set to `rgb`.
    pub fn fill(&mut self, rgb: [u8; 3]) {
        let n = self.size * self.size;
        for (p, plane) in self.data.chunks_exact_mut(n).take(self.planes).enumerate() {
            plane.fill(rgb[p]);
        }
    }

    /// Pixels `[x0, x1)` of row `y` set to `rgb` (clamped to the frame).
    fn span(&mut self, y: u32, x0: u32, x1: u32, rgb: [u8; 3]) {
        let (y, x0, x1) = (y as usize, x0 as usize, (x1 as usize).min(self.size));
        if y >= self.size || x0 >= x1 {
            return;
        }
        let n = self.size * self.size;
        let at = y * self.size;
        for (p, &v) in rgb.iter().enumerate().take(self.planes) {
            self.data[p * n + at + x0..p * n + at + x1].fill(v);
        }
    }

    /// Pixel `i` (row-major index) set to `rgb`.
    pub fn set(&mut self, i: usize, rgb: [u8; 3]) {
        let n = self.size * self.size;
        for (p, &v) in rgb.iter().enumerate().take(self.planes) {
            self.data[p * n + i] = v;
        }
    }
}

/// The observation's canvas: rectangles by [`fill_rect`], the disc by tiny-skia into a
/// reused coverage mask ([`DiscMask`]), every fill written into the planes directly.
pub struct SpanCanvas<'a> {
    /// The frame drawn into.
    pub planes: Planes<'a>,
    /// The disc's mask and path.
    pub disc: &'a mut DiscMask,
}

impl Canvas for SpanCanvas<'_> {
    fn side(&self) -> f32 {
        self.planes.size as f32
    }
    fn clear(&mut self, rgb: [u8; 3]) {
        self.planes.fill(rgb);
    }
    fn rect(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, t: Affine, rgb: [u8; 3]) {
        fill_rect(&mut self.planes, x0, y0, x1, y1, t, rgb);
    }
    fn disc(&mut self, cx: f32, cy: f32, r: f32, t: Affine, rgb: [u8; 3]) {
        self.disc.fill(&mut self.planes, cx, cy, r, t, rgb);
    }
}

/// The disc: its path rebuilt each frame in the buffers of the last one (`Path::clear`) and
/// mapped in place, which is what `Mask::fill_path` does with a transform (a clone, then
/// `Path::transform`) without the clone's allocations; then filled by
/// [`fill_contained_path`], or by tiny-skia into a coverage mask kept from frame to frame
/// when it crosses the frame's edge.
#[derive(Default)]
pub struct DiscMask {
    mask: Option<tiny_skia::Mask>,
    path: Option<tiny_skia::Path>,
}

impl DiscMask {
    fn fill(&mut self, out: &mut Planes, cx: f32, cy: f32, r: f32, t: Affine, rgb: [u8; 3]) {
        let mut builder = self.path.take().map(tiny_skia::Path::clear).unwrap_or_default();
        builder.push_circle(cx, cy, r);
        let Some(path) = builder.finish().and_then(|p| p.transform(t.skia())) else { return };
        let filled = fill_contained_path(out, &path, rgb);
        self.path = Some(path);
        if filled {
            return;
        }
        let Some(path) = self.path.as_ref() else { return };
        let size = out.size as u32;
        if self.mask.as_ref().is_none_or(|m| m.width() != size) {
            self.mask = tiny_skia::Mask::new(size, size);
        }
        let Some(mask) = &mut self.mask else { return };
        mask.fill_path(path, tiny_skia::FillRule::Winding, false, tiny_skia::Transform::identity());
        // Only the disc's bounding square can be covered: the centre's pixel, plus the
        // radius scaled by the map, plus a margin for the curve's flattening.
        let (px, py) = t.apply(cx, cy);
        let k = (t.a * t.a + t.d * t.d).sqrt().max((t.b * t.b + t.e * t.e).sqrt());
        let reach = r.abs() * k * 1.1 + 2.0;
        let lo = |v: f32| ((v - reach).floor().max(0.0) as usize).min(out.size);
        let hi = |v: f32| ((v + reach).ceil().max(0.0) as usize).min(out.size);
        let (x0, x1, y0, y1) = (lo(px), hi(px), lo(py), hi(py));
        let data = mask.data();
        for y in y0..y1 {
            for x in x0..x1 {
                if data[y * out.size + x] != 0 {
                    out.set(y * out.size + x, rgb);
                }
            }
        }
        mask.clear();
    }
}

/// Fills a path of lines and quads (the disc's, mapped into the frame) as tiny-skia's
/// `Mask::fill_path(path, Winding, no anti-aliasing, identity)` does, when its bounds lie
/// inside the frame; false (nothing drawn) when they do not, since tiny-skia's curve
/// clipping is not ported: the caller then lets tiny-skia draw it.
fn fill_contained_path(out: &mut Planes, path: &tiny_skia::Path, rgb: [u8; 3]) -> bool {
    let Some(FrameBounds { top: it, bottom: ib, contained }) = frame_bounds(path.bounds(), out.size) else { return true };
    if !contained {
        return false;
    }
    let size = out.size as i32;
    let mut edges = Edges::<MAX_DISC_EDGES> { e: [Edge::default(); MAX_DISC_EDGES], n: 0 };
    let xy = |p: tiny_skia::Point| (p.x, p.y);
    let (mut start, mut last) = ((0.0, 0.0), (0.0, 0.0));
    let mut open = false;
    for seg in path.segments() {
        match seg {
            tiny_skia::PathSegment::MoveTo(p) => {
                if open {
                    edges.push_line(last, start);
                }
                open = false;
                (start, last) = (xy(p), xy(p));
            }
            tiny_skia::PathSegment::LineTo(p) => {
                edges.push_line(last, xy(p));
                (last, open) = (xy(p), true);
            }
            tiny_skia::PathSegment::QuadTo(p1, p2) => {
                // tiny-skia's `chop_quad_at_y_extrema`: monotonic pieces, the extremum flattened.
                let src = [tiny_skia::Point::from_xy(last.0, last.1), p1, p2];
                let (a, mut bm, c) = (src[0].y, src[1].y, src[2].y);
                let (ab, bc) = (a - bm, bm - c);
                let not_monotonic = ab == 0.0 || (if ab < 0.0 { -bc } else { bc }) < 0.0;
                let mut chopped = false;
                if not_monotonic {
                    if let Some(t) = tiny_skia_path::path_geometry::valid_unit_divide(a - bm, a - bm - bm + c) {
                        let mut d = [tiny_skia::Point::zero(); 5];
                        tiny_skia_path::path_geometry::chop_quad_at(&src, t, &mut d);
                        d[1].y = d[2].y;
                        d[3].y = d[2].y;
                        edges.push_quad([xy(d[0]), xy(d[1]), xy(d[2])]);
                        edges.push_quad([xy(d[2]), xy(d[3]), xy(d[4])]);
                        chopped = true;
                    } else {
                        bm = if (a - bm).abs() < (bm - c).abs() { a } else { c };
                    }
                }
                if !chopped {
                    edges.push_quad([(src[0].x, a), (src[1].x, bm), (src[2].x, c)]);
                }
                (last, open) = (xy(p2), true);
            }
            tiny_skia::PathSegment::CubicTo(..) => return false, // not a disc's
            tiny_skia::PathSegment::Close => {
                if open {
                    edges.push_line(last, start);
                }
                open = false;
            }
        }
    }
    if open {
        edges.push_line(last, start);
    }
    if edges.n < 2 {
        return true;
    }
    walk(out, &mut edges, it as u32, ib as u32, size as u32, rgb);
    true
}

/// The rows a shape's fill covers, and whether its bounds lie inside the frame (else its
/// edges need clipping).
struct FrameBounds {
    top: i32,
    bottom: i32,
    contained: bool,
}

/// tiny-skia's checks on a path's bounds before it fills (a `size × size` frame): `None` when
/// nothing is drawn (an empty or degenerate shape, coordinates too big for its math, or one
/// wholly outside the frame, where tiny-skia's clipping leaves only edges on the frame's
/// border, spans of no width, or none), else its conservative integer bounds.
fn frame_bounds(bounds: tiny_skia::Rect, size: usize) -> Option<FrameBounds> {
    let (l, t, r, b) = (bounds.left(), bounds.top(), bounds.right(), bounds.bottom());
    if (r - l).abs() <= NEARLY_ZERO || (b - t).abs() <= NEARLY_ZERO {
        return None;
    }
    if !(l >= -MAX_COORD && t >= -MAX_COORD && r <= MAX_COORD && b <= MAX_COORD) {
        return None;
    }
    let il = saturate(((l as f64) - CONSERVATIVE_ROUND_BIAS).ceil());
    let it = saturate(((t as f64) - CONSERVATIVE_ROUND_BIAS).ceil());
    let ir = saturate(((r as f64) + CONSERVATIVE_ROUND_BIAS).floor());
    let ib = saturate(((b as f64) + CONSERVATIVE_ROUND_BIAS).floor());
    let (Some(w), Some(h)) = (ir.checked_sub(il), ib.checked_sub(it)) else { return None };
    if w <= 0 || h <= 0 || il.checked_add(w).is_none() || it.checked_add(h).is_none() {
        return None;
    }
    let side = size as f32;
    if r <= 0.0 || b <= 0.0 || l >= side || t >= side {
        return None;
    }
    let size = size as i32;
    Some(FrameBounds { top: it, bottom: ib, contained: il >= 0 && it >= 0 && ir <= size && ib <= size })
}

/// One line edge in tiny-skia's form: x in 16.16 at the current row, its step per row, the
/// rows it covers and its direction.
#[derive(Debug, Clone, Copy, Default)]
struct Edge {
    x: i32,
    dx: i32,
    first_y: i32,
    last_y: i32,
    winding: i8,
    /// A quadratic's forward differencing (tiny-skia's `QuadraticEdge`); `None` for a line.
    quad: Option<Quad>,
}

/// The rest of a quadratic edge: line segments still to come and the 16.16 state that
/// steps to each.
#[derive(Debug, Clone, Copy, Default)]
struct Quad {
    curve_count: i8,
    curve_shift: u8,
    qx: i32,
    qy: i32,
    qdx: i32,
    qdy: i32,
    qddx: i32,
    qddy: i32,
    q_last_x: i32,
    q_last_y: i32,
}

/// A rectangle's four lines, each clipped into at most three.
const MAX_EDGES: usize = 12;
/// The disc's edges: four conics of at most 16 quads each (tiny-skia's largest power of two),
/// each chopped once at its y extremum, and the closing line.
const MAX_DISC_EDGES: usize = 4 * 16 * 2 + 1;

/// A fixed-capacity edge list (no heap).
struct Edges<const N: usize = MAX_EDGES> {
    e: [Edge; N],
    n: usize,
}

/// Clipping bias of tiny-skia's conservative bounds (0.5 + 1.5 / 64).
const CONSERVATIVE_ROUND_BIAS: f64 = 0.5 + 1.5 / 64.0;
/// Half of the largest finite f32 (tiny-skia's "too big for math", a quarter of it).
const MAX_COORD: f32 = f32::MAX * 0.25;
const NEARLY_ZERO: f32 = 1.0 / 4096.0;

/// Fills the rectangle `[x0, x1] × [y0, y1]` mapped by `t` with `rgb`: the pixels tiny-skia's
/// `fill_path(&PathBuilder::from_rect(..), paint without anti-aliasing, Winding, t)` fills
/// on a `size × size` pixmap.
pub fn fill_rect(out: &mut Planes, x0: f32, y0: f32, x1: f32, y1: f32, t: Affine, rgb: [u8; 3]) {
    // tiny-skia's own steps, where they are public: the rectangle, its path's points in
    // `PathBuilder::from_rect`'s order mapped by `Transform::map_points`, and their bounds
    // (none when a point is not finite: tiny-skia then draws nothing).
    let Some(rect) = tiny_skia::Rect::from_ltrb(x0, y0, x1, y1) else { return };
    let (l, tp, r, b) = (rect.left(), rect.top(), rect.right(), rect.bottom());
    let mut pts = [(l, tp), (r, tp), (r, b), (l, b)].map(|(x, y)| tiny_skia::Point::from_xy(x, y));
    t.skia().map_points(&mut pts);
    let Some(bounds) = tiny_skia::Rect::from_points(&pts) else { return };
    let p = pts.map(|q| (q.x, q.y));
    let Some(FrameBounds { top: it, bottom: ib, contained }) = frame_bounds(bounds, out.size) else { return };
    let size = out.size as i32;
    let mut edges = Edges { e: [Edge::default(); MAX_EDGES], n: 0 };
    let clip = (0.0, 0.0, size as f32, size as f32);
    for k in 0..4 {
        let (a, c) = (p[k], p[(k + 1) % 4]);
        if contained {
            edges.push_line(a, c);
        } else {
            let mut pts = [(0.0, 0.0); 4];
            let m = clip_line([a, c], clip, &mut pts);
            for i in 1..m {
                edges.push_line(pts[i - 1], pts[i]);
            }
        }
    }
    if edges.n < 2 {
        return;
    }
    let (mut start_y, mut stop_y) = (it, ib);
    if !contained {
        start_y = start_y.max(0);
        stop_y = stop_y.min(size);
    }
    if start_y < 0 || stop_y < 0 {
        return;
    }
    walk(out, &mut edges, start_y as u32, stop_y as u32, size as u32, rgb);
}

fn saturate(x: f64) -> i32 {
    x.clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

impl<const N: usize> Edges<N> {
    /// tiny-skia's `BasicEdgeBuilder::push_line`: the 26.6 edge, dropped when it covers no
    /// row, and a vertical one combined with a vertical line just before it at the same x.
    fn push_line(&mut self, p0: (f32, f32), p1: (f32, f32)) {
        let Some(edge) = line_edge(p0, p1) else { return };
        if edge.dx == 0 && self.n > 0 && self.e[self.n - 1].quad.is_none() {
            match combine_vertical(&edge, &mut self.e[self.n - 1]) {
                Combine::Total => {
                    self.n -= 1;
                    return;
                }
                Combine::Partial => return,
                Combine::No => {}
            }
        }
        self.push(edge);
    }

    /// tiny-skia's `BasicEdgeBuilder::push_quad`, for a quad monotonic in y.
    fn push_quad(&mut self, p: [(f32, f32); 3]) {
        if let Some(edge) = quad_edge(p) {
            self.push(edge);
        }
    }

    fn push(&mut self, edge: Edge) {
        if self.n < N {
            self.e[self.n] = edge;
            self.n += 1;
        }
    }
}

/// tiny-skia's `LineEdge::update`: the edge becomes the segment between two 16.16 points
/// (false when it covers no row).
fn line_update(e: &mut Edge, x0: i32, y0: i32, x1: i32, y1: i32) -> bool {
    let Some((x, dx, first_y, last_y)) = fdot6_segment(x0 >> 10, y0 >> 10, x1 >> 10, y1 >> 10) else { return false };
    (e.x, e.dx, e.first_y, e.last_y) = (x, dx, first_y, last_y);
    true
}

/// The rows a 26.6 segment from `(x0, y0)` down to `(x1, y1)` covers (`y0 <= y1`), with x in
/// 16.16 at the first row's centre and its step per row: `(x, dx, first_y, last_y)`, or
/// `None` when it covers no row. What tiny-skia's `LineEdge::new` and `LineEdge::update`
/// share.
fn fdot6_segment(x0: i32, y0: i32, x1: i32, y1: i32) -> Option<(i32, i32, i32, i32)> {
    let top = (y0 + 32) >> 6;
    let bottom = (y1 + 32) >> 6;
    if top == bottom {
        return None;
    }
    let slope = fdot6_div(x1 - x0, y1 - y0);
    let dy = left_shift(top, 6) + 32 - y0;
    let x = left_shift(x0 + ((slope as i64 * dy as i64) >> 16) as i32, 10);
    Some((x, slope, top, bottom - 1))
}

/// tiny-skia's `QuadraticEdge::update`: steps to the next segment of the curve that covers
/// a row (false when none is left).
fn quad_update(e: &mut Edge) -> bool {
    let Some(mut q) = e.quad else { return false };
    let (mut count, mut oldx, mut oldy, mut dx, mut dy) = (q.curve_count, q.qx, q.qy, q.qdx, q.qdy);
    let shift = q.curve_shift;
    let (mut newx, mut newy);
    let mut success;
    loop {
        count -= 1;
        if count > 0 {
            newx = oldx.wrapping_add(dx >> shift);
            dx = dx.wrapping_add(q.qddx);
            newy = oldy.wrapping_add(dy >> shift);
            dy = dy.wrapping_add(q.qddy);
        } else {
            newx = q.q_last_x;
            newy = q.q_last_y;
        }
        success = line_update(e, oldx, oldy, newx, newy);
        oldx = newx;
        oldy = newy;
        if count == 0 || success {
            break;
        }
    }
    (q.qx, q.qy, q.qdx, q.qdy, q.curve_count) = (newx, newy, dx, dy, count);
    e.quad = Some(q);
    success
}

/// tiny-skia's `QuadraticEdge::new(points, 0)` for a quad monotonic in y.
fn quad_edge(p: [(f32, f32); 3]) -> Option<Edge> {
    let (mut x0, mut y0) = ((p[0].0 * 64.0) as i32, (p[0].1 * 64.0) as i32);
    let (x1, y1) = ((p[1].0 * 64.0) as i32, (p[1].1 * 64.0) as i32);
    let (mut x2, mut y2) = ((p[2].0 * 64.0) as i32, (p[2].1 * 64.0) as i32);
    let mut winding = 1;
    if y0 > y2 {
        std::mem::swap(&mut x0, &mut x2);
        std::mem::swap(&mut y0, &mut y2);
        winding = -1;
    }
    if (y0 + 32) >> 6 == (y2 + 32) >> 6 {
        return None;
    }
    // Segments: 1 << shift, from the distance of the curve's middle to its chord's.
    let ddx = (left_shift(x1, 1) - x0 - x2) >> 2;
    let ddy = (left_shift(y1, 1) - y0 - y2) >> 2;
    let (ax, ay) = (ddx.abs(), ddy.abs());
    let dist = if ax > ay { ax + (ay >> 1) } else { ay + (ax >> 1) };
    let dist = (dist + (1 << 4)) >> 3;
    let shift = ((32 - dist.leading_zeros() as i32) >> 1).clamp(1, 6);
    // A and B at half their value (tiny-skia's guard against overflow).
    let half_a = |v0: i32, v1: i32, v2: i32| left_shift(v0 - v1 - v1 + v2, 16 - 6 - 1);
    let (a, b) = (half_a(x0, x1, x2), left_shift(x1 - x0, 10));
    let (qx, qdx, qddx) = (left_shift(x0, 10), b + (a >> shift), a >> (shift - 1));
    let (a, b) = (half_a(y0, y1, y2), left_shift(y1 - y0, 10));
    let (qy, qdy, qddy) = (left_shift(y0, 10), b + (a >> shift), a >> (shift - 1));
    let quad = Quad {
        curve_count: (1 << shift) as i8,
        curve_shift: (shift - 1) as u8,
        qx,
        qy,
        qdx,
        qdy,
        qddx,
        qddy,
        q_last_x: left_shift(x2, 10),
        q_last_y: left_shift(y2, 10),
    };
    let mut edge = Edge { winding, quad: Some(quad), ..Edge::default() };
    quad_update(&mut edge).then_some(edge)
}

fn left_shift(v: i32, s: u32) -> i32 {
    ((v as u32) << s) as i32
}

/// 26.6 ÷ 26.6 → 16.16, as tiny-skia's `fdot6::div`.
fn fdot6_div(a: i32, b: i32) -> i32 {
    if i16::try_from(a).is_ok() {
        left_shift(a, 16) / b
    } else {
        let v = (((a as i64) as u64) << 16) as i64 / b as i64;
        v.clamp(i32::MIN as i64, i32::MAX as i64) as i32
    }
}

/// tiny-skia's `LineEdge::new(p0, p1, 0)`.
fn line_edge(p0: (f32, f32), p1: (f32, f32)) -> Option<Edge> {
    let (mut x0, mut y0) = ((p0.0 * 64.0) as i32, (p0.1 * 64.0) as i32);
    let (mut x1, mut y1) = ((p1.0 * 64.0) as i32, (p1.1 * 64.0) as i32);
    let mut winding = 1;
    if y0 > y1 {
        std::mem::swap(&mut x0, &mut x1);
        std::mem::swap(&mut y0, &mut y1);
        winding = -1;
    }
    let (x, dx, first_y, last_y) = fdot6_segment(x0, y0, x1, y1)?;
    Some(Edge { x, dx, first_y, last_y, winding, quad: None })
}

enum Combine {
    No,
    Partial,
    Total,
}

/// tiny-skia's `combine_vertical`.
fn combine_vertical(edge: &Edge, last: &mut Edge) -> Combine {
    if last.dx != 0 || edge.x != last.x {
        return Combine::No;
    }
    if edge.winding == last.winding {
        return if edge.last_y + 1 == last.first_y {
            last.first_y = edge.first_y;
            Combine::Partial
        } else if edge.first_y == last.last_y + 1 {
            last.last_y = edge.last_y;
            Combine::Partial
        } else {
            Combine::No
        };
    }
    if edge.first_y == last.first_y {
        return if edge.last_y == last.last_y {
            Combine::Total
        } else if edge.last_y < last.last_y {
            last.first_y = edge.last_y + 1;
            Combine::Partial
        } else {
            last.first_y = last.last_y + 1;
            last.last_y = edge.last_y;
            last.winding = edge.winding;
            Combine::Partial
        };
    }
    if edge.last_y == last.last_y {
        if edge.first_y > last.first_y {
            last.last_y = edge.first_y - 1;
        } else {
            last.last_y = last.first_y - 1;
            last.first_y = edge.first_y;
            last.winding = edge.winding;
        }
        return Combine::Partial;
    }
    Combine::No
}

/// tiny-skia's `line_clipper::clip` against `(left, top, right, bottom)`, never culling to
/// the right: the clipped polyline into `out`, returning its point count (0: nothing left).
fn clip_line(src: [(f32, f32); 2], clip: (f32, f32, f32, f32), out: &mut [(f32, f32); 4]) -> usize {
    let (cl, ct, cr, cb) = clip;
    let (i0, i1) = if src[0].1 < src[1].1 { (0, 1) } else { (1, 0) };
    if src[i1].1 <= ct || src[i0].1 >= cb {
        return 0;
    }
    let mut tmp = src;
    if src[i0].1 < ct {
        tmp[i0] = (sect_with_horizontal(&src, ct), ct);
    }
    if tmp[i1].1 > cb {
        tmp[i1] = (sect_with_horizontal(&src, cb), cb);
    }
    let (i0, i1, mut reverse) = if src[0].0 < src[1].0 { (0, 1, false) } else { (1, 0, true) };
    let mut storage = [(0.0, 0.0); 4];
    let lines;
    let result: &[(f32, f32)] = if tmp[i1].0 <= cl {
        tmp[0].0 = cl;
        tmp[1].0 = cl;
        reverse = false;
        lines = 1;
        &tmp
    } else if tmp[i0].0 >= cr {
        tmp[0].0 = cr;
        tmp[1].0 = cr;
        reverse = false;
        lines = 1;
        &tmp
    } else {
        let mut k = 0;
        if tmp[i0].0 < cl {
            storage[k] = (cl, tmp[i0].1);
            k += 1;
            storage[k] = (cl, sect_clamp_with_vertical(&tmp, cl));
        } else {
            storage[k] = tmp[i0];
        }
        k += 1;
        if tmp[i1].0 > cr {
            storage[k] = (cr, sect_clamp_with_vertical(&tmp, cr));
            k += 1;
            storage[k] = (cr, tmp[i1].1);
        } else {
            storage[k] = tmp[i1];
        }
        lines = k;
        &storage
    };
    if reverse {
        for i in 0..=lines {
            out[lines - i] = result[i];
        }
    } else {
        out[..=lines].copy_from_slice(&result[..=lines]);
    }
    lines + 1
}

fn sect_with_horizontal(src: &[(f32, f32); 2], y: f32) -> f32 {
    let dy = src[1].1 - src[0].1;
    if dy.abs() <= NEARLY_ZERO {
        (src[0].0 + src[1].0) * 0.5
    } else {
        let (x0, y0, x1, y1) = (src[0].0 as f64, src[0].1 as f64, src[1].0 as f64, src[1].1 as f64);
        let r = x0 + (y as f64 - y0) * (x1 - x0) / (y1 - y0);
        let (lo, hi) = if x1 < x0 { (x1, x0) } else { (x0, x1) };
        (if r < lo { lo } else if r > hi { hi } else { r }) as f32
    }
}

fn sect_clamp_with_vertical(src: &[(f32, f32); 2], x: f32) -> f32 {
    let dx = src[1].0 - src[0].0;
    let y = if dx.abs() <= NEARLY_ZERO {
        (src[0].1 + src[1].1) * 0.5
    } else {
        let (x0, y0, x1, y1) = (src[0].0 as f64, src[0].1 as f64, src[1].0 as f64, src[1].1 as f64);
        (y0 + (x as f64 - x0) * (y1 - y0) / (x1 - x0)) as f32
    };
    let (lo, hi) = if src[1].1 < src[0].1 { (src[1].1, src[0].1) } else { (src[0].1, src[1].1) };
    if y < lo { lo } else if y > hi { hi } else { y }
}

/// tiny-skia's `walk_edges` (non-zero winding): row by row from `start_y` (at least that
/// row) to `stop_y`, the active edges in x order, a span from each crossing into the shape
/// to the next crossing out of it, at the edges' x rounded to the pixel. Edges join the
/// active list at their first row and leave it after their last, as in tiny-skia; which of
/// two edges at the same x comes first changes no pixel.
fn walk<const N: usize>(out: &mut Planes, edges: &mut Edges<N>, start_y: u32, stop_y: u32, right_clip: u32, rgb: [u8; 3]) {
    let n = edges.n;
    let e = &mut edges.e[..n];
    // The edges by first row (then x), waiting to join.
    let mut pending = [0usize; N];
    for i in 0..n {
        let mut j = i;
        while j > 0 && (e[pending[j - 1]].first_y, e[pending[j - 1]].x) > (e[i].first_y, e[i].x) {
            pending[j] = pending[j - 1];
            j -= 1;
        }
        pending[j] = i;
    }
    let mut next = 0;
    // The active edges, kept sorted by x.
    let mut active = [0usize; N];
    let mut m = 0;
    let mut y = start_y;
    loop {
        while next < n && e[pending[next]].first_y <= y as i32 {
            active[m] = pending[next];
            m += 1;
            next += 1;
        }
        // Insertion sort: the list is nearly sorted from the row before.
        for k in 1..m {
            let i = active[k];
            let mut j = k;
            while j > 0 && e[active[j - 1]].x > e[i].x {
                active[j] = active[j - 1];
                j -= 1;
            }
            active[j] = i;
        }
        let mut w = 0i32;
        let mut left = 0u32;
        let mut kept = 0;
        for k in 0..m {
            let i = active[k];
            let x = (e[i].x.wrapping_add(0x8000) >> 16) as u32;
            if w == 0 {
                left = x;
            }
            w += e[i].winding as i32;
            if w == 0 && x > left {
                out.span(y, left, x, rgb);
            }
            if e[i].last_y != y as i32 {
                e[i].x = e[i].x.wrapping_add(e[i].dx);
                active[kept] = i;
                kept += 1;
            } else if e[i].quad.is_some_and(|q| q.curve_count > 0) && quad_update(&mut e[i]) {
                // The curve's next segment starts on the next row.
                active[kept] = i;
                kept += 1;
            }
        }
        m = kept;
        if w != 0 && right_clip > left {
            out.span(y, left, right_clip, rgb);
        }
        y += 1;
        if y >= stop_y || (m == 0 && next == n) {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use tiny_skia::{FillRule, Paint, PathBuilder, Pixmap, Rect};

    const S: usize = 84;

    /// The gray plane tiny-skia fills for one rectangle.
    fn skia_rect(x0: f32, y0: f32, x1: f32, y1: f32, t: Affine) -> Vec<u8> {
        let mut pm = Pixmap::new(S as u32, S as u32).unwrap();
        if let Some(r) = Rect::from_ltrb(x0, y0, x1, y1) {
            let mut paint = Paint { anti_alias: false, ..Paint::default() };
            paint.set_color_rgba8(200, 0, 0, 255);
            pm.fill_path(&PathBuilder::from_rect(r), &paint, FillRule::Winding, t.skia(), None);
        }
        pm.data().chunks_exact(4).map(|p| p[0]).collect()
    }

    fn span_rect(x0: f32, y0: f32, x1: f32, y1: f32, t: Affine) -> Vec<u8> {
        let mut data = vec![0u8; S * S];
        fill_rect(&mut Planes { data: &mut data, size: S, planes: 1 }, x0, y0, x1, y1, t, [200, 0, 0]);
        data
    }

    fn random_affine(rng: &mut ChaCha8Rng) -> Affine {
        let k: f32 = match rng.random_range(0..4) {
            0 => 0.105,
            1 => 1.0,
            2 => rng.random_range(0.01..3.0),
            _ => rng.random_range(-2.0..2.0),
        };
        let a: f32 = match rng.random_range(0..4) {
            0 => 0.0,
            1 => std::f32::consts::FRAC_PI_2 * rng.random_range(0..4) as f32,
            _ => rng.random_range(-7.0..7.0),
        };
        let (s, c) = a.sin_cos();
        let (tx, ty) = (rng.random_range(-60.0..140.0), rng.random_range(-60.0..140.0));
        match rng.random_range(0..6) {
            0 => Affine { a: 1.0, b: 0.0, c: 0.0, d: 0.0, e: 1.0, f: 0.0 },
            1 => Affine { a: 1.0, b: 0.0, c: tx, d: 0.0, e: 1.0, f: ty },
            2 => Affine { a: k, b: 0.0, c: tx, d: 0.0, e: -k, f: ty },
            _ => Affine { a: k * c, b: -k * s, c: tx, d: k * s, e: k * c, f: ty },
        }
    }

    #[test]
    fn random_rectangles_fill_the_pixels_tiny_skia_fills() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for case in 0..60_000 {
            let t = random_affine(&mut rng);
            let (cx, cy): (f32, f32) = (rng.random_range(-100.0..200.0), rng.random_range(-100.0..200.0));
            let (hx, hy): (f32, f32) = match rng.random_range(0..5) {
                0 => (rng.random_range(0.0..0.6), rng.random_range(0.0..60.0)),
                1 => (rng.random_range(0.0..400.0), rng.random_range(0.0..400.0)),
                _ => (rng.random_range(0.0..60.0), rng.random_range(0.0..60.0)),
            };
            // Snap some corners to the pixel grid and its half-pixels, where rounding ties.
            let snap = |v: f32, r: &mut ChaCha8Rng| if r.random_range(0..3) == 0 { (v * 2.0).round() / 2.0 } else { v };
            let (x0, y0, x1, y1) = (snap(cx - hx, &mut rng), snap(cy - hy, &mut rng), snap(cx + hx, &mut rng), snap(cy + hy, &mut rng));
            let want = skia_rect(x0, y0, x1, y1, t);
            let got = span_rect(x0, y0, x1, y1, t);
            if want != got {
                let diff = want.iter().zip(&got).filter(|(a, b)| a != b).count();
                panic!("case {case}: rect ({x0}, {y0}, {x1}, {y1}) under {t:?}: {diff} pixels differ");
            }
        }
    }

    /// The gray plane tiny-skia fills for one disc.
    fn skia_disc(cx: f32, cy: f32, r: f32, t: Affine) -> Vec<u8> {
        let mut pm = Pixmap::new(S as u32, S as u32).unwrap();
        let mut pb = PathBuilder::new();
        pb.push_circle(cx, cy, r);
        if let Some(path) = pb.finish() {
            let mut paint = Paint { anti_alias: false, ..Paint::default() };
            paint.set_color_rgba8(200, 0, 0, 255);
            pm.fill_path(&path, &paint, FillRule::Winding, t.skia(), None);
        }
        pm.data().chunks_exact(4).map(|p| p[0]).collect()
    }

    #[test]
    fn random_discs_fill_the_pixels_tiny_skia_fills() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut disc = DiscMask::default();
        let mut ported = 0;
        for case in 0..40_000 {
            let mut t = random_affine(&mut rng);
            let (mut cx, mut cy): (f32, f32) = (rng.random_range(-100.0..200.0), rng.random_range(-100.0..200.0));
            if rng.random_range(0..2) == 0 {
                // As the agent's view draws the target: world px to the frame (k about 0.105),
                // rotated, the disc's centre landing inside the frame.
                let (k, a): (f32, f32) = (rng.random_range(0.05..1.0), rng.random_range(-7.0..7.0));
                let (sn, cs) = a.sin_cos();
                let (px, py): (f32, f32) = (rng.random_range(5.0..79.0), rng.random_range(5.0..79.0));
                (cx, cy) = (rng.random_range(-400.0..400.0), rng.random_range(-400.0..400.0));
                let (mx, my) = (k * (cs * cx - sn * cy), k * (sn * cx + cs * cy));
                t = Affine { a: k * cs, b: -k * sn, c: px - mx, d: k * sn, e: k * cs, f: py - my };
            }
            let r: f32 = match rng.random_range(0..4) {
                0 => rng.random_range(0.0..1.5),
                1 => rng.random_range(0.0..300.0),
                _ => rng.random_range(0.0..40.0),
            };
            let snap = |v: f32, g: &mut ChaCha8Rng| if g.random_range(0..3) == 0 { (v * 2.0).round() / 2.0 } else { v };
            let (cx, cy, r) = (snap(cx, &mut rng), snap(cy, &mut rng), snap(r, &mut rng));
            let want = skia_disc(cx, cy, r, t);
            let mut got = vec![0u8; S * S];
            disc.fill(&mut Planes { data: &mut got, size: S, planes: 1 }, cx, cy, r, t, [200, 0, 0]);
            if want != got {
                let diff = want.iter().zip(&got).filter(|(a, b)| a != b).count();
                panic!("case {case}: disc ({cx}, {cy}) r {r} under {t:?}: {diff} pixels differ");
            }
            // Which path drew it: the span filler when the disc's bounds are in the frame.
            let mut pb = PathBuilder::new();
            pb.push_circle(cx, cy, r);
            if let Some(b) = pb.finish().and_then(|p| p.transform(t.skia())).map(|p| p.bounds()) {
                ported += (b.left() >= 1.0 && b.top() >= 1.0 && b.right() <= S as f32 - 1.0 && b.bottom() <= S as f32 - 1.0) as usize;
            }
        }
        assert!(ported > 10_000, "only {ported} discs went through the span filler");
    }

    #[test]
    fn degenerate_and_huge_rectangles_match_too() {
        let id = Affine { a: 1.0, b: 0.0, c: 0.0, d: 0.0, e: 1.0, f: 0.0 };
        let cases = [
            (10.0, 10.0, 10.0, 50.0),
            (10.0, 10.0, 50.0, 10.0),
            (10.0, 10.0, 10.0002, 50.0),
            (-1e30, -1e30, 1e30, 1e30),
            (-1e38, 5.0, 1e38, 9.0),
            (0.0, 0.0, 84.0, 84.0),
            (-0.5, -0.5, 84.5, 84.5),
            (83.9, 83.9, 200.0, 200.0),
            (50.0, 10.0, 40.0, 30.0),
            (f32::NAN, 0.0, 10.0, 10.0),
            (0.0, 0.0, f32::INFINITY, 10.0),
        ];
        for (x0, y0, x1, y1) in cases {
            for t in [id, Affine { a: 0.0, b: 1.0, c: 3.0, d: 1.0, e: 0.0, f: -2.0 }, Affine { a: 0.7, b: -0.7, c: 40.0, d: 0.7, e: 0.7, f: 5.0 }] {
                assert_eq!(span_rect(x0, y0, x1, y1, t), skia_rect(x0, y0, x1, y1, t), "({x0}, {y0}, {x1}, {y1}) under {t:?}");
            }
        }
    }
}
