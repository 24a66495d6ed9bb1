//! One owner per run or state folder: an exclusive OS file lock on `<dir>/.lock`, held for the
//! life of the value and released by the OS on any exit (also `kill -9`). A second process that
//! opens the same folder gets [`Error::Busy`] naming the holder's pid instead of interleaving its
//! checkpoints and CSV rows with the first one's.

use crate::error::{Error, Result};
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// The lock file's name inside a locked folder.
pub const LOCK_FILE: &str = ".lock";

/// An exclusive lock on a folder (see the module documentation). Dropping it unlocks.
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    dir: PathBuf,
}

impl FolderLock {
    /// Creates `dir` if needed and locks it; fails at once (never waits) when another open lock
    /// holds it, with the pid the holder wrote into the lock file.
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let p = dir.join(LOCK_FILE);
        let mut f = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&p).map_err(|e| Error::io(&p, e))?;
        match f.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                // The holder may not have written its pid yet: then it is unknown, not an error.
                let _ = f.read_to_string(&mut text);
                let holder = text.trim().parse::<u32>().map(|pid| format!("pid {pid}")).unwrap_or_else(|_| "pid unknown".into());
                return Err(Error::Busy { path: dir.to_path_buf(), holder });
            }
            Err(TryLockError::Error(e)) => return Err(Error::io(&p, e)),
        }
        let pid = std::process::id().to_string();
        f.set_len(0).map_err(|e| Error::io(&p, e))?;
        f.seek(SeekFrom::Start(0)).map_err(|e| Error::io(&p, e))?;
        f.write_all(pid.as_bytes()).map_err(|e| Error::io(&p, e))?;
        f.flush().map_err(|e| Error::io(&p, e))?;
        Ok(FolderLock { _file: f, dir: dir.to_path_buf() })
    }

    /// The locked folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_naming_the_holder_and_released_on_drop() {
        let d = tempfile::tempdir().unwrap();
        let a = FolderLock::acquire(d.path()).unwrap();
        // flock locks belong to the open file, so a second open in the same process conflicts
        // exactly as another process's would.
        let e = FolderLock::acquire(d.path()).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::Busy { .. }), "{msg}");
        assert!(msg.contains(&format!("pid {}", std::process::id())) && msg.contains(&d.path().display().to_string()), "{msg}");
        drop(a);
        let b = FolderLock::acquire(d.path()).unwrap();
        assert_eq!(b.dir(), d.path());
    }
}
