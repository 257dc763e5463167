//! Re-simulation of a recording (`bge verify`): every recorded episode replayed from its
//! level, seed and actions and compared bit for bit with what the file says happened.

use crate::record::read::Recording;
use crate::env::Env;
use crate::level::Level;
use anyhow::Context;
use std::path::PathBuf;

/// What [`resimulate`] re-simulated.
#[derive(Debug, Default)]
pub struct Checked {
    /// Episodes re-simulated in full (from the reset to the step that ended them).
    pub episodes: usize,
    /// Agent steps re-simulated (rewards, flags and every body's pose and velocity).
    pub steps: usize,
    /// An episode the file's early end cut off: its index and the steps it has (those
    /// were re-simulated too).
    pub cut_off: Option<(u64, usize)>,
    /// The cut-off episode was stopped by its recorder (its header has no outcome), not by
    /// the file ending early.
    pub stopped: bool,
}

/// Re-simulates every episode of a recording from its level, seed and actions, every
/// recorded step of it. `Ok(Err(difference))` names the first difference, or the first
/// thing that keeps a step from being checked (no steps, steps without states, a gap in the
/// step numbers, an episode that stops before it ends in a complete file): it never says
/// "identical" about what it did not re-simulate.
pub fn resimulate(rec: &Recording) -> anyhow::Result<Result<Checked, String>> {
    let mut checked = Checked::default();
    let last = rec.episodes.len().saturating_sub(1);
    for (n, ep) in rec.episodes.iter().enumerate() {
        let h = &ep.header;
        let k = h.episode;
        if ep.steps.is_empty() {
            return Ok(Err(format!("episode {k}: no /bge/step and /bge/state messages: nothing to re-simulate")));
        }
        if ep.steps.len() != ep.states.len() {
            return Ok(Err(format!("episode {k}: {} /bge/step messages but {} /bge/state messages", ep.steps.len(), ep.states.len())));
        }
        for (i, (step, state)) in ep.steps.iter().zip(&ep.states).enumerate() {
            if step.record.step as usize != i || state.step as usize != i {
                return Ok(Err(format!("episode {k}: message {i} is numbered step {} (state {}): a step is missing or repeated", step.record.step, state.step)));
            }
        }
        let file = rec.path.display();
        let text = rec.attachments.get(&h.level_attachment).with_context(|| format!("{file}: episode {k}: the level attachment {} is missing", h.level_attachment))?;
        let mut level = Level::parse(text, &PathBuf::from(format!("{}#{}", rec.path.display(), h.level_attachment)))?;
        level.config = h.config.clone();
        let Some(seed) = h.seed else {
            return Ok(Err(format!("episode {k}: reset without a seed; it cannot be re-simulated")));
        };
        let mut env = Env::new(level).with_context(|| format!("{file}: episode {k}"))?;
        if let Some(c) = h.curriculum {
            env.set_curriculum_state(c);
        }
        env.reset(Some(seed)).map_err(|e| anyhow::anyhow!("{file}: episode {k}: reset: {e}"))?;
        let mut ended = false;
        for (i, (step, state)) in ep.steps.iter().zip(&ep.states).enumerate() {
            if ended {
                return Ok(Err(format!("episode {k}: step {i} is recorded after the step that ended the episode")));
            }
            if i > 0 {
                let a = step.record.action.with_context(|| format!("{file}: episode {k}: step {i} has no action"))?;
                let r = env.step(a as i64).map_err(|e| anyhow::anyhow!("{file}: episode {k}: step {i}: {e}"))?;
                // The whole record, bit for bit: reward, flags, distances, frames.
                if !r.record.same_bits(&step.record) {
                    let json = |r: &crate::sim::StepRecord| serde_json::to_string(r).unwrap_or_default();
                    return Ok(Err(format!(
                        "episode {k}: step {i}: the step record differs: recorded {}, re-simulated {}",
                        json(&step.record),
                        json(&r.record)
                    )));
                }
                ended = r.record.done();
                checked.steps += 1;
            }
            let now = env.body_states();
            if state.bodies.len() != now.len() {
                return Ok(Err(format!("episode {k}: step {i}: {} bodies recorded, {} re-simulated", state.bodies.len(), now.len())));
            }
            for (want, got) in state.bodies.iter().zip(&now) {
                let same = want.name == got.name
                    && want.pose.iter().zip(&got.pose).all(|(a, b)| a.to_bits() == b.to_bits())
                    && want.velocity.iter().zip(&got.velocity).all(|(a, b)| a.to_bits() == b.to_bits());
                if !same {
                    return Ok(Err(format!(
                        "episode {k}: step {i}: body `{}` differs: recorded pose {:?} velocity {:?}, re-simulated pose {:?} velocity {:?}",
                        want.name, want.pose, want.velocity, got.pose, got.velocity
                    )));
                }
            }
        }
        if !ended {
            // Only the file's last episode can stop short: where the file does, or where the
            // recorder stopped mid-episode and said so (no outcome: `bge play` quit).
            if n == last && (rec.truncated || h.outcome.is_none()) {
                checked.cut_off = Some((k, ep.steps.len() - 1));
                checked.stopped = !rec.truncated;
                continue;
            }
            return Ok(Err(format!("episode {k}: the recording stops after step {} without the step that ends the episode", ep.steps.len() - 1)));
        }
        checked.episodes += 1;
    }
    Ok(Ok(checked))
}

