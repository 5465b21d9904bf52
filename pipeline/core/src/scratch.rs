//! Scratch directories for tests, under the temporary folder: each is removed with what it
//! holds when its guard drops, so also when the test fails (a panic unwinds through it).

use std::io;
use std::ops::Deref;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// An empty directory `holorig-NAME-PID-N` under [`std::env::temp_dir`], removed on drop.
/// Derefs to its path.
#[derive(Debug)]
pub struct ScratchDir {
    path: PathBuf,
}

impl ScratchDir {
    /// A new, empty scratch directory named after `name`. N counts this process's scratch
    /// directories, so that tests running at once (threads of one process) never share one.
    pub fn new(name: &str) -> io::Result<Self> {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("holorig-{name}-{}-{n}", std::process::id()));
        // Left by an earlier process of the same id that was killed before its guards ran.
        match std::fs::remove_dir_all(&path) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
            _ => {}
        }
        std::fs::create_dir_all(&path)?;
        Ok(Self { path })
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Deref for ScratchDir {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.path
    }
}

impl AsRef<Path> for ScratchDir {
    fn as_ref(&self) -> &Path {
        &self.path
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        // Nothing to report to from a drop; a test that must see the removal checks itself.
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn removed_on_drop_and_on_panic() {
        let a = ScratchDir::new("scratch-test").expect("scratch dir");
        let b = ScratchDir::new("scratch-test").expect("scratch dir");
        assert_ne!(a.path(), b.path());
        std::fs::create_dir_all(a.join("sub")).expect("sub dir");
        std::fs::write(a.join("sub/f"), b"x").expect("write");
        let (pa, pb) = (a.to_path_buf(), b.to_path_buf());
        drop(a);
        assert!(!pa.exists() && pb.is_dir());
        let kept = std::panic::catch_unwind(move || {
            let _b = b;
            panic!("a failing test");
        });
        assert!(kept.is_err());
        assert!(!pb.exists(), "{} left after a panic", pb.display());
    }
}
