//! Every random stream roadsense draws, derived from a config's seed in one place.
//!
//! A stream is ChaCha8 (rand_chacha) seeded from the config's `seed` with the stream number
//! of its [`Purpose`]; an indexed stream (an epoch, a run, a search trial) descends from it
//! one index at a time: the parent's first word XOR the index seeds the child. The
//! simulation's four streams (road tracks, sensor noise, speed noise) have no index and are
//! the ones the simulator always drew, so every road and every evaluation run is unchanged.
//!
//! The dataset plan (train/validation/test split, each run's seed and parameter draws, the
//! leaky window split) keeps its own SplitMix64 derivation, [`plan_splitmix64`] and the
//! functions beside it: the shipped checkpoints record the fingerprint of data planned so,
//! and a re-generated dataset must give those bytes for `train --resume` to accept it.

use rand::{Rng, SeedableRng};

use rand_chacha::ChaCha8Rng;

/// What a stream is for; its discriminant is the ChaCha stream number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Purpose {
    /// The left track's road profile.
    RoadLeft = 1,
    /// The right track's independent part.
    RoadRight = 2,
    /// The IMU chain's noise.
    SensorNoise = 3,
    /// The measured speed's noise.
    SpeedNoise = 4,
    /// The initial weights of a model.
    Init = 5,
    /// An epoch's order of training windows; index: the epoch.
    EpochShuffle = 6,
    /// An epoch's dropout masks; index: the epoch.
    Dropout = 7,
    /// Training-time sensor noise; indices: the draw (epoch, fit, validation), the run.
    Augment = 8,
    /// A search trial's hyper-parameters and training seed; index: the trial.
    Trial = 9,
}

/// The stream for `purpose` under `seed`, descended along `path` (outermost index first).
pub fn rng(seed: u64, purpose: Purpose, path: &[u64]) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(purpose as u64);
    for &index in path {
        let child = rng.next_u64() ^ index;
        rng = ChaCha8Rng::seed_from_u64(child);
        rng.set_stream(purpose as u64);
    }
    rng
}

/// SplitMix64 (Steele, Lea & Flood 2014), the dataset plan's mixer.
pub fn plan_splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A uniform draw in [0, 1) from the plan's state (53 bits).
pub fn plan_uniform(state: &mut u64) -> f64 {
    (plan_splitmix64(state) >> 11) as f64 / (1u64 << 53) as f64
}

/// The order in which a plan of `total` runs assigns splits: a Fisher–Yates shuffle of the
/// run indices.
pub fn plan_split_order(seed: u64, total: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..total).collect();
    let mut state = seed ^ 0x5151_5151;
    for i in (1..total).rev() {
        let j = (plan_splitmix64(&mut state) % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    order
}

/// Run `index`'s road seed and the state its parameter draws continue from.
pub fn plan_run_seed(seed: u64, index: usize) -> (u64, u64) {
    let mut state = seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ (index as u64);
    let run_seed = plan_splitmix64(&mut state);
    (run_seed, state)
}

/// A uniform draw in [0, 1) for the leaky window split of (run, window end).
pub fn plan_window_uniform(seed: u64, run: usize, end: usize) -> f64 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15 ^ ((run as u64) << 32) ^ end as u64;
    plan_uniform(&mut h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unindexed_stream_is_the_simulators_chacha_stream() {
        let mut want = ChaCha8Rng::seed_from_u64(42);
        want.set_stream(3);
        let mut got = rng(42, Purpose::SensorNoise, &[]);
        for _ in 0..8 {
            assert_eq!(got.next_u64(), want.next_u64());
        }
    }

    #[test]
    fn indices_and_purposes_give_different_streams() {
        let first = |p, path: &[u64]| rng(7, p, path).next_u64();
        let draws = [
            first(Purpose::EpochShuffle, &[0]),
            first(Purpose::EpochShuffle, &[1]),
            first(Purpose::Dropout, &[0]),
            first(Purpose::Augment, &[0, 1]),
            first(Purpose::Augment, &[1, 0]),
            first(Purpose::EpochShuffle, &[]),
        ];
        for i in 0..draws.len() {
            for j in 0..i {
                assert_ne!(draws[i], draws[j], "streams {i} and {j} coincide");
            }
        }
        assert_eq!(first(Purpose::Trial, &[3]), first(Purpose::Trial, &[3]));
    }

    /// SplitMix64's published first outputs for seed 0 (Vigna's reference `splitmix64.c`).
    #[test]
    fn splitmix64_gives_the_reference_sequence() {
        let mut s = 0u64;
        assert_eq!(plan_splitmix64(&mut s), 0xE220_A839_7B1D_CDAF);
        assert_eq!(plan_splitmix64(&mut s), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(plan_splitmix64(&mut s), 0x06C4_5D18_8009_454F);
    }
}
