//! What an interrupted run (`kill -9`, a power cut) leaves: its scratch directories (`pointclean-spill-{pid}-…`,
//! `pointclean-results-{pid}-…`) in the scratch parent and its temporary output (`.{name}.pointclean-{pid}-….partial`)
//! beside the output. A run removes those of the same places whose owning process is gone, by names only we
//! use, before it starts; a live run's are never touched.

use std::path::{Path, PathBuf};

use pointclean_spatial::SPILL_PREFIX;

use crate::results::RESULTS_PREFIX;

/// Removes the stale scratch in `scratch` and the stale temporaries of `output`; what it removed (a path that
/// could not be removed is left, and not listed).
pub(super) fn remove_stale(scratch: &Path, output: &Path) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    if let Ok(entries) = std::fs::read_dir(scratch) {
        for e in entries.filter_map(|e| e.ok()) {
            let name = e.file_name().to_string_lossy().into_owned();
            let rest = name
                .strip_prefix(SPILL_PREFIX)
                .or_else(|| name.strip_prefix(RESULTS_PREFIX));
            let stale = rest
                .and_then(pointclean_io::owner_pid)
                .is_some_and(|pid| !pointclean_io::process_alive(pid));
            if stale && e.path().is_dir() && std::fs::remove_dir_all(e.path()).is_ok() {
                removed.push(e.path());
            }
        }
    }
    for p in pointclean_io::stale_partials(output) {
        if std::fs::remove_file(&p).is_ok() {
            removed.push(p);
        }
    }
    removed
}
