//! Observation capture (SPEC §4): the scene rasterised without anti-aliasing by BGE's span
//! filler ([`raster`]) straight into the 84 × 84 frame (agent-centric or fixed), gray or RGB,
//! stacked channel-first; plus the full 800 × 800 RGB frame on request.

pub mod raster;

pub use raster::{Frame, Layout, Scene, SceneBox, Shape, View, render_rgb, render_with, shapes};

use crate::sim::control::pose;
use crate::sim::{Clutter, EpisodeParams, GoalObject, Gripper, HalfExtents, ResetEnd, SimConfig, SimSystems, StepEnd, Target};
use bevy::ecs::system::SystemState;
use bevy::prelude::*;

/// Side of an observation frame, px.
pub const OBS_SIZE: usize = 84;

/// Gray level of an RGB colour: `(299 R + 587 G + 114 B + 500) div 1000`.
pub fn gray(rgb: [u8; 3]) -> u8 {
    ((299 * rgb[0] as u32 + 587 * rgb[1] as u32 + 114 * rgb[2] as u32 + 500) / 1000) as u8
}

/// The stacked observation, `uint8 [history × channels, 84, 84]`, oldest frame first.
///
/// The stack is a window sliding over a buffer of [`ObsStack::SPAN`] × history frames: a
/// new frame is rendered straight into the slot after the window, which then moves on by
/// one frame, so the observation stays one contiguous slice without shifting the stack on
/// every step. Only when the window reaches the buffer's end are its frames moved back to
/// the front (the window's history frames, once every (SPAN − 1) × history steps).
#[derive(Resource, Debug, Clone)]
pub struct ObsStack {
    /// Frames in the stack.
    pub history: usize,
    /// Channels per frame (1 gray, 3 RGB).
    pub channels: usize,
    /// Whether frames are rendered at all (false: state-only use, the stack stays as it is).
    pub pixels: bool,
    /// The frames; the observation is `buf[start .. start + history × frame]`.
    buf: Vec<u8>,
    start: usize,
}

impl ObsStack {
    /// The buffer holds this many stacks' worth of frames.
    pub const SPAN: usize = 4;

    /// An all-zero stack.
    pub fn new(history: usize, channels: usize) -> Self {
        let n = OBS_SIZE * OBS_SIZE * channels;
        ObsStack { history, channels, pixels: true, buf: vec![0; n * history * Self::SPAN], start: 0 }
    }
    /// The shape `[history × channels, 84, 84]`.
    pub fn shape(&self) -> [usize; 3] {
        [self.history * self.channels, OBS_SIZE, OBS_SIZE]
    }
    fn frame_len(&self) -> usize {
        OBS_SIZE * OBS_SIZE * self.channels
    }
    /// The observation, oldest frame first.
    pub fn data(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.history * self.frame_len()]
    }
    /// The slot the next frame is drawn into (just after the window), making room first.
    fn next_slot(&mut self) -> &mut [u8] {
        let (n, h) = (self.frame_len(), self.history);
        if self.start + (h + 1) * n > self.buf.len() {
            // The window goes back to the front of the buffer.
            self.buf.copy_within(self.start..self.start + h * n, 0);
            self.start = 0;
        }
        let at = self.start + h * n;
        &mut self.buf[at..at + n]
    }
    /// Drops the oldest frame: the one drawn into [`ObsStack::next_slot`] is the newest.
    fn push(&mut self) {
        self.start += self.frame_len();
    }
    /// Fills every slot with the frame drawn into [`ObsStack::next_slot`].
    fn fill(&mut self) {
        let (n, h) = (self.frame_len(), self.history);
        let at = self.start + h * n;
        self.buf.copy_within(at..at + n, 0);
        for k in 1..h {
            self.buf.copy_within(0..n, k * n);
        }
        self.start = 0;
    }
    /// Replaces the observation (oldest frame first, as [`ObsStack::data`] gives it): a
    /// loaded state's frame stack. `false`, and nothing changes, for a stack of another size.
    pub fn set_data(&mut self, data: &[u8]) -> bool {
        let n = self.history * self.frame_len();
        if data.len() != n {
            return false;
        }
        self.buf[self.start..self.start + n].copy_from_slice(data);
        true
    }
    /// The newest frame.
    pub fn newest(&self) -> &[u8] {
        let d = self.data();
        &d[d.len() - self.frame_len()..]
    }
}

