//! How a run stops: the request a front end makes (keys, signals) through a [`StopFlag`], and
//! the [`StopReason`] the run ends with, in its summary and its log footer.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A request to stop a run early, shared between the loop and whoever asks (keys, signals).
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicUsize>);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopRequest {
    User = 1,
    Interrupt = 2,
    Terminate = 3,
    /// SIGQUIT (Ctrl-\\): by default it kills at once; here it stops like SIGTERM.
    Quit = 4,
    /// `ppybench stop RUN`, or the confirmed stop key of an attached screen.
    Request = 5,
}

impl StopFlag {
    pub fn request(&self, why: StopRequest) {
        // The first request wins: a SIGTERM after `q` still reports the quit.
        let _ = self
            .0
            .compare_exchange(0, why as usize, Ordering::SeqCst, Ordering::SeqCst);
    }

    pub fn requested(&self) -> Option<StopRequest> {
        match self.0.load(Ordering::Relaxed) {
            1 => Some(StopRequest::User),
            2 => Some(StopRequest::Interrupt),
            3 => Some(StopRequest::Terminate),
            4 => Some(StopRequest::Quit),
            5 => Some(StopRequest::Request),
            _ => None,
        }
    }

    /// The raw flag, for `signal_hook::flag::register_usize`.
    pub fn raw(&self) -> Arc<AtomicUsize> {
        self.0.clone()
    }
}

impl StopRequest {
    pub fn reason(self) -> &'static str {
        match self {
            StopRequest::User => "stopped by user",
            StopRequest::Interrupt => "interrupted (SIGINT)",
            StopRequest::Terminate => "terminated (SIGTERM)",
            StopRequest::Quit => "quit (SIGQUIT)",
            StopRequest::Request => "stopped by request",
        }
    }
}

/// Why a run ended. Written as text (the log footer's `stop_reason`, the summary JSON's
/// `stop_reason`); [`StopReason::parse`] reads any such text back to a reason that writes
/// the same text, so logs of every version replay with their own words.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StopReason {
    /// The run went to its planned end: `completed`.
    Completed,
    /// A key or a signal asked: `stopped by user`, `interrupted (SIGINT)`, ….
    Requested(StopRequest),
    /// The guard's budget of time above the warning level ran out: `safe stop: …`.
    SafeStop(String),
    /// The plant stopped the run (stall, hang-up, device error): `plant stopped: …`.
    PlantStopped(String),
    /// Any other error: `error: …`.
    Error(String),
    /// The log could not be written (disk full, a file size limit, an I/O error): the run
    /// stopped rather than drive the plant unrecorded. `log write failed: FILE: error…`.
    LogFailed(String),
    /// The log was closed without the runner's footer: `aborted`.
    Aborted,
    /// A reason, then commanding 0 V at shutdown failed: `…; shutdown failed: …`.
    ShutdownFailed {
        reason: Box<StopReason>,
        error: String,
    },
    /// A text this version does not write (an older log, a log without a footer).
    Other(String),
}

const COMPLETED: &str = "completed";
const ABORTED: &str = "aborted";
const SAFE_STOP: &str = "safe stop: ";
const PLANT_STOPPED: &str = "plant stopped: ";
const ERROR: &str = "error: ";
const LOG_FAILED: &str = "log write failed: ";
const SHUTDOWN_FAILED: &str = "; shutdown failed: ";

impl StopReason {
    /// True when the run went to its planned end.
    pub fn completed(&self) -> bool {
        matches!(self, StopReason::Completed)
    }

    /// The reason a text names (never fails: an unknown text is [`StopReason::Other`]).
    pub fn parse(text: &str) -> StopReason {
        if let Some((reason, error)) = text.split_once(SHUTDOWN_FAILED) {
            return StopReason::ShutdownFailed {
                reason: Box::new(StopReason::parse(reason)),
                error: error.into(),
            };
        }
        let requests = [
            StopRequest::User,
            StopRequest::Interrupt,
            StopRequest::Terminate,
            StopRequest::Quit,
            StopRequest::Request,
        ];
        if let Some(why) = requests.into_iter().find(|r| r.reason() == text) {
            return StopReason::Requested(why);
        }
        match text {
            COMPLETED => StopReason::Completed,
            ABORTED => StopReason::Aborted,
            _ => {
                if let Some(s) = text.strip_prefix(SAFE_STOP) {
                    StopReason::SafeStop(s.into())
                } else if let Some(s) = text.strip_prefix(PLANT_STOPPED) {
                    StopReason::PlantStopped(s.into())
                } else if let Some(s) = text.strip_prefix(ERROR) {
                    StopReason::Error(s.into())
                } else if let Some(s) = text.strip_prefix(LOG_FAILED) {
                    StopReason::LogFailed(s.into())
                } else {
                    StopReason::Other(text.into())
                }
            }
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::Completed => f.write_str(COMPLETED),
            StopReason::Requested(why) => f.write_str(why.reason()),
            StopReason::SafeStop(s) => write!(f, "{SAFE_STOP}{s}"),
            StopReason::PlantStopped(s) => write!(f, "{PLANT_STOPPED}{s}"),
            StopReason::Error(s) => write!(f, "{ERROR}{s}"),
            StopReason::LogFailed(s) => write!(f, "{LOG_FAILED}{s}"),
            StopReason::Aborted => f.write_str(ABORTED),
            StopReason::ShutdownFailed { reason, error } => {
                write!(f, "{reason}{SHUTDOWN_FAILED}{error}")
            }
            StopReason::Other(s) => f.write_str(s),
        }
    }
}

impl From<&str> for StopReason {
    fn from(text: &str) -> StopReason {
        StopReason::parse(text)
    }
}

impl Serialize for StopReason {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for StopReason {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<StopReason, D::Error> {
        Ok(StopReason::parse(&String::deserialize(d)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_text_reads_back_to_a_reason_that_writes_it() {
        for text in [
            "completed",
            "stopped by user",
            "interrupted (SIGINT)",
            "terminated (SIGTERM)",
            "stopped by request",
            "safe stop: 12.0 s above 1.5 V (budget 10 s)",
            "plant stopped: serial stall: no sample for 0.1 s",
            "error: cannot write log",
            "log write failed: out/rt.csv: File too large (os error 27)",
            "aborted",
            "completed; shutdown failed: port gone",
            "plant stopped: hang-up; shutdown failed: port gone",
            "done",
            "quit",
            "log ends without a footer (the run did not finish cleanly)",
            "",
        ] {
            let reason = StopReason::parse(text);
            assert_eq!(reason.to_string(), text);
            let json = serde_json::to_string(&reason).unwrap();
            assert_eq!(json, serde_json::to_string(text).unwrap());
            assert_eq!(serde_json::from_str::<StopReason>(&json).unwrap(), reason);
        }
    }

    #[test]
    fn only_completed_is_completed() {
        assert!(StopReason::parse("completed").completed());
        assert_eq!(StopReason::parse("completed"), StopReason::Completed);
        for text in [
            "completed; shutdown failed: port gone",
            "stopped by user",
            "done",
            "Completed",
        ] {
            assert!(!StopReason::parse(text).completed(), "{text}");
        }
        assert_eq!(
            StopReason::parse("interrupted (SIGINT)"),
            StopReason::Requested(StopRequest::Interrupt)
        );
        assert_eq!(
            StopReason::parse("safe stop: x"),
            StopReason::SafeStop("x".into())
        );
        assert_eq!(
            StopReason::parse("log write failed: x.csv: disk full"),
            StopReason::LogFailed("x.csv: disk full".into())
        );
    }
}
