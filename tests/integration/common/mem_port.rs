//! An in-memory serial port: the `serialport::SerialPort` a `SerialPlant` talks to, over a
//! device end the caller models ([`DeviceEnd`]), with a read that waits for the device's bytes
//! up to the port's timeout as a real port's does. The serial property tests use it
//! (`properties/serial.rs`), and so does the instruction-count bench (`benches/serial_gate.rs`,
//! which includes this file by path).
#![allow(dead_code)]

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// The device's end of the link.
pub trait DeviceEnd: Send + 'static {
    /// What the device has queued for the host.
    fn to_host(&mut self) -> &mut VecDeque<u8>;
    /// What the host wrote, as it comes.
    fn on_host_bytes(&mut self, bytes: &[u8]);
    /// Whether the link has hung up: once its queue is read, a read returns 0 bytes.
    fn hung_up(&self) -> bool {
        false
    }
}

/// The host's end: clones share the link (the driver reads on one thread, writes on another).
pub struct MemPort<L> {
    pub link: Arc<(Mutex<L>, Condvar)>,
    pub timeout: Duration,
}

impl<L> Clone for MemPort<L> {
    fn clone(&self) -> Self {
        MemPort {
            link: self.link.clone(),
            timeout: self.timeout,
        }
    }
}

impl<L: DeviceEnd> MemPort<L> {
    /// A port on `end`, with a 50-ms read timeout.
    pub fn new(end: L) -> MemPort<L> {
        MemPort {
            link: Arc::new((Mutex::new(end), Condvar::new())),
            timeout: Duration::from_millis(50),
        }
    }
}

impl<L: DeviceEnd> Read for MemPort<L> {
    /// What the device has queued; else wait for it up to the port's timeout (the driver's
    /// reader uses a short one to notice its stop flag), as a serial port does.
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let (lock, cv) = &*self.link;
        let mut link = lock.lock().unwrap();
        let until = Instant::now() + self.timeout;
        loop {
            let queued = link.to_host();
            if !queued.is_empty() {
                let n = buf.len().min(queued.len());
                for (d, s) in buf.iter_mut().zip(queued.drain(..n)) {
                    *d = s;
                }
                return Ok(n);
            }
            if link.hung_up() {
                return Ok(0);
            }
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(std::io::ErrorKind::TimedOut.into());
            }
            link = cv.wait_timeout(link, left).unwrap().0;
        }
    }
}

impl<L: DeviceEnd> Write for MemPort<L> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let (lock, cv) = &*self.link;
        lock.lock().unwrap().on_host_bytes(buf);
        cv.notify_all();
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<L: DeviceEnd> serialport::SerialPort for MemPort<L> {
    fn name(&self) -> Option<String> {
        Some("mem".into())
    }
    fn baud_rate(&self) -> serialport::Result<u32> {
        Ok(115_200)
    }
    fn data_bits(&self) -> serialport::Result<serialport::DataBits> {
        Ok(serialport::DataBits::Eight)
    }
    fn flow_control(&self) -> serialport::Result<serialport::FlowControl> {
        Ok(serialport::FlowControl::None)
    }
    fn parity(&self) -> serialport::Result<serialport::Parity> {
        Ok(serialport::Parity::None)
    }
    fn stop_bits(&self) -> serialport::Result<serialport::StopBits> {
        Ok(serialport::StopBits::One)
    }
    fn timeout(&self) -> Duration {
        self.timeout
    }
    fn set_baud_rate(&mut self, _: u32) -> serialport::Result<()> {
        Ok(())
    }
    fn set_data_bits(&mut self, _: serialport::DataBits) -> serialport::Result<()> {
        Ok(())
    }
    fn set_flow_control(&mut self, _: serialport::FlowControl) -> serialport::Result<()> {
        Ok(())
    }
    fn set_parity(&mut self, _: serialport::Parity) -> serialport::Result<()> {
        Ok(())
    }
    fn set_stop_bits(&mut self, _: serialport::StopBits) -> serialport::Result<()> {
        Ok(())
    }
    fn set_timeout(&mut self, timeout: Duration) -> serialport::Result<()> {
        self.timeout = timeout;
        Ok(())
    }
    fn write_request_to_send(&mut self, _: bool) -> serialport::Result<()> {
        Ok(())
    }
    fn write_data_terminal_ready(&mut self, _: bool) -> serialport::Result<()> {
        Ok(())
    }
    fn read_clear_to_send(&mut self) -> serialport::Result<bool> {
        Ok(true)
    }
    fn read_data_set_ready(&mut self) -> serialport::Result<bool> {
        Ok(true)
    }
    fn read_ring_indicator(&mut self) -> serialport::Result<bool> {
        Ok(false)
    }
    fn read_carrier_detect(&mut self) -> serialport::Result<bool> {
        Ok(true)
    }
    fn bytes_to_read(&self) -> serialport::Result<u32> {
        Ok(self.link.0.lock().unwrap().to_host().len() as u32)
    }
    fn bytes_to_write(&self) -> serialport::Result<u32> {
        Ok(0)
    }
    fn clear(&self, _: serialport::ClearBuffer) -> serialport::Result<()> {
        Ok(())
    }
    fn try_clone(&self) -> serialport::Result<Box<dyn serialport::SerialPort>> {
        Ok(Box::new(self.clone()))
    }
    fn set_break(&self) -> serialport::Result<()> {
        Ok(())
    }
    fn clear_break(&self) -> serialport::Result<()> {
        Ok(())
    }
}
