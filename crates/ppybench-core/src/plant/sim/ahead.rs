//! Values a plant will need in order and that do not depend on the voltage (a drying
//! actuator's networks, sensor noise), worked out ahead on a helper thread so that the
//! sampling core does not stop for them; if no thread can be started, they are worked out on
//! demand. Either way the same values come in the same order, so a run stays bit-identical.

use std::panic::{self, AssertUnwindSafe};
use std::sync::mpsc;

use anyhow::{anyhow, bail, Result};

/// Where a plant works out what it needs ahead: on helper threads (the default: the sampling
/// core does not stop for it), or on demand on the sampling thread. A sweep that already runs
/// a point's loop on every core chooses the latter: there the helpers only take the CPU from
/// another point's loop and add their hand-off (32 4-h points on 2 cores: 31.3–32.9 s against
/// 33.2–36.8 s, 62–64 against 63–70 CPU-s, three interleaved rounds). The values, and so
/// every result, are the same either way.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum WorkAhead {
    #[default]
    OnHelperThreads,
    OnTheSamplingThread,
}

/// A sequence of values, one per call, None once it has ended.
pub trait Produce: Clone + Send + 'static {
    type Item: Send + 'static;
    fn produce(&mut self) -> Option<Self::Item>;
}

/// The sequence of a [`Produce`], as an iterator.
pub enum Ahead<P: Produce> {
    Worker {
        name: String,
        rx: mpsc::Receiver<Result<P::Item, String>>,
    },
    Inline(P),
}

impl<P: Produce> Ahead<P> {
    /// Start a thread named `name` that keeps up to `depth` values ready (where `work` says
    /// so; else the values are made on demand). It stops when the sequence ends, when the
    /// `Ahead` is dropped, or after passing on a panic of `producer`.
    pub fn start(name: &str, depth: usize, producer: P, work: WorkAhead) -> Ahead<P> {
        if work == WorkAhead::OnTheSamplingThread {
            return Ahead::Inline(producer);
        }
        let (tx, rx) = mpsc::sync_channel(depth);
        let mut worker = producer.clone();
        let spawned = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || loop {
                let value = match panic::catch_unwind(AssertUnwindSafe(|| worker.produce())) {
                    Ok(Some(value)) => Ok(value),
                    Ok(None) => return,
                    Err(payload) => Err(panic_message(payload.as_ref())),
                };
                let failed = value.is_err();
                if tx.send(value).is_err() || failed {
                    return;
                }
            });
        match spawned {
            Ok(_) => Ahead::Worker {
                name: name.into(),
                rx,
            },
            Err(_) => Ahead::Inline(producer),
        }
    }
}

impl<P: Produce> Iterator for Ahead<P> {
    type Item = Result<P::Item>;

    /// The next value; None once the sequence has ended. A panic of the producer on its thread
    /// comes back here as an error that names the thread and the panic.
    fn next(&mut self) -> Option<Result<P::Item>> {
        match self {
            Ahead::Worker { name, rx } => match rx.recv() {
                Ok(value) => {
                    Some(value.map_err(|why| anyhow!("helper thread '{name}' panicked: {why}")))
                }
                Err(_) => None,
            },
            Ahead::Inline(producer) => producer.produce().map(Ok),
        }
    }
}

/// The values of a producer of blocks, one at a time (the thread hands over a block at once,
/// not a value at a time).
pub struct Blocks<T, P: Produce<Item = Vec<T>>> {
    source: Ahead<P>,
    block: Vec<T>,
    pos: usize,
}

impl<T: Copy + Send + 'static, P: Produce<Item = Vec<T>>> Blocks<T, P> {
    /// As [`Ahead::start`]; `producer` returns a non-empty block per call.
    pub fn start(name: &str, depth: usize, producer: P, work: WorkAhead) -> Blocks<T, P> {
        Blocks {
            source: Ahead::start(name, depth, producer, work),
            block: Vec::new(),
            pos: 0,
        }
    }

    /// The next value; an error once the sequence has ended or its producer panicked.
    #[inline(always)]
    pub fn next_value(&mut self) -> Result<T> {
        if self.pos == self.block.len() {
            self.refill()?;
        }
        let x = self.block[self.pos];
        self.pos += 1;
        Ok(x)
    }

    #[cold]
    fn refill(&mut self) -> Result<()> {
        match self.source.next().transpose()? {
            Some(block) if !block.is_empty() => {
                self.block = block;
                self.pos = 0;
                Ok(())
            }
            _ => bail!("a helper thread's sequence ended early"),
        }
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone)]
    struct Count(u32);

    impl Produce for Count {
        type Item = u32;
        fn produce(&mut self) -> Option<u32> {
            self.0 += 1;
            (self.0 <= 1000).then_some(self.0)
        }
    }

    #[test]
    fn delivers_the_sequence_in_order_and_ends() {
        let ahead = Ahead::start("test-ahead", 2, Count(0), WorkAhead::OnHelperThreads);
        assert!(matches!(ahead, Ahead::Worker { .. }));
        let inline = Ahead::start("test-inline", 2, Count(0), WorkAhead::OnTheSamplingThread);
        assert!(matches!(inline, Ahead::Inline(_)));
        for mut values in [ahead, inline] {
            for want in 1..=1000 {
                assert_eq!(values.next().unwrap().unwrap(), want);
            }
            assert!(values.next().is_none());
        }
    }

    #[derive(Clone)]
    struct Fails;

    impl Produce for Fails {
        type Item = u32;
        fn produce(&mut self) -> Option<u32> {
            panic!("out of range");
        }
    }

    #[test]
    fn a_panic_on_the_thread_comes_back_as_an_error() {
        let mut ahead = Ahead::start("test-fails", 1, Fails, WorkAhead::OnHelperThreads);
        let err = ahead.next().unwrap().unwrap_err().to_string();
        assert!(
            err.contains("test-fails") && err.contains("out of range"),
            "{err}"
        );
        assert!(ahead.next().is_none());
    }
}
