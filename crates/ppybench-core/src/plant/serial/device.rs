//! The device side of protocol v1 as a pure state machine: frames and ticks in, frames out.
//!
//! This is the Rust twin of `firmware/ppy_protocol.c` (`ppy_device_*`): the same states, the
//! same answers, checked against the same scenario in `firmware/test/vectors.txt`. The
//! emulator wraps it with a pseudo-terminal, a pacer and a plant.
//!
//! Time is a free-running 32-bit µs counter that may wrap (as on a microcontroller); intervals
//! are taken as wrapping differences, and a "negative" one counts as zero. Sequence numbers
//! wrap too (after 2³² samples, 49.7 days at 1 kHz): they are compared as wrapping
//! differences (docs/protocol.md, "Sequence numbers and device time").

use super::protocol::{
    error_code, kind, status, Frame, Identity, SampleFrame, MAX_PERIOD_US, SILENCE_STOP_US,
    WATCHDOG_US,
};

/// `now − then` on a wrapping µs clock; 0 if `then` is (slightly) after `now`.
pub fn elapsed_us(now: u32, then: u32) -> u32 {
    let d = now.wrapping_sub(then);
    if (d as i32) < 0 {
        0
    } else {
        d
    }
}

#[derive(Debug, Clone)]
pub struct Device {
    id: Identity,
    period_us: u32,
    streaming: bool,
    seq: u32,
    t_us: u64,
    last_tick_us: u32,
    dac_uv: i32,
    clamped: bool,
    answered: bool,
    last_answer: u32,
    last_cmd_us: u32,
    wd_tripped: bool,
    rx_error: bool,
    /// A sample has been taken since START (sample 0 is not STALE and is at device time 0).
    ticked: bool,
}

impl Device {
    pub fn new(id: Identity) -> Device {
        Device {
            id,
            period_us: 0,
            streaming: false,
            seq: 0,
            t_us: 0,
            last_tick_us: 0,
            dac_uv: 0,
            clamped: false,
            answered: false,
            last_answer: 0,
            last_cmd_us: 0,
            wd_tripped: false,
            rx_error: false,
            ticked: false,
        }
    }

    pub fn identity(&self) -> &Identity {
        &self.id
    }

    /// The voltage the DAC must hold now, µV.
    pub fn dac_uv(&self) -> i32 {
        self.dac_uv
    }

    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// Configured sample period, µs (0 before CONFIGURE).
    pub fn period_us(&self) -> u32 {
        self.period_us
    }

    /// Sequence number the next sample will carry.
    pub fn next_seq(&self) -> u32 {
        self.seq
    }

    pub fn watchdog_tripped(&self) -> bool {
        self.wd_tripped
    }

    /// Set the sequence number of the next sample, as if that many ticks had passed unseen.
    /// For the shared vectors (the wrap of the sequence number) and the emulator's fault
    /// injection (a device that loses count); a real device never needs it.
    pub fn seek_seq(&mut self, seq: u32) {
        self.seq = seq;
    }

    fn error(code: u8, about: u8, detail: u32) -> Option<Frame> {
        Some(Frame::Error {
            code,
            about,
            detail,
        })
    }

    fn go_idle(&mut self) {
        self.streaming = false;
        self.dac_uv = 0;
        self.clamped = false;
        self.wd_tripped = false;
    }

    /// A frame that failed its CRC or framing: noted in the next sample's status.
    pub fn on_bad_frame(&mut self) {
        self.rx_error = true;
    }

    /// A frame whose CRC held but whose type or length is wrong.
    pub fn on_malformed(&mut self, kind: u8, len: usize) -> Option<Frame> {
        Device::error(error_code::BAD_FRAME, kind, len as u32)
    }

    /// A valid frame from the host; returns the answer to send, if any.
    pub fn on_frame(&mut self, now_us: u32, frame: &Frame) -> Option<Frame> {
        match *frame {
            Frame::Hello { .. } => {
                // A HELLO opens a new session: whatever ran before stops.
                self.go_idle();
                self.period_us = 0;
                Some(Frame::Id(self.id))
            }
            Frame::Configure { period_us } => {
                if self.streaming {
                    return Device::error(error_code::BUSY, kind::CONFIGURE, 0);
                }
                if period_us < self.id.min_period_us() || period_us > MAX_PERIOD_US {
                    return Device::error(error_code::BAD_RATE, kind::CONFIGURE, period_us);
                }
                self.period_us = period_us;
                Some(Frame::Ack {
                    of: kind::CONFIGURE,
                })
            }
            Frame::Start => {
                if self.streaming {
                    return Device::error(error_code::BUSY, kind::START, 0);
                }
                if self.period_us == 0 {
                    return Device::error(error_code::NOT_CONFIGURED, kind::START, 0);
                }
                self.go_idle();
                self.streaming = true;
                self.seq = 0;
                self.t_us = 0;
                self.ticked = false;
                self.answered = false;
                self.rx_error = false;
                self.last_cmd_us = now_us;
                Some(Frame::Ack { of: kind::START })
            }
            Frame::Stop => {
                self.go_idle();
                Some(Frame::Ack { of: kind::STOP })
            }
            Frame::SetVoltage { seq, v_uv } => {
                if !self.streaming {
                    return Device::error(error_code::NOT_STREAMING, kind::SET_VOLTAGE, seq);
                }
                // Wrapping comparisons: "not sent yet" is at or ahead of the next sequence number.
                if !self.ticked || seq.wrapping_sub(self.seq) as i32 >= 0 {
                    return Device::error(error_code::BAD_SEQUENCE, kind::SET_VOLTAGE, seq);
                }
                if self.answered && (seq.wrapping_sub(self.last_answer) as i32) < 0 {
                    // Overtaken by a newer answer: the newest command wins. An answer with the
                    // same sequence number as the one held replaces it (the host's exit 0 V).
                    return None;
                }
                let held = v_uv.clamp(self.id.v_min_uv, self.id.v_max_uv);
                self.dac_uv = held;
                self.clamped = held != v_uv;
                self.answered = true;
                self.last_answer = seq;
                self.last_cmd_us = now_us;
                self.wd_tripped = false;
                None
            }
            Frame::Heartbeat { nonce } => Some(Frame::HeartbeatEcho { nonce }),
            // A device frame, or (on a device without LOOP) a frame of §14: unknown here.
            Frame::Id(_)
            | Frame::Ack { .. }
            | Frame::Sample(_)
            | Frame::HeartbeatEcho { .. }
            | Frame::Error { .. }
            | Frame::Caps
            | Frame::LoopParam { .. }
            | Frame::LoopStart
            | Frame::LoopAck { .. }
            | Frame::LoopStatusQuery
            | Frame::CapsInfo(_)
            | Frame::LoopSample(_)
            | Frame::LoopSampleEst(..)
            | Frame::LoopStatus(_) => {
                let len = Frame::payload_len(frame.kind()).unwrap_or(0);
                Device::error(error_code::BAD_FRAME, frame.kind(), len as u32)
            }
        }
    }