/// Stacked frame `frame` of an observation as an interleaved image: gray as it is, RGB
/// gathered from its three planes.
pub fn frame_image(obs: &[u8], frame: usize, channels: usize) -> Vec<u8> {
    let n = OBS_SIZE * OBS_SIZE;
    let base = frame * channels * n;
    if channels == 1 { obs[base..base + n].to_vec() } else { (0..n).flat_map(|i| [obs[base + i], obs[base + n + i], obs[base + 2 * n + i]]).collect() }
}

/// Renders the observation frame of `scene` into `out` (`channels × 84 × 84`, planar),
/// straight into its planes.
pub fn observe(scene: &Scene, transpose: bool, grayscale: bool, out: &mut [u8]) {
    let view = if transpose { View::agent(scene.gripper) } else { View::Fixed };
    if grayscale {
        // Every shape is a solid, unblended fill, so drawing each in its gray level
        // gives the pixels `gray` would make of the coloured frame, bit for bit.
        let mut frame = Frame { data: out, side: OBS_SIZE, layout: Layout::Planar(1) };
        render_with(&mut frame, scene, view, &scene.palette.map(|c| [gray(c); 3]));
    } else {
        render_rgb(&mut Frame { data: out, side: OBS_SIZE, layout: Layout::Planar(3) }, scene, view);
    }
}

/// A square RGB frame of `side` px of a scene, row-major (`[side, side, 3]`).
pub fn rgb_frame(scene: &Scene, view: View, side: usize) -> Vec<u8> {
    let mut data = vec![0; Frame::len(side, Layout::Rgb)];
    render_rgb(&mut Frame { data: &mut data, side, layout: Layout::Rgb }, scene, view);
    data
}

/// The full 800 × 800 RGB frame of a scene in the fixed world view (Gymnasium's `rgb_array`),
/// `[800, 800, 3]` row-major.
pub fn full_frame(scene: &Scene) -> Vec<u8> {
    rgb_frame(scene, View::Fixed, crate::WORLD_SIZE as usize)
}

/// A `w × h` RGB image (row-major triples) as PNG bytes.
pub fn png_rgb(w: usize, h: usize, rgb: &[u8]) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(out)
}

/// A `w × h` gray (`channels` 1) or RGB (3) image as RGB, each pixel repeated into a
/// `scale × scale` block (nearest neighbour: observation frames stay sharp).
pub fn upscale_rgb(w: usize, h: usize, channels: usize, data: &[u8], scale: u32) -> Vec<u8> {
    let s = scale.max(1) as usize;
    let (ws, hs) = (w * s, h * s);
    let mut out = vec![0u8; ws * hs * 3];
    for (y, row) in out.chunks_exact_mut(ws * 3).enumerate() {
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            let i = (y / s) * w + x / s;
            px.copy_from_slice(&if channels == 1 { [data[i]; 3] } else { [data[3 * i], data[3 * i + 1], data[3 * i + 2]] });
        }
    }
    out
}

/// The scene as the ECS holds it at the end of a step (`None` before the first reset).
pub fn scene_of(world: &mut World) -> Option<Scene> {
    let mut state: SystemState<(
        Query<&Transform, With<Gripper>>,
        Query<&Transform, With<GoalObject>>,
        Query<(&Transform, &Target)>,
        Query<(&Transform, &HalfExtents, &Clutter)>,
        Option<Res<EpisodeParams>>,
    )> = SystemState::new(world);
    let (gripper, goal, target, clutter, params) = state.get(world).ok()?;
    let mut scene = Scene::default();
    fill_scene(gripper.iter().next()?, goal.iter().next()?, target.iter().next()?, &clutter, params.as_deref()?, &mut Vec::new(), &mut scene);
    Some(scene)
}

