//! A small shared mapping of a file of the run's own in `/dev/shm`, beside iceoryx2's
//! segments and under the same prefix, so the run's clean-up by prefix removes it too
//! ([`crate::run::RunId::remove_all`]). For memory that processes share outside iceoryx2:
//! the gang wake-ups' words ([`crate::gang`]), the sample table's rings ([`crate::table`])
//! and the bench's hand-off cell.

use std::io;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;

/// Whether [`ShmMap::open`] makes the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Creation {
    /// Make it; an existing one is an error.
    New,
    /// Open it; a missing one is an error.
    Existing,
    /// Open it, making it if it is not there (several openers in any order).
    Either,
}

/// The path of the run's file `name` in `/dev/shm`: the run's prefix, then `name`.
#[must_use]
pub fn path(run: &crate::run::RunId, name: &str) -> PathBuf {
    PathBuf::from(format!("/dev/shm/{}{name}", run.shm_prefix()))
}

/// `len` bytes of a file mapped shared and read-write; unmapped on drop (the file stays, for
/// the run's clean-up). A new file reads as zeros.
#[derive(Debug)]
pub struct ShmMap {
    ptr: NonNull<u8>,
    len: usize,
}

// SAFETY: shared memory that the users touch only through atomics; the mapping stays until
// drop, whichever thread drops it.
unsafe impl Send for ShmMap {}
// SAFETY: as above.
unsafe impl Sync for ShmMap {}

impl ShmMap {
    /// Opens (or makes, as `how` says) `path`, mode 0600, sized to `len` bytes, and maps it.
    ///
    /// # Errors
    /// The OS error of the open, the sizing or the mapping, with the path.
    pub fn open(path: &Path, len: usize, how: Creation) -> io::Result<Self> {
        use std::os::unix::fs::OpenOptionsExt;
        use std::os::unix::io::AsRawFd;
        let with_path = |e: io::Error| io::Error::new(e.kind(), format!("{}: {e}", path.display()));
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(how == Creation::New)
            .create(how == Creation::Either)
            .mode(0o600)
            .open(path)
            .map_err(with_path)?;
        if how == Creation::Existing {
            // Whoever made it sized it: a different size is another layout (another build,
            // or another agent count), and resizing a live file would cut it under its users.
            let size = file.metadata().map_err(with_path)?.len();
            if size != len as u64 {
                return Err(with_path(io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!("is {size} bytes, expected {len}"),
                )));
            }
        } else {
            // Every creator sets the same size: growing a new file, a no-op on an existing one.
            file.set_len(len as u64).map_err(with_path)?;
        }
        // SAFETY: a shared mapping of `len` bytes of a file just opened read-write and sized
        // to them; it outlives the descriptor, and is unmapped in Drop.
        let addr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if addr == libc::MAP_FAILED {
            return Err(with_path(io::Error::last_os_error()));
        }
        let ptr = NonNull::new(addr.cast::<u8>())
            .ok_or_else(|| with_path(io::Error::other("mapped at null")))?;
        Ok(Self { ptr, len })
    }

    /// The start of the mapping: page-aligned, `len` bytes.
    #[must_use]
    pub fn as_ptr(&self) -> *mut u8 {
        self.ptr.as_ptr()
    }
}

impl Drop for ShmMap {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `open`, of `len` bytes; every borrow of it is tied to
        // a reference to its owner.
        unsafe { libc::munmap(self.ptr.as_ptr().cast(), self.len) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::RunId;

    #[test]
    fn openers_share_the_bytes_and_each_creation_rule_holds() {
        let run = RunId::fresh();
        let p = path(&run, "test");
        assert!(p.starts_with("/dev/shm") && run.leftovers() == Vec::<PathBuf>::new());
        let missing = ShmMap::open(&p, 64, Creation::Existing).expect_err("not there yet");
        assert!(
            missing.to_string().contains(&p.display().to_string()),
            "{missing}"
        );
        let a = ShmMap::open(&p, 64, Creation::New).expect("new");
        assert!(ShmMap::open(&p, 64, Creation::New).is_err(), "made twice");
        let b = ShmMap::open(&p, 64, Creation::Existing).expect("existing");
        let c = ShmMap::open(&p, 64, Creation::Either).expect("either");
        // SAFETY: both map the same 64 bytes; plain byte writes and reads, one thread.
        unsafe {
            assert_eq!(*b.as_ptr().add(7), 0, "a new file reads as zeros");
            *a.as_ptr().add(7) = 42;
            assert_eq!(*c.as_ptr().add(7), 42);
        }
        let other = ShmMap::open(&p, 128, Creation::Existing).expect_err("another layout");
        assert!(
            other.to_string().contains("is 64 bytes, expected 128"),
            "{other}"
        );
        assert_eq!(
            std::fs::metadata(&p).expect("file").len(),
            64,
            "not resized"
        );
        drop((a, b, c));
        assert_eq!(
            run.leftovers(),
            vec![p.clone()],
            "the file waits for the run's clean-up"
        );
        assert_eq!(run.remove_all(), vec![p]);
    }
}
