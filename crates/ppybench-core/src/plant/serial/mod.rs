//! The serial DAQ's pure parts: protocol v1 (`protocol`), the device side as a state machine
//! (`device`, the twin of `firmware/ppy_protocol.c`), the host's sequence, device-time and
//! missing-sample rules (`sequence`), a model plant for emulated devices and the link's
//! latency statistics. The host driver and the emulator, which open ports, are at
//! the edge (`ppybench::plant::serial`). The protocol is specified in docs/protocol.md.

pub mod device;
pub mod model_plant;
pub mod protocol;
pub mod ring;
pub mod sequence;

use std::time::Duration;

pub use model_plant::ModelPlant;

/// Latencies in 1 µs bins up to 10 ms (beyond: counted in the last bin, max kept exactly).
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    bins: Vec<u64>,
    count: u64,
    sum_us: u128,
    max_us: u64,
}

/// Percentiles of a [`LatencyHistogram`], µs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LatencyStats {
    pub count: u64,
    pub mean_us: f64,
    pub p50_us: u64,
    pub p99_us: u64,
    pub p999_us: u64,
    pub max_us: u64,
}

impl std::fmt::Display for LatencyStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "n = {}, mean {:.1} µs, p50 {} µs, p99 {} µs, p99.9 {} µs, max {} µs",
            self.count, self.mean_us, self.p50_us, self.p99_us, self.p999_us, self.max_us
        )
    }
}

const LATENCY_BINS: usize = 10_001;

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram::new()
    }
}

impl LatencyHistogram {
    pub fn new() -> LatencyHistogram {
        LatencyHistogram {
            bins: vec![0; LATENCY_BINS],
            count: 0,
            sum_us: 0,
            max_us: 0,
        }
    }

    pub fn record(&mut self, d: Duration) {
        let us = d.as_micros().min(u64::MAX as u128) as u64;
        self.bins[(us as usize).min(LATENCY_BINS - 1)] += 1;
        self.count += 1;
        self.sum_us += us as u128;
        self.max_us = self.max_us.max(us);
    }

    /// The smallest bin holding at least the fraction `q` of the records.
    pub fn quantile_us(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let want = ((q * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut seen = 0;
        for (us, &n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= want {
                return if us == LATENCY_BINS - 1 {
                    self.max_us
                } else {
                    us as u64
                };
            }
        }
        self.max_us
    }

    pub fn stats(&self) -> LatencyStats {
        LatencyStats {
            count: self.count,
            mean_us: if self.count == 0 {
                0.0
            } else {
                self.sum_us as f64 / self.count as f64
            },
            p50_us: self.quantile_us(0.5),
            p99_us: self.quantile_us(0.99),
            p999_us: self.quantile_us(0.999),
            max_us: self.max_us,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::new();
        for us in 1..=100u64 {
            h.record(Duration::from_micros(us));
        }
        h.record(Duration::from_millis(50));
        let s = h.stats();
        assert_eq!(s.count, 101);
        assert_eq!(s.p50_us, 51);
        assert_eq!(s.p99_us, 100);
        assert_eq!(s.max_us, 50_000);
        assert_eq!(h.quantile_us(1.0), 50_000);
    }
}
