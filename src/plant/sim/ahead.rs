//! Values a plant will need in order, worked out ahead on a helper thread so that the sampling
//! core does not stop for them; if no thread can be started, they are worked out on demand.
//! Either way the same values come in the same order, so a run stays bit-identical.

use std::sync::mpsc;

/// A sequence of values, one per call, None once it has ended.
pub trait Produce: Clone + Send + 'static {
    type Item: Send + 'static;
    fn produce(&mut self) -> Option<Self::Item>;
}

/// The sequence of a [`Produce`], as an iterator.
pub enum Ahead<P: Produce> {
    Worker(mpsc::Receiver<P::Item>),
    Inline(P),
}

impl<P: Produce> Ahead<P> {
    /// Start a thread named `name` that keeps up to `depth` values ready. It stops when the
    /// sequence ends or the `Ahead` is dropped.
    pub fn start(name: &str, depth: usize, producer: P) -> Ahead<P> {
        let (tx, rx) = mpsc::sync_channel(depth);
        let mut worker = producer.clone();
        let spawned = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                while let Some(value) = worker.produce() {
                    if tx.send(value).is_err() {
                        return;
                    }
                }
            });
        match spawned {
            Ok(_) => Ahead::Worker(rx),
            Err(_) => Ahead::Inline(producer),
        }
    }
}

impl<P: Produce> Iterator for Ahead<P> {
    type Item = P::Item;

    /// The next value; None once the sequence has ended (or its thread died).
    fn next(&mut self) -> Option<P::Item> {
        match self {
            Ahead::Worker(rx) => rx.recv().ok(),
            Ahead::Inline(producer) => producer.produce(),
        }
    }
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
        let mut ahead = Ahead::start("test-ahead", 2, Count(0));
        assert!(matches!(ahead, Ahead::Worker(_)));
        for want in 1..=1000 {
            assert_eq!(ahead.next(), Some(want));
        }
        assert_eq!(ahead.next(), None);
        let mut inline = Ahead::Inline(Count(0));
        assert_eq!(inline.next(), Some(1));
    }
}
