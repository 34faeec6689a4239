//! Deterministic random-number streams, one per subsystem (§7).
//!
//! Every random process of the simulator (clouds, climate noise, each sensor's noise, actuator
//! effects, harvest events, faults) draws from its own `ChaCha8Rng`, derived from one user seed
//! and a fixed stream id: the 32-byte key comes from the seed, the ChaCha stream (nonce) is the
//! stream id, so streams never overlap and adding draws to one stream never shifts another.
//! Invariant: the same (seed, stream) always yields the same sequence, whatever else runs.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The subsystems that draw random numbers. Each maps to a distinct, stable stream id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stream {
    /// Cloud / clear-sky-index process (§8.4).
    Clouds,
    /// Air temperature, humidity and wind noise (§8.5).
    Climate,
    /// Shared sensor stream (for sensor effects that are not per instrument).
    Sensors,
    /// Actuator randomness.
    Actuators,
    /// Operating events (harvest schedule draws, §11.4).
    Events,
    /// Fault injection.
    Faults,
    /// One field instrument, by index (see `sensors::Channel::index`): every sensor has its own
    /// stream so that its noise sequence is independent of the others.
    Sensor(u16),
    /// The offset drift of one field instrument, by index (separate from its noise so that
    /// enabling drift does not change the noise sequence).
    SensorDrift(u16),
}

impl Stream {
    /// The stable ChaCha stream number of this subsystem.
    pub fn id(self) -> u64 {
        match self {
            Stream::Clouds => 1,
            Stream::Climate => 2,
            Stream::Sensors => 3,
            Stream::Actuators => 4,
            Stream::Events => 5,
            Stream::Faults => 6,
            Stream::Sensor(index) => 0x1_0000 + u64::from(index),
            Stream::SensorDrift(index) => 0x2_0000 + u64::from(index),
        }
    }
}

/// The factory of per-subsystem random streams for one simulation seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RngStreams {
    seed: u64,
}

impl RngStreams {
    /// Streams derived from `seed`.
    pub fn new(seed: u64) -> RngStreams {
        RngStreams { seed }
    }

    /// The seed these streams derive from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// A fresh generator positioned at the start of `stream`. Calling it twice returns two
    /// generators with identical sequences: take it once per consumer.
    pub fn stream(&self, stream: Stream) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(stream.id());
        rng
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    fn first_draws(streams: &RngStreams, stream: Stream) -> Vec<u64> {
        let mut rng = streams.stream(stream);
        (0..8).map(|_| rng.random::<u64>()).collect()
    }

    #[test]
    fn same_seed_and_stream_repeat() {
        let a = RngStreams::new(42);
        let b = RngStreams::new(42);
        for stream in [Stream::Clouds, Stream::Sensor(3), Stream::Events] {
            assert_eq!(first_draws(&a, stream), first_draws(&b, stream));
        }
    }

    #[test]
    fn streams_and_seeds_differ() {
        let a = RngStreams::new(42);
        let all = [
            Stream::Clouds,
            Stream::Climate,
            Stream::Sensors,
            Stream::Actuators,
            Stream::Events,
            Stream::Faults,
            Stream::Sensor(0),
            Stream::Sensor(1),
            Stream::SensorDrift(0),
        ];
        let draws: Vec<Vec<u64>> = all.iter().map(|s| first_draws(&a, *s)).collect();
        for i in 0..draws.len() {
            for j in (i + 1)..draws.len() {
                assert_ne!(draws[i], draws[j], "{:?} vs {:?}", all[i], all[j]);
            }
        }
        assert_ne!(
            first_draws(&a, Stream::Clouds),
            first_draws(&RngStreams::new(43), Stream::Clouds)
        );
    }

    #[test]
    fn stream_ids_are_unique() {
        let ids: Vec<u64> = [
            Stream::Clouds,
            Stream::Climate,
            Stream::Sensors,
            Stream::Actuators,
            Stream::Events,
            Stream::Faults,
        ]
        .iter()
        .map(|s| s.id())
        .chain((0..64).map(|k| Stream::Sensor(k).id()))
        .chain((0..64).map(|k| Stream::SensorDrift(k).id()))
        .collect();
        let mut sorted = ids.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), ids.len());
    }
}
