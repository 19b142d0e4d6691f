//! The device's ring of loop samples and its send cursor (docs/protocol.md §14.4): the last
//! `capacity` samples, sent from a cursor as far as the transmit room takes whole frames. The
//! cursor waits for room and never skips a sample the ring still holds; only a sample the
//! ring overwrites (the host away longer than the ring spans) is lost, and the host then
//! learns it from ERROR LOST.
//!
//! Sequence numbers wrap (§5.3): positions are wrapping differences from the oldest.

use super::protocol::Frame;

/// `a − b` as the wrapping difference of §5.3.
fn d(a: u32, b: u32) -> i32 {
    a.wrapping_sub(b) as i32
}

#[derive(Debug, Clone)]
pub struct Ring {
    /// Allocated once, at the capacity: a ring never grows.
    buf: Vec<Frame>,
    capacity: u32,
    /// Slot of the oldest sample held.
    start: usize,
    oldest: u32,
    /// The sequence number of the next sample to be pushed.
    next: u32,
    /// The next sample to send.
    cursor: u32,
}

impl Ring {
    /// A ring of `capacity` samples (at least 1).
    pub fn new(capacity: u32) -> Ring {
        let capacity = capacity.max(1);
        Ring {
            buf: Vec::with_capacity(capacity as usize),
            capacity,
            start: 0,
            oldest: 0,
            next: 0,
            cursor: 0,
        }
    }

    pub fn capacity(&self) -> u32 {
        self.capacity
    }

    /// Empty, the next sample numbered `seq`.
    pub fn clear(&mut self, seq: u32) {
        self.buf.clear();
        self.start = 0;
        self.oldest = seq;
        self.next = seq;
        self.cursor = seq;
    }

    /// The oldest sample held (== `next` when empty).
    pub fn oldest(&self) -> u32 {
        self.oldest
    }

    /// The sequence number the next pushed sample carries.
    pub fn next(&self) -> u32 {
        self.next
    }

    pub fn cursor(&self) -> u32 {
        self.cursor
    }

    pub fn len(&self) -> u32 {
        d(self.next, self.oldest) as u32
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn slot(&self, seq: u32) -> usize {
        (self.start + d(seq, self.oldest) as usize) % self.capacity as usize
    }

    /// Add the sample numbered `next`; a full ring overwrites its oldest (and a cursor that
    /// still pointed there moves on with it).
    pub fn push(&mut self, frame: Frame) {
        if (self.buf.len() as u32) < self.capacity {
            self.buf.push(frame);
        } else if self.len() == self.capacity {
            self.buf[self.start] = frame;
            self.start = (self.start + 1) % self.capacity as usize;
            self.oldest = self.oldest.wrapping_add(1);
        } else {
            // Forgotten slots (an acknowledged head) are reused first.
            let at = self.slot(self.next);
            self.buf[at] = frame;
        }
        self.next = self.next.wrapping_add(1);
        if d(self.cursor, self.oldest) < 0 {
            self.cursor = self.oldest;
        }
    }

    /// LOOP_ACK (next, 0): the host holds every sample before `next`; those it has been sent
    /// may be forgotten (never beyond the cursor: the host cannot hold what was not sent).
    pub fn forget_before(&mut self, next: u32) {
        let to = if d(next, self.cursor) > 0 {
            self.cursor
        } else {
            next
        };
        let n = d(to, self.oldest);
        if n > 0 {
            self.start = (self.start + n as usize) % self.capacity as usize;
            self.oldest = to;
        }
    }

    /// LOOP_ACK (next, 1): send again from `next`. `Err(oldest)` when the ring no longer holds
    /// it: the cursor is then at the oldest sample held (ERROR LOST names it). A `next` beyond
    /// the newest sample moves the cursor to the end (nothing is to be sent again).
    pub fn rewind(&mut self, next: u32) -> Result<(), u32> {
        if d(next, self.oldest) < 0 {
            self.cursor = self.oldest;
            return Err(self.oldest);
        }
        self.cursor = if d(next, self.next) > 0 {
            self.next
        } else {
            next
        };
        Ok(())
    }

    /// The frames from the cursor on that fit `room` bytes on the wire, whole, in order; the
    /// cursor moves past them.
    pub fn take(&mut self, mut room: usize, out: &mut Vec<Frame>) {
        while self.cursor != self.next {
            let f = self.buf[self.slot(self.cursor)];
            let len = f.wire_len();
            if len > room {
                break;
            }
            room -= len;
            out.push(f);
            self.cursor = self.cursor.wrapping_add(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::serial::protocol::SampleFrame;

    fn sample(seq: u32) -> Frame {
        Frame::LoopSample(SampleFrame {
            seq,
            t_us: u64::from(seq) * 1000,
            y: seq as i32,
            v_uv: 0,
            status: 0,
        })
    }

    fn seqs(frames: &[Frame]) -> Vec<u32> {
        frames
            .iter()
            .map(|f| match f {
                Frame::LoopSample(s) => s.seq,
                _ => unreachable!(),
            })
            .collect()
    }

    #[test]
    fn the_cursor_waits_for_room_and_skips_nothing() {
        let mut r = Ring::new(8);
        r.clear(0);
        for s in 0..5 {
            r.push(sample(s));
        }
        let mut out = Vec::new();
        r.take(29 * 2 + 28, &mut out);
        assert_eq!(seqs(&out), [0, 1], "only whole frames");
        r.take(0, &mut out);
        assert_eq!(r.cursor(), 2);
        r.take(usize::MAX, &mut out);
        assert_eq!(seqs(&out), [0, 1, 2, 3, 4]);
    }

    #[test]
    fn a_full_ring_overwrites_its_oldest_and_the_cursor_follows() {
        let mut r = Ring::new(4);
        r.clear(u32::MAX - 1);
        for k in 0..6u32 {
            r.push(sample((u32::MAX - 1).wrapping_add(k)));
        }
        assert_eq!((r.oldest(), r.next(), r.len()), (0, 4, 4));
        let mut out = Vec::new();
        r.take(usize::MAX, &mut out);
        assert_eq!(seqs(&out), [0, 1, 2, 3]);
        assert_eq!(r.rewind(u32::MAX), Err(0));
        assert_eq!(r.cursor(), 0);
        assert_eq!(r.rewind(2), Ok(()));
        out.clear();
        r.take(usize::MAX, &mut out);
        assert_eq!(seqs(&out), [2, 3]);
    }

    #[test]
    fn acknowledged_samples_are_forgotten_and_their_slots_reused() {
        let mut r = Ring::new(4);
        r.clear(0);
        for s in 0..3 {
            r.push(sample(s));
        }
        let mut out = Vec::new();
        r.take(29, &mut out);
        // Acknowledging beyond what was sent forgets only up to the cursor.
        r.forget_before(3);
        assert_eq!((r.oldest(), r.len()), (1, 2));
        for s in 3..6 {
            r.push(sample(s));
        }
        assert_eq!((r.oldest(), r.len()), (2, 4));
        out.clear();
        r.take(usize::MAX, &mut out);
        assert_eq!(seqs(&out), [2, 3, 4, 5]);
        assert_eq!(r.rewind(9), Ok(()));
        assert_eq!(r.cursor(), 6);
    }
}