/// The scene as the ECS holds it, written into `out` (its clutter buffer reused; `scratch`
/// sorts the clutter by index).
fn fill_scene(
    gripper: &Transform,
    goal: &Transform,
    target: (&Transform, &Target),
    clutter: &Query<(&Transform, &HalfExtents, &Clutter)>,
    params: &EpisodeParams,
    scratch: &mut Vec<(usize, SceneBox)>,
    out: &mut Scene,
) {
    scratch.clear();
    scratch.extend(clutter.iter().map(|(t, h, c)| (c.index, SceneBox { pose: pose(t), half: h.0.into() })));
    scratch.sort_by_key(|(i, _)| *i);
    out.gripper = pose(gripper);
    out.goal = SceneBox { pose: pose(goal), half: [crate::sim::GOAL_HALF; 2] };
    out.target = [target.0.translation.x, target.0.translation.y];
    out.target_radius = target.1.radius;
    out.clutter.clear();
    out.clutter.extend(scratch.iter().map(|(_, b)| *b));
    out.palette = params.palette;
}

/// Renders the frame of the scene as it is now. At the end of a step (`RESET = false`) it
/// is pushed onto the stack; at the end of a reset (`RESET = true`) it fills every slot.
pub fn capture_observation<const RESET: bool>(
    config: Res<SimConfig>,
    params: Res<EpisodeParams>,
    mut stack: ResMut<ObsStack>,
    gripper: Single<&Transform, With<Gripper>>,
    goal: Single<&Transform, With<GoalObject>>,
    target: Single<(&Transform, &Target)>,
    clutter: Query<(&Transform, &HalfExtents, &Clutter)>,
    mut kept: ResMut<SceneBuffer>,
) {
    if !stack.pixels {
        return;
    }
    let SceneBuffer { scratch, scene } = &mut *kept;
    fill_scene(&gripper, &goal, *target, &clutter, &params, scratch, scene);
    let stack = &mut *stack;
    observe(scene, config.env.transpose, config.env.grayscale, stack.next_slot());
    if RESET { stack.fill() } else { stack.push() }
}

/// The scene of the frame being drawn, and the buffer that sorts its clutter: kept from
/// frame to frame so that capturing an observation allocates nothing.
#[derive(Resource, Default)]
pub struct SceneBuffer {
    scratch: Vec<(usize, SceneBox)>,
    scene: Scene,
}

/// Registers the observation systems.
pub fn plugin(app: &mut App) {
    app.init_resource::<SceneBuffer>();
    app.add_systems(StepEnd, capture_observation::<false>.in_set(SimSystems::Observe));
    app.add_systems(ResetEnd, capture_observation::<true>.in_set(SimSystems::Observe));
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn gray_levels_of_the_palette_are_distinct() {
        let p = crate::sim::Palette::default();
        let levels = [gray(p.background), gray(p.target), gray(p.goal), gray(p.clutter), gray(p.gripper), gray(p.border)];
        assert_eq!(levels, [255, 226, 117, 29, 76, 0]);
    }

    #[test]
    fn stack_shifts_oldest_first() {
        let mut s = ObsStack::new(3, 1);
        s.next_slot().fill(1);
        s.fill();
        s.next_slot().fill(2);
        s.push();
        let n = OBS_SIZE * OBS_SIZE;
        assert_eq!(s.data()[0], 1);
        assert_eq!(s.data()[n], 1);
        assert_eq!(s.data()[2 * n], 2);
        assert_eq!(s.newest()[0], 2);
    }

    #[test]
    fn the_window_is_the_last_frames_pushed_across_wraps() {
        // Against a plain shifted stack, over many wraps of the buffer, with fills between.
        for (h, c) in [(1, 1), (2, 3), (4, 1), (5, 1)] {
            let mut s = ObsStack::new(h, c);
            let n = OBS_SIZE * OBS_SIZE * c;
            let mut want = vec![0u8; n * h];
            for k in 0..100u32 {
                let v = (k % 251) as u8;
                s.next_slot().iter_mut().enumerate().for_each(|(i, b)| *b = v ^ (i % 7) as u8);
                let frame: Vec<u8> = (0..n).map(|i| v ^ (i % 7) as u8).collect();
                if k % 37 == 0 {
                    s.fill();
                    want = frame.repeat(h);
                } else {
                    s.push();
                    want.drain(..n);
                    want.extend_from_slice(&frame);
                }
                assert_eq!(s.data(), &want[..], "history {h}, channels {c}, step {k}");
            }
        }
    }
}