    /// A fault the board detects (the sensor, the plant): stop streaming, drive 0 V and say
    /// why with a fatal ERROR (bit 7 of the code is set here).
    pub fn fault(&mut self, code: u8, detail: u32) -> Frame {
        self.go_idle();
        Frame::Error {
            code: code | 0x80,
            about: 0,
            detail,
        }
    }

    /// The watchdog; call it often (the firmware's main loop, the emulator's every wake-up).
    /// Returns a fatal ERROR when the host has been silent so long that streaming stops.
    pub fn service(&mut self, now_us: u32) -> Option<Frame> {
        if !self.streaming {
            return None;
        }
        let quiet = elapsed_us(now_us, self.last_cmd_us);
        if quiet >= SILENCE_STOP_US {
            self.go_idle();
            return Device::error(error_code::WATCHDOG_STOP, 0, quiet / 1000);
        }
        if quiet >= WATCHDOG_US {
            self.dac_uv = 0;
            self.clamped = false;
            self.wd_tripped = true;
        }
        None
    }

    /// The sample instant: `y` is the sensor reading taken now. Returns the SAMPLE to send
    /// (or the fatal ERROR if the watchdog just stopped streaming); `None` when idle.
    pub fn tick(&mut self, now_us: u32, y: i32, overrange: bool) -> Option<Frame> {
        if let Some(stop) = self.service(now_us) {
            return Some(stop);
        }
        if !self.streaming {
            return None;
        }
        // Device time in 64 bits from the wrapping 32-bit clock: the sum of tick-to-tick
        // differences, each far below 2³¹ µs.
        let first = !self.ticked;
        if first {
            self.t_us = 0;
        } else {
            self.t_us += elapsed_us(now_us, self.last_tick_us) as u64;
        }
        self.ticked = true;
        self.last_tick_us = now_us;
        let mut st = 0u16;
        let answered_previous = self.answered && self.last_answer == self.seq.wrapping_sub(1);
        if !first && !answered_previous {
            st |= status::STALE;
        }
        if self.wd_tripped {
            st |= status::WATCHDOG;
        }
        if self.clamped {
            st |= status::CLAMPED;
        }
        if self.rx_error {
            st |= status::RX_ERROR;
            self.rx_error = false;
        }
        if overrange {
            st |= status::OVERRANGE;
        }
        let frame = Frame::Sample(SampleFrame {
            seq: self.seq,
            t_us: self.t_us,
            y,
            v_uv: self.dac_uv,
            status: st,
        });
        self.seq = self.seq.wrapping_add(1);
        Some(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn device() -> Device {
        Device::new(Identity {
            version: 1,
            firmware: [1, 0, 0],
            serial: Identity::serial_field("T"),
            max_rate_hz: 1000,
            v_min_uv: -1_000_000,
            v_max_uv: 1_000_000,
            y_pm_per_count: 1000,
        })
    }

    #[test]
    fn elapsed_handles_wrap_and_reordering() {
        assert_eq!(elapsed_us(5, u32::MAX - 4), 10);
        assert_eq!(elapsed_us(100, 200), 0);
    }

    #[test]
    fn watchdog_zeroes_then_stops() {
        let mut d = device();
        d.on_frame(0, &Frame::Hello { version: 1 });
        d.on_frame(0, &Frame::Configure { period_us: 1000 });
        d.on_frame(0, &Frame::Start);
        assert!(matches!(d.tick(0, 0, false), Some(Frame::Sample(_))));
        d.on_frame(
            500,
            &Frame::SetVoltage {
                seq: 0,
                v_uv: 2_000_000,
            },
        );
        assert_eq!(d.dac_uv(), 1_000_000, "clamped to the range");
        let Some(Frame::Sample(s)) = d.tick(1000, 0, false) else {
            panic!()
        };
        assert_eq!(s.status, status::CLAMPED);
        assert_eq!(d.service(100_499), None);
        assert_eq!(d.dac_uv(), 1_000_000);
        d.service(100_500);
        assert_eq!(d.dac_uv(), 0);
        assert!(d.watchdog_tripped());
        assert!(matches!(
            d.service(1_000_500),
            Some(Frame::Error {
                code: error_code::WATCHDOG_STOP,
                ..
            })
        ));
        assert!(!d.streaming());
        assert_eq!(d.tick(1_001_000, 0, false), None);
    }
}
