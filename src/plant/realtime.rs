//! Real-time scheduling for the threads that keep pace with a device (opt-in: `--realtime`,
//! `plant.realtime`): `SCHED_FIFO` for the calling thread and a lock on the process's memory,
//! so that a loaded host neither preempts the serial reader and the sampling loop nor pages
//! them out. Each request says plainly why the system refused it; the caller reports that
//! and carries on at normal priority.

/// `SCHED_FIFO` priority of the serial reader thread (1…99; above it run only the kernel's
/// own real-time threads and whatever the administrator put there).
pub const READER_PRIORITY: i32 = 20;
/// `SCHED_FIFO` priority of the sampling (control loop) thread: just below the reader, which
/// must get the bytes out of the OS buffer first.
pub const SAMPLER_PRIORITY: i32 = 19;
/// `SCHED_FIFO` priority of the emulator's device loop (`ppybench emulate --realtime`).
pub const DEVICE_PRIORITY: i32 = 21;

/// Run the calling thread under `SCHED_FIFO` at `priority`.
#[cfg(unix)]
#[allow(unsafe_code)] // libc's sched_setscheduler
pub fn fifo(priority: i32) -> Result<(), String> {
    // SAFETY: plain libc calls on the calling thread with a valid, initialised parameter.
    let rc = unsafe {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param)
    };
    if rc == 0 {
        Ok(())
    } else {
        let err = std::io::Error::from_raw_os_error(rc);
        Err(format!(
            "SCHED_FIFO {priority} refused ({err}); it needs root, CAP_SYS_NICE or an rtprio \
             limit (`ulimit -r`, /etc/security/limits.conf)"
        ))
    }
}

/// Back to normal scheduling (`SCHED_OTHER`) for the calling thread. Threads inherit their
/// creator's policy: a real-time thread drops to normal before it starts helpers that compute
/// (a simulated plant's), which would otherwise hold whole cores at real-time priority.
#[cfg(unix)]
#[allow(unsafe_code)] // libc's pthread_setschedparam
pub fn normal() -> Result<(), String> {
    // SAFETY: as in `fifo`.
    let rc = unsafe {
        let param = libc::sched_param { sched_priority: 0 };
        libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "SCHED_OTHER refused ({})",
            std::io::Error::from_raw_os_error(rc)
        ))
    }
}

#[cfg(not(unix))]
pub fn normal() -> Result<(), String> {
    Ok(())
}

#[cfg(not(unix))]
pub fn fifo(priority: i32) -> Result<(), String> {
    Err(format!(
        "SCHED_FIFO {priority}: not available on this system"
    ))
}

/// Lock all present and future memory of the process (`mlockall`), when the locked-memory
/// limit allows all of it: under a finite limit, locking future allocations could make them
/// fail mid-run, so then nothing is locked and the limit is named.
#[cfg(unix)]
#[allow(unsafe_code)] // libc's getrlimit, geteuid, mlockall
pub fn lock_memory() -> Result<(), String> {
    // SAFETY: getrlimit writes into the struct we pass; geteuid and mlockall take no pointers.
    unsafe {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        let unlimited = libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) == 0
            && lim.rlim_cur == libc::RLIM_INFINITY;
        if !unlimited && libc::geteuid() != 0 {
            return Err(format!(
                "memory not locked: the locked-memory limit is {} KiB (`ulimit -l unlimited`, \
                 or memlock in /etc/security/limits.conf)",
                lim.rlim_cur / 1024
            ));
        }
        if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) != 0 {
            return Err(format!(
                "memory not locked: mlockall refused ({})",
                std::io::Error::last_os_error()
            ));
        }
    }
    Ok(())
}

#[cfg(not(unix))]
pub fn lock_memory() -> Result<(), String> {
    Err("memory not locked: not available on this system".into())
}
