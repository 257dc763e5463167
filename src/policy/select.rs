//! How a policy's action is chosen from a model's outputs: greedy, sampled from the
//! softmax, or ε-greedy, every draw from the episode's own RNG.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// How actions are chosen from a model's outputs. Every draw uses the episode's RNG.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Selection {
    /// argmax (lowest index on ties).
    #[default]
    Greedy,
    /// A draw from softmax(logits).
    Sample,
    /// A uniformly random action with probability ε, else argmax.
    Epsilon(f32),
}

impl Selection {
    /// The selection `bge eval --sample` or `--epsilon E` asks for (neither: greedy).
    pub fn from_flags(sample: bool, epsilon: Option<f32>) -> Result<Selection, String> {
        match (sample, epsilon) {
            (true, Some(_)) => Err("--sample and --epsilon exclude each other".into()),
            (true, None) => Ok(Selection::Sample),
            (false, Some(e)) if (0.0..=1.0).contains(&e) => Ok(Selection::Epsilon(e)),
            (false, Some(e)) => Err(format!("--epsilon must lie in [0, 1], found {e}")),
            (false, None) => Ok(Selection::Greedy),
        }
    }

    /// The action this selection picks from one row of 4 logits or Q-values, drawing from
    /// the episode's `rng` where it is random.
    pub fn choose(self, row: &[f32], rng: &mut ChaCha8Rng) -> usize {
        match self {
            Selection::Greedy => argmax(row),
            Selection::Sample => sample_softmax(row, rng),
            Selection::Epsilon(e) => {
                if rng.random::<f32>() < e {
                    rng.random_range(0..4)
                } else {
                    argmax(row)
                }
            }
        }
    }
}

/// argmax, lowest index on ties.
pub fn argmax(xs: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x > xs[best] {
            best = i;
        }
    }
    best
}

/// A draw from softmax(logits).
pub fn sample_softmax(logits: &[f32], rng: &mut ChaCha8Rng) -> usize {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let w: Vec<f64> = logits.iter().map(|&l| ((l - m) as f64).exp()).collect();
    let total: f64 = w.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, wi) in w.iter().enumerate() {
        if u < *wi {
            return i;
        }
        u -= wi;
    }
    w.len() - 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn argmax_takes_the_first_of_ties() {
        assert_eq!(argmax(&[1.0, 3.0, 3.0, 0.0]), 1);
    }

    #[test]
    fn softmax_sampling_follows_the_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut counts = [0; 4];
        for _ in 0..4000 {
            counts[sample_softmax(&[0.0, (3.0f32).ln(), f32::NEG_INFINITY, 0.0], &mut rng)] += 1;
        }
        assert_eq!(counts[2], 0);
        assert!(counts[1] > 2 * counts[0] && counts[1] > 2 * counts[3], "{counts:?}");
    }
}
