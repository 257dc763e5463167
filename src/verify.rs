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
            if step.step as usize != i || state.step as usize != i {
                return Ok(Err(format!("episode {k}: message {i} is numbered step {} (state {}): a step is missing or repeated", step.step, state.step)));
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
                let a = step.action.with_context(|| format!("{file}: episode {k}: step {i} has no action"))?;
                let r = env.step(a as i64).map_err(|e| anyhow::anyhow!("{file}: episode {k}: step {i}: {e}"))?;
                if r.reward.to_bits() != step.reward.to_bits() || r.terminated != step.terminated || r.truncated != step.truncated {
                    return Ok(Err(format!(
                        "episode {k}: step {i}: reward/flags differ: recorded {} {}/{}, re-simulated {} {}/{}",
                        step.reward, step.terminated, step.truncated, r.reward, r.terminated, r.truncated
                    )));
                }
                ended = r.terminated || r.truncated;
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
            // Only the file's last episode can stop short, and only where the file does.
            if rec.truncated && n == last {
                checked.cut_off = Some((k, ep.steps.len() - 1));
                continue;
            }
            return Ok(Err(format!("episode {k}: the recording stops after step {} without the step that ends the episode", ep.steps.len() - 1)));
        }
        checked.episodes += 1;
    }
    Ok(Ok(checked))
}

