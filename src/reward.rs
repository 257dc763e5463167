//! The reward functions of SPEC §5, each a pure function of the episode's distances
//! and counters, plus the ECS system that applies the configured one.

use crate::config::RewardFunc;
use crate::sim::{EpisodeState, Outcome, SimConfig};
use bevy::prelude::*;

/// Reward for success in every shaped function.
pub const R_SUCCESS: f32 = 100.0;
/// Reward for failure in every shaped function.
pub const R_FAILURE: f32 = -100.0;
/// `shaped_complex`'s raw range, mapped to [−1, 1].
pub const COMPLEX_R_MIN: f32 = -2.0;
/// See [`COMPLEX_R_MIN`].
pub const COMPLEX_R_MAX: f32 = 2.0;

/// How the step ended, as the reward sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Terminal {
    /// Neither success nor failure (a truncated last step counts here).
    None,
    /// The goal reached the target.
    Success,
    /// A body left the world.
    Failure,
}

impl Terminal {
    fn of(outcome: Option<Outcome>) -> Terminal {
        match outcome {
            Some(Outcome::Success) => Terminal::Success,
            Some(Outcome::Failure) => Terminal::Failure,
            _ => Terminal::None,
        }
    }
}

/// The reward of one step. Reads the distances in `s` (already measured for this step)
/// and updates the bests that `shaped_budget` and `shaped_complex` keep.
pub fn step_reward(func: RewardFunc, s: &mut EpisodeState, end: Terminal) -> f32 {
    let total = s.d_gg + s.d_gt;
    let shaped_end = match end {
        Terminal::Success => Some(R_SUCCESS),
        Terminal::Failure => Some(R_FAILURE),
        Terminal::None => None,
    };
    let r = match func {
        RewardFunc::Sparse => match end {
            Terminal::Success => 1.0,
            Terminal::Failure => -1.0,
            Terminal::None => 0.0,
        },
        RewardFunc::SparseStep => match end {
            Terminal::Success => 1.0,
            Terminal::Failure => -1.0,
            Terminal::None => -1.0,
        },
        RewardFunc::ShapedNaive => shaped_end.unwrap_or_else(|| {
            let fell = (s.d_gg < s.prev_d_gg) as u8 + (s.d_gt < s.prev_d_gt) as u8;
            match fell {
                2 => 2.0,
                1 => 1.0,
                _ => -1.0,
            }
        }),
        RewardFunc::ShapedBudget => shaped_end.unwrap_or_else(|| {
            if total < s.best_total {
                let init = if s.init_total > 0.0 { s.init_total } else { 1.0 };
                (s.best_total - total) * 100.0 / init
            } else {
                0.0
            }
        }),
        RewardFunc::ShapedComplex => shaped_end.unwrap_or_else(|| {
            let r = -0.33 - 0.5 * s.notmoving as f32 + 0.15 * (s.best_gg - s.d_gg) + 0.15 * (s.best_gt - s.d_gt);
            (2.0 * (r - COMPLEX_R_MIN) / (COMPLEX_R_MAX - COMPLEX_R_MIN) - 1.0).clamp(-1.0, 1.0)
        }),
    };
    s.best_total = s.best_total.min(total);
    s.best_gg = s.best_gg.min(s.d_gg);
    s.best_gt = s.best_gt.min(s.d_gt);
    r
}

/// Computes the step's reward with the configured function and adds it to the return.
pub fn compute_reward(config: Res<SimConfig>, mut episode: ResMut<EpisodeState>) {
    let end = Terminal::of(episode.outcome);
    let r = step_reward(config.env.reward_func, &mut episode, end);
    episode.reward = r;
    episode.episode_return += r;
}

