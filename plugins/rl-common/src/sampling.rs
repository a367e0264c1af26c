//! Action choice from probabilities or values, with the plugin's own seeded stream (so runs are
//! reproducible and do not depend on libtorch's generator).
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Samples an index of `probs` (need not be normalised exactly).
pub fn sample(probs: &[f32], rng: &mut ChaCha8Rng) -> u32 {
    let total: f32 = probs.iter().sum();
    let mut u = rng.random::<f32>() * total;
    for (i, p) in probs.iter().enumerate() {
        if u < *p {
            return i as u32;
        }
        u -= p;
    }
    // Rounding left u at the top: the last action with positive probability.
    probs.iter().rposition(|p| *p > 0.0).unwrap_or(0) as u32
}

/// The index of the largest value (the first on ties).
pub fn argmax(values: &[f32]) -> u32 {
    let mut best = 0;
    for (i, v) in values.iter().enumerate() {
        if *v > values[best] {
            best = i;
        }
    }
    best as u32
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn sampling_follows_the_probabilities() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut counts = [0usize; 3];
        for _ in 0..30_000 {
            counts[sample(&[0.2, 0.0, 0.8], &mut rng) as usize] += 1;
        }
        assert_eq!(counts[1], 0);
        // 0.2 * 30000 = 6000, std sqrt(30000 * 0.16) = 69.
        assert!((counts[0] as i64 - 6000).abs() < 350, "{counts:?}");
        assert_eq!(argmax(&[1.0, 3.0, 3.0]), 1);
    }
}
