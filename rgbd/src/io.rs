//! Atomic file writes: a partial output never looks complete.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Writes `path` atomically: `write` fills a temporary file beside it, which is
/// flushed, synced and renamed over `path` only when `write` succeeds. Parent folders
/// are created. A crash leaves at most a `.tmp` file, never a truncated `path`.
pub fn atomic_write<F>(path: &Path, write: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
{
    let parent = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or_else(|| Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    let tmp = temp_path(path);
    let result = (|| {
        let file = File::create(&tmp)?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(())
}

/// Writes bytes atomically (see [`atomic_write`]).
pub fn atomic_write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    atomic_write(path, |w| w.write_all(bytes))
}

/// An exclusive advisory lock on a file (`flock`), held until dropped. The kernel
/// releases it when the holder exits in any way, so a killed process leaves no lock
/// that blocks the next one: a lock file that exists is not a held lock. Processes on
/// other machines see it through file systems with working locks (local, NFSv4,
/// Lustre and GPFS with locking on).
#[derive(Debug)]
pub struct FileLock {
    file: File,
    path: PathBuf,
}

/// Who holds a [`FileLock`] that [`FileLock::try_acquire`] could not take: the note the
/// holder wrote (`pid P on HOST`), or `another process` when it wrote none.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct HeldBy(pub String);

impl FileLock {
    /// Takes the lock on `path` (created if absent), or says who holds it:
    /// `Ok(Err(HeldBy(note)))` with the holder's note (`pid P on HOST`), without waiting.
    /// The holder's note is written into the file.
    pub fn try_acquire(path: &Path) -> Result<std::result::Result<FileLock, HeldBy>> {
        loop {
            let file = Self::open(path)?;
            match file.try_lock() {
                Ok(()) => {
                    if !Self::still_at(&file, path)? {
                        continue;
                    }
                    let lock = FileLock {
                        file,
                        path: path.to_path_buf(),
                    };
                    lock.write_note()?;
                    return Ok(Ok(lock));
                }
                Err(std::fs::TryLockError::WouldBlock) => {
                    let note = std::fs::read_to_string(path).unwrap_or_default();
                    let note = note.trim();
                    return Ok(Err(HeldBy(if note.is_empty() {
                        "another process".into()
                    } else {
                        note.to_string()
                    })));
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(path, e)),
            }
        }
    }

    /// Takes the lock on `path` (created if absent), waiting for its holder. Writes no
    /// note: the file stays empty, for locks whose file is part of an output.
    pub fn acquire(path: &Path) -> Result<FileLock> {
        loop {
            let file = Self::open(path)?;
            file.lock().map_err(|e| Error::io(path, e))?;
            if Self::still_at(&file, path)? {
                return Ok(FileLock {
                    file,
                    path: path.to_path_buf(),
                });
            }
        }
    }

    /// Whether the locked `file` is still the one at `path`: a holder that
    /// [`FileLock::remove`]d it while this process waited leaves this process a lock on
    /// a deleted file, which excludes nobody (the next opener creates a new one), so the
    /// caller opens the path again.
    fn still_at(file: &File, path: &Path) -> Result<bool> {
        use std::os::unix::fs::MetadataExt as _;
        let held = file.metadata().map_err(|e| Error::io(path, e))?;
        Ok(match std::fs::metadata(path) {
            Ok(now) => now.dev() == held.dev() && now.ino() == held.ino(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => false,
            Err(e) => return Err(Error::io(path, e)),
        })
    }

    fn open(path: &Path) -> Result<File> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(|e| Error::io(path, e))
    }

    fn write_note(&self) -> Result<()> {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .map(|h| h.trim().to_string())
            .filter(|h| !h.is_empty())
            .unwrap_or_else(|| "this machine".into());
        let note = format!("pid {} on {host}\n", std::process::id());
        let mut f = &self.file;
        f.set_len(0)
            .and_then(|()| f.write_all(note.as_bytes()))
            .map_err(|e| Error::io(&self.path, e))
    }

    /// Removes the lock file, then releases the lock: for a lock on work that is now
    /// done. A process that waited on the removed file opens the path again when it gets
    /// it, so at most one process holds the lock of a path at any time.
    pub fn remove(self) -> Result<()> {
        match std::fs::remove_file(&self.path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(&self.path, e)),
            _ => Ok(()),
        }
    }
}

fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{}.tmp", std::process::id()));
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_lock_names_its_holder_and_is_free_once_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/x.lock");
        let held = FileLock::try_acquire(&path).unwrap().unwrap();
        let note = FileLock::try_acquire(&path).unwrap().unwrap_err();
        assert!(
            note.0.contains(&format!("pid {}", std::process::id())),
            "{note}"
        );
        drop(held);
        // The file is still there, but no longer held.
        assert!(path.exists());
        let again = FileLock::try_acquire(&path).unwrap().unwrap();
        again.remove().unwrap();
        assert!(!path.exists());
        let waited = FileLock::acquire(&path).unwrap();
        assert!(FileLock::try_acquire(&path).unwrap().is_err());
        drop(waited);
    }

    #[test]
    fn a_waiter_on_a_removed_lock_file_still_excludes_newcomers() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.lock");
        let first = FileLock::acquire(&path).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let (p, done) = (path.clone(), std::sync::mpsc::channel::<()>());
        let waiter = std::thread::spawn(move || {
            let lock = FileLock::acquire(&p).unwrap();
            tx.send(()).unwrap();
            done.1.recv().unwrap();
            drop(lock);
        });
        std::thread::sleep(std::time::Duration::from_millis(100));
        // The waiter blocks on this file; removing it hands the waiter a deleted file.
        first.remove().unwrap();
        rx.recv().unwrap();
        assert!(
            FileLock::try_acquire(&path).unwrap().is_err(),
            "two holders of one lock path"
        );
        done.0.send(()).unwrap();
        waiter.join().unwrap();
        assert!(FileLock::try_acquire(&path).unwrap().is_ok());
    }

    #[test]
    fn failed_writes_leave_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/out.txt");
        atomic_write_bytes(&path, b"first").unwrap();
        let err = atomic_write(&path, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("interrupted"))
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"first");
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "temporary file left behind: {names:?}");
    }
}