/// Registers [`compute_reward`].
pub fn plugin(app: &mut App) {
    app.add_systems(crate::sim::StepEnd, compute_reward.in_set(crate::sim::SimSystems::Reward));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(prev: (f32, f32), now: (f32, f32), init: f32, best: (f32, f32, f32)) -> EpisodeState {
        EpisodeState {
            prev_d_gg: prev.0,
            prev_d_gt: prev.1,
            d_gg: now.0,
            d_gt: now.1,
            init_total: init,
            best_total: best.0,
            best_gg: best.1,
            best_gt: best.2,
            ..Default::default()
        }
    }

    #[test]
    fn sparse_and_sparse_step() {
        let mut s = state((10.0, 10.0), (9.0, 9.0), 20.0, (20.0, 10.0, 10.0));
        assert_eq!(step_reward(RewardFunc::Sparse, &mut s, Terminal::None), 0.0);
        assert_eq!(step_reward(RewardFunc::Sparse, &mut s, Terminal::Success), 1.0);
        assert_eq!(step_reward(RewardFunc::Sparse, &mut s, Terminal::Failure), -1.0);
        assert_eq!(step_reward(RewardFunc::SparseStep, &mut s, Terminal::None), -1.0);
        assert_eq!(step_reward(RewardFunc::SparseStep, &mut s, Terminal::Success), 1.0);
        assert_eq!(step_reward(RewardFunc::SparseStep, &mut s, Terminal::Failure), -1.0);
    }

    #[test]
    fn shaped_naive_counts_falling_distances() {
        let f = RewardFunc::ShapedNaive;
        assert_eq!(step_reward(f, &mut state((10.0, 10.0), (9.0, 9.0), 20.0, (20.0, 10.0, 10.0)), Terminal::None), 2.0);
        assert_eq!(step_reward(f, &mut state((10.0, 10.0), (9.0, 11.0), 20.0, (20.0, 10.0, 10.0)), Terminal::None), 1.0);
        assert_eq!(step_reward(f, &mut state((10.0, 10.0), (10.0, 10.0), 20.0, (20.0, 10.0, 10.0)), Terminal::None), -1.0);
        assert_eq!(step_reward(f, &mut state((10.0, 10.0), (9.0, 9.0), 20.0, (20.0, 10.0, 10.0)), Terminal::Success), 100.0);
        assert_eq!(step_reward(f, &mut state((10.0, 10.0), (9.0, 9.0), 20.0, (20.0, 10.0, 10.0)), Terminal::Failure), -100.0);
    }

    #[test]
    fn shaped_budget_pays_progress_on_the_best_once() {
        let f = RewardFunc::ShapedBudget;
        // init 200, best 180, now 150: (180 − 150) · 100 / 200 = 15.
        let mut s = state((100.0, 80.0), (90.0, 60.0), 200.0, (180.0, 100.0, 80.0));
        assert_eq!(step_reward(f, &mut s, Terminal::None), 15.0);
        assert_eq!(s.best_total, 150.0);
        // Going back up pays nothing, and the best stays.
        s.d_gg = 100.0;
        assert_eq!(step_reward(f, &mut s, Terminal::None), 0.0);
        assert_eq!(s.best_total, 150.0);
        assert_eq!(step_reward(f, &mut s, Terminal::Success), 100.0);
        assert_eq!(step_reward(f, &mut s, Terminal::Failure), -100.0);
    }

    #[test]
    fn shaped_complex_by_hand() {
        let f = RewardFunc::ShapedComplex;
        // r = −0.33 − 0 + 0.15·(10 − 8) + 0.15·(20 − 20) = −0.03 → 2·(1.97)/4 − 1 = −0.015.
        let mut s = state((10.0, 20.0), (8.0, 20.0), 30.0, (30.0, 10.0, 20.0));
        let r = step_reward(f, &mut s, Terminal::None);
        assert!((r - (-0.015)).abs() < 1e-6, "{r}");
        assert_eq!(s.best_gg, 8.0);
        // Idle for 3 steps: r = −0.33 − 1.5 = −1.83 → 2·0.17/4 − 1 = −0.915.
        let mut s = state((8.0, 20.0), (8.0, 20.0), 30.0, (28.0, 8.0, 20.0));
        s.notmoving = 3;
        let r = step_reward(f, &mut s, Terminal::None);
        assert!((r - (-0.915)).abs() < 1e-6, "{r}");
        // Clipped at −1 after long idling, and at +1 after a big leap.
        s.notmoving = 10;
        assert_eq!(step_reward(f, &mut s, Terminal::None), -1.0);
        let mut s = state((80.0, 80.0), (10.0, 10.0), 160.0, (80.0, 80.0, 80.0));
        assert_eq!(step_reward(f, &mut s, Terminal::None), 1.0);
        assert_eq!(step_reward(f, &mut s, Terminal::Success), 100.0);
    }
}
