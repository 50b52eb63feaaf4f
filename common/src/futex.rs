//! Bare futex calls on a 32-bit word, shared (not private), so that the two sides may be
//! threads or processes mapping the same memory.

use std::sync::atomic::AtomicU32;
use std::time::Duration;

/// Sleeps in the kernel while `word` is `value`, at most `timeout`. A wake-up, a changed
/// word, a signal and the timeout all return alike: the caller looks at the word again.
#[unsafe(link_section = ".text.hot.vtolflock")]
pub fn wait(word: &AtomicU32, value: u32, timeout: Duration) {
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i64::MAX as u64) as libc::time_t,
        tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
    };
    // SAFETY: FUTEX_WAIT on a valid, aligned u32 with a valid relative timeout; the kernel
    // only reads the word.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            value,
            &ts as *const libc::timespec,
            std::ptr::null::<u32>(),
            0,
        );
    }
}

/// Wakes one waiter sleeping on `word`.
#[unsafe(link_section = ".text.hot.vtolflock")]
pub fn wake_one(word: &AtomicU32) {
    wake(word, 1);
}

/// Wakes every waiter sleeping on `word`, in one syscall.
#[unsafe(link_section = ".text.hot.vtolflock")]
pub fn wake_all(word: &AtomicU32) {
    wake(word, i32::MAX);
}

fn wake(word: &AtomicU32, count: i32) {
    // SAFETY: FUTEX_WAKE on a valid, aligned u32; it does not touch the word.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            count,
            std::ptr::null::<libc::timespec>(),
            std::ptr::null::<u32>(),
            0,
        );
    }
}
