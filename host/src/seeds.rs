//! Every random stream derives from one master seed.
//!
//! A stream is named by a tag and a few indices; [`derive`] mixes them with SplitMix64 so that
//! nearby inputs give unrelated seeds. Demand streams are keyed by (phase, episode, window) or
//! (group, rollout, window) only, never by anything a controller did, so two controllers run with
//! the same master seed see the same vehicles.

/// Stream tags. Changing one changes every result that uses it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// SUMO's `--seed` for an episode.
    Sumo = 1,
    /// Vehicle counts, departure times and speed factors of a window.
    Demand = 2,
    /// A plugin's initialisation.
    PluginInit = 3,
    /// A plugin's per-episode sampling.
    PluginEpisode = 4,
    /// The estimator's sampling (estimator issue).
    Estimator = 5,
    /// `host attack`: the search's candidates, and its episodes' seeds.
    Attack = 6,
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of stream `tag` at `indices` under `master`.
pub fn derive(master: u64, tag: Stream, indices: &[u64]) -> u64 {
    let mut h = splitmix(master ^ splitmix(tag as u64));
    for &i in indices {
        h = splitmix(h ^ splitmix(i.wrapping_add(0x632B_E59B_D9B4_E019)));
    }
    h
}

/// SUMO takes a seed in `0..2^31`.
pub fn sumo_seed(seed: u64) -> u32 {
    (seed >> 33) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_by_tag_index_and_order() {
        let a = derive(7, Stream::Demand, &[1, 2]);
        assert_eq!(a, derive(7, Stream::Demand, &[1, 2]));
        assert_ne!(a, derive(7, Stream::Demand, &[2, 1]));
        assert_ne!(a, derive(7, Stream::Sumo, &[1, 2]));
        assert_ne!(a, derive(8, Stream::Demand, &[1, 2]));
        assert_ne!(derive(7, Stream::Demand, &[0]), derive(7, Stream::Demand, &[]));
        assert!(sumo_seed(u64::MAX) < (1 << 31));
    }
}
