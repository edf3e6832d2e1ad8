//! Output files that appear only when complete: written beside the target, renamed on success.

use std::fs::File;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// A file being written: a temporary beside `target`, removed if dropped before [`commit`](Output::commit).
pub struct Output {
    temp: tempfile::NamedTempFile,
    target: PathBuf,
}

impl Output {
    /// A temporary beside `target` (named for it and this process, so a killed run's leftovers are known).
    pub fn create(target: &Path) -> Result<Output> {
        let dir = match target.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // Our own name, with the process that owns it (`stale_partial` tells a dead owner's leftovers).
        let prefix = format!(".{name}.{PARTIAL_TAG}{}-", std::process::id());
        let mut builder = tempfile::Builder::new();
        builder.prefix(&prefix).suffix(".partial");
        // A new file's permissions, as any tool gives them: 0666 less the umask (the kernel applies it), not the
        // 0600 of a private temporary.
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            builder.permissions(std::fs::Permissions::from_mode(0o666));
        }
        let temp = builder.tempfile_in(dir).map_err(|e| Error::io(target, e))?;
        Ok(Output {
            temp,
            target: target.to_path_buf(),
        })
    }

    /// A second handle on the temporary file, for writers that own their file.
    pub fn file(&self) -> Result<File> {
        self.temp.as_file().try_clone().map_err(|e| Error::io(&self.target, e))
    }

    /// Flushes to disk and renames onto the target.
    pub fn commit(self) -> Result<()> {
        self.temp.as_file().sync_all().map_err(|e| Error::io(&self.target, e))?;
        self.temp
            .persist(&self.target)
            .map_err(|e| Error::io(&self.target, e.error))?;
        Ok(())
    }
}

/// Writes `bytes` to `target` through an [`Output`]: the file appears complete or not at all (a manifest, a
/// record of a finished job).
pub fn write_atomically(target: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let out = Output::create(target)?;
    out.file()?.write_all(bytes).map_err(|e| Error::io(target, e))?;
    out.commit()
}

/// What every temporary output's name holds after the target's: `.{name}.pointclean-{pid}-{random}.partial`.
const PARTIAL_TAG: &str = "pointclean-";

/// The temporaries of `target` (beside it) whose owning process is no longer alive: what an interrupted run
/// (`kill -9`) left. Only on Linux, where `/proc` says whether a process lives; elsewhere none.
pub fn stale_partials(target: &Path) -> Vec<PathBuf> {
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let Some(name) = target.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Vec::new();
    };
    let prefix = format!(".{name}.{PARTIAL_TAG}");
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    entries
        .filter_map(|e| e.ok())
        .filter(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            let owner = n
                .strip_prefix(&prefix)
                .filter(|_| n.ends_with(".partial"))
                .and_then(owner_pid);
            owner.is_some_and(|pid| !process_alive(pid))
        })
        .map(|e| e.path())
        .collect()
}

/// The PID at the start of `rest` (`{pid}-…`).
pub fn owner_pid(rest: &str) -> Option<u32> {
    rest.split('-').next()?.parse().ok()
}

/// Is process `pid` alive? Where the OS cannot say, yes (nothing of a live run is ever removed).
pub fn process_alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new(&format!("/proc/{pid}")).exists()
    } else {
        true
    }
}

/// True when `a` and `b` name the same existing file (same device and inode), however they are spelled.
pub fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (std::fs::metadata(a), std::fs::metadata(b)) {
            (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        match (a.canonicalize(), b.canonicalize()) {
            (Ok(x), Ok(y)) => x == y,
            _ => false,
        }
    }
}
